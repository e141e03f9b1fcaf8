//! The robots' front ends run a few events ahead of the filter, beside it
//! (`[filter] parallel` with lodometry): a robot's front end depends only on its own
//! scans and detections, so the poses are those of running it scan by scan.

use super::*;

/// A front end's result computed ahead: (scan index, motion-source pose, the
/// detection discs masked out of the scan).
pub(super) type FrontEndAhead = (usize, Pose2, Vec<(f64, f64, f64)>);

/// Events a robot's front end runs ahead through: its detections, and its scans
/// (with the record when the front end has not run on it yet).
#[derive(Clone, Debug)]
pub(super) enum FrontEndItem {
    Seen(f64, Pose2),
    Scan { index: usize, stamp: f64, record: Option<ScanRecord> },
}

/// The front ends, out of the mapper while they run beside the filter, and what
/// they have got through.
pub(super) struct FrontEndRun {
    pub(super) front_ends: Vec<Option<Lodometry>>,
    /// Each robot's recent detections as of the events the front ends have read.
    pub(super) seen: Vec<VecDeque<(f64, Pose2)>>,
    /// Each robot's last scan index run through a front end.
    pub(super) done: Vec<isize>,
    pub(super) has_odometry: Vec<bool>,
    pub(super) team: TeamConfig,
    pub(super) sensor: SensorConfig,
    pub(super) robot_radius_m: f64,
}

impl FrontEndRun {
    /// Runs every robot's front end through its items, robots side by side; returns
    /// each robot's results, oldest first.
    pub(super) fn run(&mut self, items: Vec<Vec<FrontEndItem>>) -> Vec<Vec<FrontEndAhead>> {
        let (team, sensor, radius) = (&self.team, &self.sensor, self.robot_radius_m);
        self.front_ends
            .par_iter_mut()
            .zip(self.seen.par_iter_mut())
            .zip(items)
            .zip(self.has_odometry.par_iter())
            .map(|(((front_end, seen), items), &has_odometry)| {
                let mut out = Vec::new();
                let Some(front_end) = front_end.as_mut() else { return out };
                for item in items {
                    match item {
                        FrontEndItem::Seen(stamp, pose) => seen.push_back((stamp, pose)),
                        FrontEndItem::Scan { index, stamp, record } => {
                            while seen.front().is_some_and(|&(t, _)| t < stamp - team.detection_mask_s) {
                                seen.pop_front();
                            }
                            let Some(record) = record else { continue };
                            let discs = detection_discs(&*seen, stamp, team, radius);
                            let pose = front_end_pose(front_end, &record, &discs, sensor, has_odometry);
                            out.push((index, pose, discs));
                        }
                    }
                }
                out
            })
            .collect()
    }
}

/// A robot's front end on one of its scans, masked with the detection discs: the
/// scan's motion-source pose.
pub(super) fn front_end_pose(
    front_end: &mut Lodometry,
    record: &ScanRecord,
    discs: &[(f64, f64, f64)],
    sensor: &SensorConfig,
    has_odometry: bool,
) -> Pose2 {
    let mut scan = record.prepare(sensor);
    if !discs.is_empty() {
        scan = scan.without_points_near(discs);
    }
    front_end.push(record.stamp_secs, has_odometry.then_some(record.odom), &scan)
}

impl TeamMapper {
    /// Reads the events up to `end` (`[filter] parallel`, lodometry), a few at a
    /// time, while the robots' front ends run through the next few beside the filter
    /// (and through those after `end` once all data is in, for the next step). A
    /// robot's front end depends only on its own scans and detections, so the
    /// results are those of running it scan by scan in `on_scan`; there, each scan
    /// finds its pose computed ahead.
    pub(super) fn read_beside_front_ends(&mut self, end: usize) {
        const CHUNK: usize = 50;
        let mut run = FrontEndRun {
            front_ends: self.robots.iter_mut().map(|r| r.front_end.take()).collect(),
            seen: self.robots.iter().map(|r| r.recent_seen.clone()).collect(),
            done: self
                .robots
                .iter()
                .map(|r| r.ahead.back().map(|a| a.0 as isize).unwrap_or(r.stamps.len() as isize - 1))
                .collect(),
            has_odometry: self.robots.iter().map(|r| r.has_odometry).collect(),
            team: self.config.team.clone(),
            sensor: self.config.sensor.clone(),
            robot_radius_m: self.spec.robot_radius_m,
        };
        let first = self.front_end_items(self.next_event, (self.next_event + CHUNK).min(end), &mut run.done);
        let results = run.run(first);
        self.store_ahead(results);
        while self.next_event < end {
            let (a, b) = (self.next_event, (self.next_event + CHUNK).min(end));
            let next_end = if b < end {
                (b + CHUNK).min(end)
            } else if !self.open {
                (b + CHUNK).min(self.events.len())
            } else {
                b
            };
            let next = (next_end > b).then(|| self.front_end_items(b, next_end, &mut run.done));
            let (results, ()) = rayon::join(
                || next.map(|items| run.run(items)),
                || {
                    for _ in a..b {
                        self.read_event();
                    }
                },
            );
            if let Some(results) = results {
                self.store_ahead(results);
            }
        }
        for (robot, front_end) in self.robots.iter_mut().zip(run.front_ends) {
            robot.front_end = front_end;
        }
    }

    /// Each robot's front-end items among events `a..b`; scans after `done` carry
    /// their record (and move `done` on).
    pub(super) fn front_end_items(&self, a: usize, b: usize, done: &mut [isize]) -> Vec<Vec<FrontEndItem>> {
        let mut items = vec![Vec::new(); self.robots.len()];
        for &e in &self.events[a..b] {
            match e {
                Event::Detection { robot, encounter } => {
                    let e = &self.encounters[encounter];
                    items[robot].push(FrontEndItem::Seen(e.stamp_secs, e.pose));
                }
                Event::Scan { robot, index } => {
                    let record = &self.robots[robot].records[index];
                    let todo = index as isize > done[robot];
                    if todo {
                        done[robot] = index as isize;
                    }
                    items[robot].push(FrontEndItem::Scan {
                        index,
                        stamp: record.stamp_secs,
                        record: todo.then(|| record.clone()),
                    });
                }
            }
        }
        items
    }

    pub(super) fn store_ahead(&mut self, results: Vec<Vec<FrontEndAhead>>) {
        for (robot, results) in self.robots.iter_mut().zip(results) {
            robot.ahead.extend(results);
        }
    }
}
