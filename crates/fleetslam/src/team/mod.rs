//! The team filter: robots join the map at encounters, and virtual (acausal) robots
//! drive back through the data recorded before the join (paper, sections III-B to
//! III-H; Fig. 5 and Fig. 7).
//!
//! Every robot's scans go through its own front end (lodometry or odometry) and
//! decimation as they arrive, and the kept ones are queued. Mapping starts with the
//! origin robot. An encounter (a ROBOTSEEN line) is attached to the observer's first
//! kept scan at or after it, and fires when an instance of the observer reaches that
//! scan, forwards (causal) or backwards (acausal). If the observed robot is not in the
//! map yet, it joins there: its pose in each particle is the observer's pose composed
//! with the measurement (eq. 6 and 8), and in virtual mode it gets two instances, a
//! causal one that goes on through the scans after the encounter and an acausal one
//! that goes back through the scans before it with the time-reversed action model.
//! Encounters popped by acausal instances join further robots (Fig. 8).
//!
//! Each arriving kept scan of a joined robot triggers one causal and one acausal
//! update of that robot, so old and new data are processed at the same rate and the
//! cost of one arrival is bounded (section III-H) whatever the backlog; when the data
//! ends, the queues drain at the same pace.
//!
//! Impoverishment (section III-B): resampling driven by moving robots copies whole
//! particles, so a robot standing still keeps ever fewer distinct pose hypotheses.
//! Resampling happens only when the effective sample size is low, and a robot that
//! stands still still gets one update per `[team] stationary_update_s` of its data:
//! the action model's floor noise re-spreads its hypotheses and its own scans weigh
//! them again.

use crate::config::{Config, ConfigError, InputConfig, MotionSource, SensorConfig, TeamConfig, TeamMode};
use crate::filter::particles::{mask_near, Teammates};
use crate::filter::rng::{mix64, stream};
use crate::filter::{DrawnMap, Motion, ParticleFilter, PathNode};
use crate::frontend::{Lodometry, LodometryStats};
use crate::geometry::Pose2;
use crate::grid::{GridMemory, TiledGrid};
use crate::input::{chain_by_motion, odometry_moves, records_of, scan_records, InputError, ScanRecord};
use crate::io::carmen::{CarmenLog, ParseError, RobotSeen};
use crate::loops::{LoopStats, Relation};
use crate::models::scan::detection_discs;
use crate::models::{integrate_scan, PreparedScan};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

mod closing;
mod queue;
use closing::{prepare_taken, TakenScan};
pub use closing::{ClosedLoops, LoopJob};
pub use queue::{Key, Kind, OrderedMultiQueue, Stamp};

/// (scan index, pose) along one instance's path, in the order it was driven.
pub type InstancePath = Vec<(u32, Pose2)>;

/// What a team dataset says about the team as a whole (its `team.toml`).
#[derive(Clone, Debug)]
pub struct TeamSpec {
    /// The robot that seeds the map; its first pose defines the map frame.
    pub origin: String,
    pub robot_radius_m: f64,
    /// Detector noise (standard deviations), used to spread the joining robot's
    /// pose over the particles.
    pub detector_sigma_xy_m: f64,
    pub detector_sigma_theta_rad: f64,
    /// Each robot's pose at its first scan, in one common frame (known mode).
    pub initial_poses: BTreeMap<String, Pose2>,
}

/// One robot's data.
#[derive(Clone, Debug)]
pub struct TeamRobotData {
    pub name: String,
    pub source: String,
    pub records: Vec<ScanRecord>,
    pub detections: Vec<RobotSeen>,
}

impl TeamRobotData {
    /// A robot's data from its log: one laser's scans with their odometry, and the
    /// log's ROBOTSEEN lines.
    pub fn from_log(name: &str, log: &CarmenLog, input: &InputConfig) -> Result<Self, InputError> {
        Ok(TeamRobotData {
            name: name.to_string(),
            source: log.source.clone(),
            records: scan_records(log, input)?,
            detections: log.detections.clone(),
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TeamError {
    #[error("the team has no robots")]
    NoRobots,
    #[error("origin robot {0:?} is not in the team (robots: {1})")]
    UnknownOrigin(String, String),
    #[error("robot {0:?} appears twice in the team")]
    DuplicateRobot(String),
    #[error("known mode needs every robot's initial pose; team.toml [initial_poses] lacks {0}")]
    MissingInitialPoses(String),
    #[error("robot {0:?} has no scans")]
    NoScans(String),
    #[error("robot index {0} is not in the team (team of {1})")]
    NoSuchRobot(usize, usize),
    #[error("robot {0:?} has ended its data; nothing more can be pushed for it")]
    RobotEnded(String),
    #[error(transparent)]
    Parse(#[from] ParseError),
    #[error(transparent)]
    Config(#[from] ConfigError),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InstanceKind {
    Causal,
    Acausal,
}

impl InstanceKind {
    pub fn name(self) -> &'static str {
        match self {
            InstanceKind::Causal => "causal",
            InstanceKind::Acausal => "acausal",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// This encounter joined the observed robot.
    Joined,
    /// The observed robot was already in the map (recorded, not used).
    Ignored,
    /// The observed robot was already in the map and the encounter weighed the
    /// particles (`[team] encounter_updates`).
    Weighed,
    /// The observer's data at that time never entered the map, or the encounter
    /// could not be used (see its note).
    Unused,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Joined => "joined",
            Outcome::Ignored => "ignored",
            Outcome::Weighed => "weighed",
            Outcome::Unused => "unused",
        }
    }
}

/// One ROBOTSEEN line and what became of it.
#[derive(Clone, Debug)]
pub struct Encounter {
    pub stamp_secs: f64,
    pub observer: usize,
    /// Index of the observed robot, None when the name is not a robot of the team.
    pub observed: Option<usize>,
    pub observed_name: String,
    /// The observed robot's centre in the observer's robot frame.
    pub pose: Pose2,
    /// The line in the observer's log.
    pub line: usize,
    /// Keys the join noise's random stream: (observer, index among its detections),
    /// so it is the same whether the data comes whole or pushed piece by piece.
    key: u64,
    /// Which instance of the observer reached it.
    pub instance: Option<InstanceKind>,
    pub outcome: Outcome,
    pub note: Option<String>,
}

/// How a robot came into the map.
#[derive(Clone, Debug)]
pub enum Via {
    Origin,
    Known,
    Encounter { observer: usize, instance: InstanceKind, encounter: usize },
}

#[derive(Clone, Debug)]
pub struct JoinInfo {
    pub stamp_secs: f64,
    pub via: Via,
}

/// Where an instance is in its robot's queue of kept scans.
#[derive(Clone, Debug)]
struct Cursor {
    instance: usize,
    /// Next kept position to process (causal: upwards; acausal: downwards, -1 when
    /// the queue is empty).
    next: isize,
    /// The kept position of the scan the instance is at now, once it has one.
    at: Option<usize>,
}

/// A front end's result computed ahead: (scan index, motion-source pose, the
/// detection discs masked out of the scan).
type FrontEndAhead = (usize, Pose2, Vec<(f64, f64, f64)>);

/// Events a robot's front end runs ahead through: its detections, and its scans
/// (with the record when the front end has not run on it yet).
#[derive(Clone, Debug)]
enum FrontEndItem {
    Seen(f64, Pose2),
    Scan { index: usize, stamp: f64, record: Option<ScanRecord> },
}

/// The front ends, out of the mapper while they run beside the filter, and what
/// they have got through.
struct FrontEndRun {
    front_ends: Vec<Option<Lodometry>>,
    /// Each robot's recent detections as of the events the front ends have read.
    seen: Vec<VecDeque<(f64, Pose2)>>,
    /// Each robot's last scan index run through a front end.
    done: Vec<isize>,
    has_odometry: Vec<bool>,
    team: TeamConfig,
    sensor: SensorConfig,
    robot_radius_m: f64,
}

impl FrontEndRun {
    /// Runs every robot's front end through its items, robots side by side; returns
    /// each robot's results, oldest first.
    fn run(&mut self, items: Vec<Vec<FrontEndItem>>) -> Vec<Vec<FrontEndAhead>> {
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
fn front_end_pose(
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

/// One filter update: robot r's instance took its kept scan, with the beams on
/// these other instances dropped.
#[derive(Debug)]
struct LoggedUpdate {
    robot: usize,
    instance: usize,
    kept: usize,
    teammates: Box<[usize]>,
}

#[derive(Debug)]
struct Robot {
    name: String,
    records: Vec<ScanRecord>,
    /// All of its scans, once known (a complete log at once; pushed data at its end).
    total_scans: Option<usize>,
    /// Its detections so far (the next one's index among them).
    detection_count: usize,
    front_end: Option<Lodometry>,
    has_odometry: bool,
    /// Stamp and motion-source pose of every scan read so far.
    stamps: Vec<f64>,
    motion_poses: Vec<Pose2>,
    /// Scan indices kept by decimation, in time order (the queue).
    kept: Vec<usize>,
    /// Encounters (indices) attached to each kept position.
    attached: Vec<Vec<usize>>,
    /// Encounters not yet attached (no kept scan at or after them yet).
    pending: VecDeque<usize>,
    join: Option<JoinInfo>,
    causal: Option<Cursor>,
    acausal: Option<Cursor>,
    /// This robot's detections of others in the last `[team] detection_mask_s`:
    /// (stamp, the seen robot's centre in this robot's frame).
    recent_seen: VecDeque<(f64, Pose2)>,
    /// Front-end results computed ahead of the filter (scan index, motion-source
    /// pose, the detection discs masked out of the scan), oldest first.
    ahead: VecDeque<FrontEndAhead>,
    /// Per kept position, the discs (robot frame) its scan is masked with.
    kept_masks: Vec<Vec<(f64, f64, f64)>>,
}

impl Robot {
    fn new(name: String, config: &Config, has_odometry: bool) -> Self {
        let front_end = match config.input.motion {
            MotionSource::Lodometry => Some(Lodometry::new(config.lodometry.clone())),
            MotionSource::Odometry => None,
        };
        Robot {
            name,
            records: Vec::new(),
            total_scans: None,
            detection_count: 0,
            front_end,
            has_odometry,
            stamps: Vec::new(),
            motion_poses: Vec::new(),
            kept: Vec::new(),
            attached: Vec::new(),
            pending: VecDeque::new(),
            join: None,
            causal: None,
            acausal: None,
            recent_seen: VecDeque::new(),
            ahead: VecDeque::new(),
            kept_masks: Vec::new(),
        }
    }

    fn kept_stamp(&self, p: usize) -> f64 {
        self.stamps[self.kept[p]]
    }

    fn kept_pose(&self, p: usize) -> Pose2 {
        self.motion_poses[self.kept[p]]
    }

    /// The motion source's pose at time `t`, interpolated between the scans read so
    /// far (held at the ends).
    fn motion_at(&self, t: f64) -> Pose2 {
        let n = self.stamps.len();
        let k = self.stamps.partition_point(|&s| s <= t);
        if k == 0 {
            return self.motion_poses[0];
        }
        if k >= n {
            return self.motion_poses[n - 1];
        }
        let (t0, t1) = (self.stamps[k - 1], self.stamps[k]);
        let a = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        let d = self.motion_poses[k - 1].between(&self.motion_poses[k]);
        self.motion_poses[k - 1] * Pose2::new(a * d.x, a * d.y, a * d.theta)
    }

    /// Kept scans not yet processed by either instance.
    fn backlog(&self) -> usize {
        let causal = self.causal.as_ref().map(|c| self.kept.len() as isize - c.next).unwrap_or(0);
        let acausal = self.acausal.as_ref().map(|c| c.next + 1).unwrap_or(0);
        (causal.max(0) + acausal.max(0)) as usize
    }
}

#[derive(Clone, Copy, Debug)]
enum Event {
    Detection { robot: usize, encounter: usize },
    Scan { robot: usize, index: usize },
}

impl From<Key> for Event {
    fn from(k: Key) -> Self {
        match k.kind {
            Kind::Detection => Event::Detection { robot: k.robot, encounter: k.index },
            Kind::Scan => Event::Scan { robot: k.robot, index: k.index },
        }
    }
}

/// One filter update, for the bounded-time benchmark.
#[derive(Clone, Copy, Debug)]
pub struct UpdateTiming {
    pub secs: f64,
    /// Kept scans of joined robots waiting in causal and acausal queues.
    pub backlog: usize,
}

/// A robot's state for reports.
#[derive(Clone, Debug)]
pub struct RobotReport {
    pub name: String,
    pub scans: usize,
    pub scans_read: usize,
    pub kept: usize,
    pub join: Option<JoinInfo>,
    /// Scan index range [first, last] that entered the map (on the best particle).
    pub in_map: Option<(usize, usize)>,
    /// Scans that entered the filter (causal and acausal updates), best particle.
    pub updates: usize,
    pub first_stamp: f64,
    pub last_stamp: f64,
}

pub struct TeamMapper {
    config: Config,
    spec: TeamSpec,
    robots: Vec<Robot>,
    encounters: Vec<Encounter>,
    events: Vec<Event>,
    /// Events pushed since the last step, each robot's in its file order: merged by
    /// time and appended to `events` by the next step.
    pushed: OrderedMultiQueue,
    /// More data may be pushed (an incremental mapper before `finish`).
    open: bool,
    next_event: usize,
    draining: bool,
    finished: bool,
    filter: ParticleFilter,
    /// Known mode: world (team.toml frame) to map frame, fixed by the origin's start.
    map_from_world: Option<Pose2>,
    timings: Vec<UpdateTiming>,
    /// Every filter update in order, to draw the best particle's map anew.
    update_log: Vec<LoggedUpdate>,
    /// The best particle's map as drawn last.
    drawn: std::sync::Mutex<Option<DrawnMap>>,
    /// Joins waiting for the observed robot's scans around their encounter.
    deferred: Vec<(usize, InstanceKind, usize)>,
    /// The last loop closing applied (`apply_loops`); the filter may have gone on.
    closed: Option<ClosedLoops>,
    pub warnings: Vec<String>,
}

/// Stream keys for join noise, far from the filter's step counter.
const JOIN_KEY: u64 = 0x4A4F_494E_0000_0000;

impl TeamMapper {
    pub fn new(data: Vec<TeamRobotData>, spec: TeamSpec, config: Config) -> Result<Self, TeamError> {
        let names: Vec<String> = data.iter().map(|d| d.name.clone()).collect();
        let mut mapper = Self::incremental(names, spec, config, true)?;
        if let Some(d) = data.iter().find(|d| d.records.is_empty()) {
            return Err(TeamError::NoScans(d.name.clone()));
        }
        for (r, d) in data.into_iter().enumerate() {
            mapper.robots[r].has_odometry = odometry_moves(&d.records);
            mapper.robots[r].records.reserve(d.records.len());
            for rec in d.records {
                mapper.push_scan(r, rec)?;
            }
            for seen in d.detections {
                mapper.push_detection(r, seen, &d.source)?;
            }
        }
        mapper.finish();
        mapper.merge_pushed();
        Ok(mapper)
    }

    /// A team filter fed piece by piece (a networked node): a fixed team of robots
    /// with no data yet. Push each robot's scans and detections with `push_scan` /
    /// `push_detection` (or `push_log`); the events pushed between two steps form a
    /// batch, merged by time with each robot's events in its file order (`queue.rs`),
    /// as the complete logs would be. Batches must come in time order (every event of
    /// a batch after every event of the batches before), and each robot's data in its
    /// file order; then the filter sees the events in the order `new` gives them,
    /// and with the same config reaches the same map. `end_robot` marks a robot's
    /// data complete, `finish` all of it (then the queues drain). `has_odometry`:
    /// whether the records carry odometry (a complete log says it by moving).
    pub fn incremental(names: Vec<String>, spec: TeamSpec, config: Config, has_odometry: bool) -> Result<Self, TeamError> {
        config.validate("config")?;
        if names.is_empty() {
            return Err(TeamError::NoRobots);
        }
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(TeamError::DuplicateRobot(n.clone()));
            }
        }
        if !names.contains(&spec.origin) {
            return Err(TeamError::UnknownOrigin(spec.origin.clone(), names.join(", ")));
        }
        if config.team.mode == TeamMode::Known {
            let missing: Vec<&str> = names.iter().filter(|n| !spec.initial_poses.contains_key(*n)).map(|n| n.as_str()).collect();
            if !missing.is_empty() {
                return Err(TeamError::MissingInitialPoses(missing.join(", ")));
            }
        }
        let pushed = OrderedMultiQueue::new(names.len());
        let robots = names.into_iter().map(|n| Robot::new(n, &config, has_odometry)).collect();
        let filter = ParticleFilter::new(&config);
        Ok(TeamMapper {
            events: Vec::new(),
            pushed,
            open: true,
            config,
            spec,
            robots,
            encounters: Vec::new(),
            next_event: 0,
            draining: false,
            finished: false,
            filter,
            map_from_world: None,
            timings: Vec::new(),
            update_log: Vec::new(),
            drawn: std::sync::Mutex::new(None),
            deferred: Vec::new(),
            closed: None,
            warnings: Vec::new(),
        })
    }

    fn robot_mut(&mut self, r: usize) -> Result<&mut Robot, TeamError> {
        let n = self.robots.len();
        let robot = self.robots.get_mut(r).ok_or(TeamError::NoSuchRobot(r, n))?;
        if robot.total_scans.is_some() {
            return Err(TeamError::RobotEnded(robot.name.clone()));
        }
        Ok(robot)
    }

    /// Robot r's next scan (in its file order).
    pub fn push_scan(&mut self, r: usize, record: ScanRecord) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        let i = robot.records.len();
        let stamp = record.stamp_secs;
        robot.records.push(record);
        self.pushed.push(Key { stamp: Stamp(stamp), kind: Kind::Scan, robot: r, index: i });
        Ok(())
    }

    /// Robot r's next ROBOTSEEN line; `source` names its log in notes. One that names
    /// no robot of the team, or the observer itself, is recorded with a warning and
    /// not used.
    pub fn push_detection(&mut self, r: usize, seen: RobotSeen, source: &str) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        let key = ((r as u64) << 32) | robot.detection_count as u64;
        robot.detection_count += 1;
        let observed = self.robots.iter().position(|x| x.name == seen.observed);
        let e = self.encounters.len();
        let note = if observed.is_none() {
            Some(format!("{source}: line {}: ROBOTSEEN names {:?}, which is not a robot of the team", seen.line, seen.observed))
        } else if observed == Some(r) {
            Some(format!("{source}: line {}: ROBOTSEEN names the observer itself", seen.line))
        } else {
            None
        };
        match &note {
            Some(n) => self.warnings.push(n.clone()),
            None => self.pushed.push(Key { stamp: Stamp(seen.stamp_secs), kind: Kind::Detection, robot: r, index: e }),
        }
        self.encounters.push(Encounter {
            stamp_secs: seen.stamp_secs,
            observer: r,
            observed: observed.filter(|&q| q != r),
            observed_name: seen.observed,
            pose: seen.observed_in_observer,
            line: seen.line,
            key,
            instance: None,
            outcome: Outcome::Unused,
            note,
        });
        Ok(())
    }

    /// A piece of robot r's log (see `parse_carmen_piece`): its scans of the
    /// configured laser, with their odometry, and its detections. Returns (scans,
    /// detections) pushed.
    pub fn push_log(&mut self, r: usize, log: &CarmenLog) -> Result<(usize, usize), TeamError> {
        self.robot_mut(r)?;
        let scans = log.scans_of(self.config.input.laser_id);
        let records = records_of(log, &scans, &self.config.input)?;
        let n = records.len();
        for record in records {
            self.push_scan(r, record)?;
        }
        for seen in &log.detections {
            self.push_detection(r, seen.clone(), &log.source)?;
        }
        Ok((n, log.detections.len()))
    }

    /// Robot r's data is complete: what it pushed is all there is.
    pub fn end_robot(&mut self, r: usize) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        robot.total_scans = Some(robot.records.len());
        Ok(())
    }

    /// All data is in: every robot ends, and once the pushed events are processed the
    /// queues drain.
    pub fn finish(&mut self) {
        for robot in &mut self.robots {
            robot.total_scans.get_or_insert(robot.records.len());
        }
        self.open = false;
    }

    /// Whether more data may be pushed.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Events pushed and not yet processed.
    pub fn events_waiting(&self) -> usize {
        self.events.len() - self.next_event + self.pushed.len()
    }

    /// The pushed batch merged by time (each robot's events in its file order, see
    /// `queue.rs`), after the events before.
    fn merge_pushed(&mut self) {
        self.events.extend(self.pushed.drain().map(Event::from));
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn spec(&self) -> &TeamSpec {
        &self.spec
    }

    pub fn done(&self) -> bool {
        self.finished
    }

    /// Events (scans and detections) in all (so far, for an incremental mapper).
    pub fn event_count(&self) -> usize {
        self.events.len() + self.pushed.len()
    }

    pub fn events_read(&self) -> usize {
        self.next_event
    }

    /// Processes up to `max_work` events (or, once the data has ended, drain cycles);
    /// returns how many events were read.
    /// An incremental mapper stops at the end of what was pushed until `finish`.
    pub fn step(&mut self, max_work: usize) -> usize {
        self.merge_pushed();
        let start = self.next_event;
        let end = (start + max_work).min(self.events.len());
        if self.config.filter.parallel && self.config.input.motion == MotionSource::Lodometry && start < end {
            self.read_beside_front_ends(end);
        }
        for _ in (self.next_event - start)..max_work {
            if self.next_event < self.events.len() {
                self.read_event();
            } else if self.open {
                break;
            } else if !self.finished {
                if !self.draining {
                    self.end_of_data();
                    self.draining = true;
                }
                // One cycle: every joined robot one causal and one acausal update.
                let mut progress = false;
                for r in 0..self.robots.len() {
                    progress |= self.causal_step(r);
                    progress |= self.acausal_step(r);
                }
                if !progress {
                    self.finished = true;
                }
            } else {
                break;
            }
        }
        self.next_event - start
    }

    /// Reads the next event.
    fn read_event(&mut self) {
        let event = self.events[self.next_event];
        self.next_event += 1;
        match event {
            Event::Detection { robot, encounter } => {
                let e = &self.encounters[encounter];
                self.robots[robot].recent_seen.push_back((e.stamp_secs, e.pose));
                self.robots[robot].pending.push_back(encounter);
            }
            Event::Scan { robot, index } => self.on_scan(robot, index),
        }
    }

    /// Reads the events up to `end` (`[filter] parallel`, lodometry), a few at a
    /// time, while the robots' front ends run through the next few beside the filter
    /// (and through those after `end` once all data is in, for the next step). A
    /// robot's front end depends only on its own scans and detections, so the
    /// results are those of running it scan by scan in `on_scan`; there, each scan
    /// finds its pose computed ahead.
    fn read_beside_front_ends(&mut self, end: usize) {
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
    fn front_end_items(&self, a: usize, b: usize, done: &mut [isize]) -> Vec<Vec<FrontEndItem>> {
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

    fn store_ahead(&mut self, results: Vec<Vec<FrontEndAhead>>) {
        for (robot, results) in self.robots.iter_mut().zip(results) {
            robot.ahead.extend(results);
        }
    }

    /// One scan arrives: front end, decimation, queue, and (when its robot is in the
    /// map) one causal and one acausal update of that robot.
    fn on_scan(&mut self, r: usize, i: usize) {
        let sensor = &self.config.sensor;
        let team = &self.config.team;
        let team_of_one = self.robots.len() == 1;
        let robot = &mut self.robots[r];
        let record = &robot.records[i];
        // The robots this one saw lately.
        let stamp = record.stamp_secs;
        while robot.recent_seen.front().is_some_and(|&(t, _)| t < stamp - team.detection_mask_s) {
            robot.recent_seen.pop_front();
        }
        let (pose, discs) = match robot.ahead.front() {
            Some(a) if a.0 == i => robot.ahead.pop_front().map(|(_, pose, discs)| (pose, discs)).unwrap_or_default(),
            _ => {
                let discs = detection_discs(&robot.recent_seen, stamp, team, self.spec.robot_radius_m);
                // (Beside the filter, the front ends are out of the robots: every
                // scan read then finds its pose computed ahead.)
                debug_assert!(
                    robot.front_end.is_some() || self.config.input.motion == MotionSource::Odometry,
                    "scan {i} of robot {r} has no front end"
                );
                let pose = match &mut robot.front_end {
                    Some(front_end) => front_end_pose(front_end, record, &discs, sensor, robot.has_odometry),
                    None => record.odom,
                };
                (pose, discs)
            }
        };
        robot.stamps.push(record.stamp_secs);
        robot.motion_poses.push(pose);
        if let Some(&last) = robot.kept.last() {
            let increment = robot.motion_poses[last].between(&pose);
            // A robot standing still gets its updates while teammates move; a team
            // of one decimates as one robot does.
            let stationary_s = if team_of_one { 0.0 } else { team.stationary_update_s };
            if !self.config.decimation.keeps(&increment, record.stamp_secs - robot.stamps[last], stationary_s) {
                return;
            }
        }
        let p = self.keep(r, i);
        self.robots[r].kept_masks[p] = discs;
        if !self.deferred.is_empty() {
            self.retry_deferred(false);
        }
        let robot = &self.robots[r];

        if robot.join.is_none() {
            match self.config.team.mode {
                TeamMode::Known => self.join_known(r, p),
                TeamMode::Join | TeamMode::Virtual if robot.name == self.spec.origin => self.join_origin(r, p),
                _ => {}
            }
        }
        if self.robots[r].join.is_some() {
            self.causal_step(r);
            self.acausal_step(r);
        }
    }

    /// Queues scan i of robot r (a scan after its last kept one), with the encounters
    /// up to its stamp; returns its kept position.
    fn keep(&mut self, r: usize, i: usize) -> usize {
        let robot = &mut self.robots[r];
        let stamp = robot.stamps[i];
        let p = robot.kept.len();
        robot.kept.push(i);
        let mut here = Vec::new();
        while let Some(&e) = robot.pending.front() {
            if self.encounters[e].stamp_secs > stamp {
                break;
            }
            here.push(e);
            robot.pending.pop_front();
        }
        robot.attached.push(here);
        robot.kept_masks.push(Vec::new());
        p
    }

    fn join_origin(&mut self, r: usize, p: usize) {
        let pose = self.robots[r].kept_pose(p);
        let instance = self.filter.add_instance(|_, _| pose);
        let robot = &mut self.robots[r];
        robot.causal = Some(Cursor { instance, next: p as isize, at: None });
        robot.join = Some(JoinInfo { stamp_secs: robot.kept_stamp(p), via: Via::Origin });
    }

    /// Known mode: a robot enters at its first kept scan, at its team.toml pose moved
    /// into the map frame that the origin's first pose fixes.
    fn join_known(&mut self, r: usize, p: usize) {
        let world_pose = |name: &str| self.spec.initial_poses.get(name).copied().unwrap_or(Pose2::IDENTITY);
        let map_from_world = match self.map_from_world {
            Some(t) => t,
            None => {
                // The origin's first scan may come later than this robot's: its motion
                // pose at its first scan is only known once read, so the map frame is
                // the origin's start as team.toml gives it, i.e. the origin's first
                // motion pose is taken as identity there.
                let origin = self.robots.iter().find(|x| x.name == self.spec.origin);
                let origin_start = origin.and_then(|o| o.motion_poses.first().copied()).unwrap_or(Pose2::IDENTITY);
                let t = origin_start * world_pose(&self.spec.origin).inverse();
                self.map_from_world = Some(t);
                t
            }
        };
        let robot = &self.robots[r];
        // The pose at the first scan, moved on to kept position p (p is 0 here).
        let first = map_from_world * world_pose(&robot.name);
        let pose = first * robot.motion_poses[0].between(&robot.kept_pose(p));
        let instance = self.filter.add_instance(|_, _| pose);
        let robot = &mut self.robots[r];
        robot.causal = Some(Cursor { instance, next: p as isize, at: None });
        let via = if robot.name == self.spec.origin { Via::Origin } else { Via::Known };
        robot.join = Some(JoinInfo { stamp_secs: robot.kept_stamp(p), via });
    }

    /// The other robots' instances that are at about time `stamp`.
    fn teammates(&self, r: usize, stamp: f64) -> Teammates {
        let tol = self.config.team.teammate_time_s;
        let mut instances = Vec::new();
        for (q, other) in self.robots.iter().enumerate() {
            if q == r {
                continue;
            }
            for c in [&other.causal, &other.acausal].into_iter().flatten() {
                if let Some(at) = c.at {
                    if (other.kept_stamp(at) - stamp).abs() <= tol {
                        instances.push(c.instance);
                    }
                }
            }
        }
        Teammates { instances, radius_m: self.spec.robot_radius_m + self.config.team.teammate_margin_m }
    }

    fn backlog(&self) -> usize {
        self.robots.iter().map(|r| r.backlog()).sum()
    }

    /// The causal instance of robot r takes its next queued scan, if any.
    fn causal_step(&mut self, r: usize) -> bool {
        let robot = &self.robots[r];
        let Some(c) = &robot.causal else { return false };
        let p = c.next;
        if p < 0 || p as usize >= robot.kept.len() {
            return false;
        }
        let p = p as usize;
        let motion = match c.at {
            None => Motion::Stay,
            Some(prev) => Motion::Forward(robot.kept_pose(prev).between(&robot.kept_pose(p))),
        };
        let instance = c.instance;
        self.update(r, instance, p, motion);
        if let Some(c) = self.robots[r].causal.as_mut() {
            c.next = p as isize + 1;
            c.at = Some(p);
        }
        self.fire(r, InstanceKind::Causal, p);
        true
    }

    /// The acausal instance of robot r takes its next scan back in time, if any.
    fn acausal_step(&mut self, r: usize) -> bool {
        let robot = &self.robots[r];
        let Some(c) = &robot.acausal else { return false };
        if c.next < 0 {
            return false;
        }
        let p = c.next as usize;
        let later = c.at.unwrap_or(p + 1);
        // Ā on the increment that led from scan p to the later scan the instance is at.
        let motion = Motion::Reverse(robot.kept_pose(p).between(&robot.kept_pose(later)));
        let instance = c.instance;
        self.update(r, instance, p, motion);
        if let Some(c) = self.robots[r].acausal.as_mut() {
            c.next = p as isize - 1;
            c.at = Some(p);
        }
        self.fire(r, InstanceKind::Acausal, p);
        true
    }

    fn update(&mut self, r: usize, instance: usize, p: usize, motion: Motion) {
        let t0 = Instant::now();
        let backlog = self.backlog();
        let robot = &self.robots[r];
        let i = robot.kept[p];
        let scan = self.kept_scan(r, p);
        let teammates = self.teammates(r, robot.stamps[i]);
        self.filter.update_among(instance, motion, &scan, i as u32, &teammates);
        self.timings.push(UpdateTiming { secs: t0.elapsed().as_secs_f64(), backlog });
        self.update_log.push(LoggedUpdate { robot: r, instance, kept: p, teammates: teammates.instances.into() });
    }

    /// Robot r's kept scan p as the filter takes it (the robots it saw masked out).
    fn kept_scan(&self, r: usize, p: usize) -> PreparedScan {
        let robot = &self.robots[r];
        prepare_taken(&robot.records[robot.kept[p]], &robot.kept_masks[p], &self.config.sensor)
    }

    /// The encounters attached to kept position p of robot r, reached by its `kind`
    /// instance.
    fn fire(&mut self, r: usize, kind: InstanceKind, p: usize) {
        let attached = std::mem::take(&mut self.robots[r].attached[p]);
        for &e in &attached {
            self.fire_one(r, kind, e);
        }
        self.robots[r].attached[p] = attached;
    }

    fn fire_one(&mut self, r: usize, kind: InstanceKind, e: usize) {
        let enc = &mut self.encounters[e];
        if enc.instance.is_some() {
            return; // fired already
        }
        enc.instance = Some(kind);
        let Some(q) = enc.observed else { return };
        if self.robots[q].join.is_some() {
            enc.outcome = Outcome::Ignored;
            if self.config.team.encounter_updates && self.weigh_encounter(r, kind, e, q) {
                self.encounters[e].outcome = Outcome::Weighed;
            }
            return;
        }
        if self.config.team.mode == TeamMode::Known {
            enc.outcome = Outcome::Ignored;
            enc.note = Some(format!("known mode: {} enters at its first scan", self.robots[q].name));
            return;
        }
        if !self.try_join(r, kind, e, false) {
            self.deferred.push((r, kind, e));
        }
    }

    /// A later encounter between robots in the map as a measurement: each particle
    /// is weighed by how well its poses of the two robots agree with it. Needs an
    /// instance of the observed robot at about the encounter's time; returns whether
    /// it weighed.
    fn weigh_encounter(&mut self, r: usize, kind: InstanceKind, e: usize, q: usize) -> bool {
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        if !(sxy > 0.0 && sth > 0.0) {
            return false;
        }
        let (t, measured) = (self.encounters[e].stamp_secs, self.encounters[e].pose);
        let observer = &self.robots[r];
        let cursor = match kind {
            InstanceKind::Causal => observer.causal.as_ref(),
            InstanceKind::Acausal => observer.acausal.as_ref(),
        };
        let Some((obs_instance, Some(obs_at))) = cursor.map(|c| (c.instance, c.at)) else { return false };
        let observed = &self.robots[q];
        // The motion source bridges from the instance's scan to the encounter; a robot
        // standing still has one scan per stationary_update_s.
        let tolerance = self.config.team.teammate_time_s + self.config.team.stationary_update_s;
        let Some((seen_instance, seen_at)) = [&observed.causal, &observed.acausal]
            .into_iter()
            .flatten()
            .filter_map(|c| c.at.map(|at| (c.instance, at)))
            .filter(|&(_, at)| (observed.kept_stamp(at) - t).abs() <= tolerance)
            .min_by(|a, b| (observed.kept_stamp(a.1) - t).abs().total_cmp(&(observed.kept_stamp(b.1) - t).abs()))
        else {
            return false;
        };
        let observer_to_t = observer.kept_pose(obs_at).between(&observer.motion_at(t));
        let seen_to_t = observed.kept_pose(seen_at).between(&observed.motion_at(t));
        let scale = self.config.sensor.likelihood_scale;
        self.filter.weigh(|p| {
            let at_observer = p.instances[obs_instance].pose * observer_to_t;
            let at_seen = p.instances[seen_instance].pose * seen_to_t;
            let predicted = at_observer.between(&at_seen);
            let (dx, dy) = (predicted.x - measured.x, predicted.y - measured.y);
            let dth = crate::geometry::normalize_angle(predicted.theta - measured.theta);
            -0.5 * scale * ((dx * dx + dy * dy) / (sxy * sxy) + dth * dth / (sth * sth))
        });
        true
    }

    /// Retries the joins that waited for the observed robot's scans around their
    /// encounter (the observed robot's data at that time had not arrived yet).
    fn retry_deferred(&mut self, final_try: bool) {
        let waiting = std::mem::take(&mut self.deferred);
        for (r, kind, e) in waiting {
            let q = self.encounters[e].observed;
            if q.is_some_and(|q| self.robots[q].join.is_some()) {
                self.encounters[e].outcome = Outcome::Ignored;
            } else if !self.try_join(r, kind, e, final_try) {
                self.deferred.push((r, kind, e));
            }
        }
    }

    /// Joins the robot that encounter e observed, from the observer's `kind`
    /// instance; false when the observed robot's scans around the encounter have not
    /// all arrived yet (and `final_try` is not set).
    fn try_join(&mut self, r: usize, kind: InstanceKind, e: usize, final_try: bool) -> bool {
        let enc = &self.encounters[e];
        let Some(q) = enc.observed else { return true };
        let (t, measured, key) = (enc.stamp_secs, enc.pose, enc.key);
        let tolerance = self.config.team.join_time_s;
        let observed = &self.robots[q];
        let later_scan_read = observed.kept.last().is_some_and(|&i| observed.stamps[i] >= t)
            || observed.stamps.last().is_some_and(|&s| s > t + tolerance)
            || observed.total_scans == Some(observed.stamps.len());
        if !later_scan_read && !final_try {
            return false;
        }
        // The observed robot must have data around the encounter. It enters at its
        // scan nearest the encounter: queued now if decimation skipped it and nothing
        // after it is queued yet (a robot standing still keeps one scan per
        // `stationary_update_s`), else at the nearest queued scan, the motion source
        // bridging the time between.
        let n = observed.stamps.partition_point(|&s| s < t);
        let nearest_read = [n.checked_sub(1), (n < observed.stamps.len()).then_some(n)]
            .into_iter()
            .flatten()
            .min_by(|&a, &b| (observed.stamps[a] - t).abs().total_cmp(&(observed.stamps[b] - t).abs()))
            .filter(|&i| (observed.stamps[i] - t).abs() <= tolerance);
        let Some(i) = nearest_read else {
            let note = format!("{} has no scan within {tolerance} s of this encounter ([team] join_time_s)", observed.name);
            self.warnings.push(format!("{}: encounter at {t:.3} s: {note}", self.robots[r].name));
            self.encounters[e].note = Some(note);
            return true;
        };
        let k = if observed.kept.last().is_some_and(|&last| i > last) {
            self.keep(q, i)
        } else {
            let observed = &self.robots[q];
            let k = observed.kept.partition_point(|&j| observed.stamps[j] < t);
            [k.checked_sub(1), (k < observed.kept.len()).then_some(k)]
                .into_iter()
                .flatten()
                .min_by(|&a, &b| (observed.kept_stamp(a) - t).abs().total_cmp(&(observed.kept_stamp(b) - t).abs()))
                .unwrap_or(0)
        };
        let observed = &self.robots[q];
        // Observer at the encounter time, then the observed robot at its scan k, each
        // moved along its own motion source from the scan its instance is at.
        let observer = &self.robots[r];
        let cursor = match kind {
            InstanceKind::Causal => observer.causal.as_ref(),
            InstanceKind::Acausal => observer.acausal.as_ref(),
        };
        let Some((observer_instance, Some(at))) = cursor.map(|c| (c.instance, c.at)) else { return true };
        let observer_to_t = observer.kept_pose(at).between(&observer.motion_at(t));
        let t_to_observed_scan = observed.motion_at(t).between(&observed.kept_pose(k));
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        let seed = self.filter.seed();
        let poses: Vec<Pose2> = self
            .filter
            .particles
            .iter()
            .enumerate()
            .map(|(i, part)| {
                let mut rng = stream(seed, JOIN_KEY ^ mix64(key), i as u64);
                let mut n = || -> f64 { rng.sample(StandardNormal) };
                let noisy = Pose2::new(measured.x + sxy * n(), measured.y + sxy * n(), measured.theta + sth * n());
                part.instances[observer_instance].pose * observer_to_t * noisy * t_to_observed_scan
            })
            .collect();
        let causal = self.filter.add_instance(|i, _| poses[i]);
        let acausal = (self.config.team.mode == TeamMode::Virtual).then(|| self.filter.add_instance(|i, _| poses[i]));
        let robot = &mut self.robots[q];
        robot.causal = Some(Cursor { instance: causal, next: k as isize, at: None });
        // The acausal instance starts at scan k too; its first step goes to k - 1.
        robot.acausal = acausal.map(|instance| Cursor { instance, next: k as isize - 1, at: Some(k) });
        robot.join = Some(JoinInfo { stamp_secs: t, via: Via::Encounter { observer: r, instance: kind, encounter: e } });
        self.encounters[e].outcome = Outcome::Joined;
        true
    }

    /// The data has ended: encounters after a robot's last kept scan are attached to
    /// it (and fire at once if its causal instance is already there).
    fn end_of_data(&mut self) {
        for r in 0..self.robots.len() {
            let robot = &mut self.robots[r];
            let Some(last) = robot.kept.len().checked_sub(1) else { continue };
            let rest: Vec<usize> = robot.pending.drain(..).collect();
            let passed = robot.causal.as_ref().is_some_and(|c| c.next as usize > last);
            robot.attached[last].extend(rest.iter().copied());
            if passed {
                for e in rest {
                    self.fire_one(r, InstanceKind::Causal, e);
                }
            }
        }
        self.retry_deferred(true);
    }

    // ---- Results ---------------------------------------------------------------

    pub fn robot_names(&self) -> Vec<String> {
        self.robots.iter().map(|r| r.name.clone()).collect()
    }

    pub fn encounters(&self) -> &[Encounter] {
        &self.encounters
    }

    pub fn timings(&self) -> &[UpdateTiming] {
        &self.timings
    }

    pub fn filter(&self) -> &ParticleFilter {
        &self.filter
    }

    /// The best particle's map, with whole beams: its own map when the particles
    /// trace whole beams, else drawn anew (`draw_best_map`).
    pub fn best_map(&self) -> TiledGrid {
        if let Some(closed) = &self.closed {
            return self.draw_closed_map(closed);
        }
        if self.config.grid.particle_free_m.is_infinite() {
            return self.filter.best().map.clone();
        }
        self.draw_best_map()
    }

    /// The best particle's map drawn anew with whole beams: the updates replayed in
    /// the order the filter made them, each instance at its pose on the particle's
    /// path, the beams on teammates dropped as they were. Kept between calls, so a
    /// call costs the updates since the last one while the best particle descends
    /// from the one drawn (`DrawnMap`).
    pub fn draw_best_map(&self) -> TiledGrid {
        let grid = &self.config.grid;
        let empty = || TiledGrid::with_threshold(grid.resolution_m, grid.occupied_threshold_log_odds);
        let radius = self.spec.robot_radius_m + self.config.team.teammate_margin_m;
        let mut drawn = self.drawn.lock().unwrap_or_else(|e| e.into_inner());
        let log = &self.update_log;
        let map = drawn.get_or_insert_with(|| DrawnMap::new(empty())).catch_up(
            empty,
            log.len(),
            |u| log[u].instance,
            self.filter.best(),
            |map, u, _, pose, now| {
                let u = &log[u];
                let scan = self.kept_scan(u.robot, u.kept);
                let others = u.teammates.iter().filter_map(|&j| now.get(j).copied().flatten());
                let masked = mask_near(others, radius, pose, &scan);
                integrate_scan(map, grid, pose, masked.as_ref().unwrap_or(&scan));
            },
        );
        map.clone()
    }

    pub fn grid_memory(&self) -> GridMemory {
        self.filter.grid_memory()
    }

    /// The map drawn with whole beams along the closed paths: the job's map, and the
    /// updates the filter made since at their carried poses (`ClosedLoops::correct`),
    /// each scan as the filter took it (the robots it saw masked out).
    fn draw_closed_map(&self, closed: &ClosedLoops) -> TiledGrid {
        let grid = &self.config.grid;
        let mut map = closed.map.clone();
        let since = &self.update_log[closed.updates.min(self.update_log.len())..];
        if since.is_empty() {
            return map;
        }
        let paths: Vec<InstancePath> = (0..self.robots.len()).map(|r| self.closed_path(r)).collect();
        for u in since {
            let i = self.robots[u.robot].kept[u.kept] as u32;
            let path = &paths[u.robot];
            if let Ok(k) = path.binary_search_by_key(&i, |x| x.0) {
                integrate_scan(&mut map, grid, &path[k].1, &self.kept_scan(u.robot, u.kept));
            }
        }
        map
    }

    /// Closes the loops of the whole team in one pose graph (`[loops]`, see
    /// `loops.rs` and `closing.rs`): a chain per robot along the best particle's paths
    /// of both its instances, loop edges within and across robots, and an edge for
    /// every encounter between two robots in the map (detector noise from team.toml).
    /// The trajectories and the map are then the closed paths'. None if `[loops]
    /// enabled` is off.
    pub fn close_loops(&mut self) -> Option<LoopStats> {
        let closed = self.loop_job()?.run();
        let stats = closed.stats;
        self.apply_loops(closed).expect("this mapper's own job");
        Some(stats)
    }

    /// The team's loop-closing problem as it stands (`closing.rs`, step 1), to run
    /// anywhere; None if `[loops] enabled` is off.
    pub fn loop_job(&self) -> Option<LoopJob> {
        if !self.config.loops.enabled {
            return None;
        }
        let paths: Vec<InstancePath> = (0..self.robots.len()).map(|r| self.filter_path(r)).collect();
        let stamps = paths
            .iter()
            .enumerate()
            .map(|(r, path)| path.iter().map(|&(i, _)| self.robots[r].stamps[i as usize]).collect())
            .collect();
        let scans = paths
            .iter()
            .enumerate()
            .map(|(r, path)| {
                let robot = &self.robots[r];
                path.iter()
                    .map(|&(i, _)| {
                        let p = self.kept_position(r, i as usize)?;
                        Some(TakenScan { record: robot.records[robot.kept[p]].clone(), mask: robot.kept_masks[p].clone() })
                    })
                    .collect()
            })
            .collect();
        let draws = self
            .update_log
            .iter()
            .filter_map(|u| {
                let i = self.robots[u.robot].kept[u.kept] as u32;
                paths[u.robot].binary_search_by_key(&i, |x| x.0).ok().map(|k| (u.robot, k))
            })
            .collect();
        let relations = self.encounter_relations(&paths);
        Some(LoopJob { paths, stamps, scans, relations, draws, updates: self.update_log.len(), config: self.config.clone() })
    }

    /// Keeps a solved job (`closing.rs`, step 3): the trajectories, the transforms
    /// and the map are its closed paths', carried on to the updates made since. A job
    /// of more updates than this mapper made (another mapper's) is refused.
    pub fn apply_loops(&mut self, closed: ClosedLoops) -> Result<(), String> {
        if closed.updates > self.update_log.len() || closed.paths.len() != self.robots.len() {
            return Err(format!(
                "a loop closing of {} updates and {} robots does not belong to this team ({} updates, {} robots)",
                closed.updates,
                closed.paths.len(),
                self.update_log.len(),
                self.robots.len()
            ));
        }
        self.closed = Some(closed);
        Ok(())
    }

    /// Robot r's path in scan order: the filter's, or after a loop closing its closed
    /// path carried on to the scans taken since.
    fn closed_path(&self, r: usize) -> InstancePath {
        let path = self.filter_path(r);
        match &self.closed {
            Some(closed) => closed.correct(r, &path),
            None => path,
        }
    }

    /// Robot r's path on the best particle, both instances, in scan order.
    fn filter_path(&self, r: usize) -> InstancePath {
        let (causal, acausal) = self.filter_instance_paths(r);
        let mut path: InstancePath = acausal.into_iter().chain(causal).collect();
        path.sort_by_key(|x| x.0);
        path.dedup_by_key(|x| x.0);
        path
    }

    /// The kept position of robot r's scan i, if it was kept.
    fn kept_position(&self, r: usize, i: usize) -> Option<usize> {
        self.robots[r].kept.binary_search(&i).ok()
    }

    /// Every encounter between two robots whose paths have a scan near its time (in
    /// the observers' log order), as a relation between those scans: the observer's motion from its scan to the
    /// encounter, the measurement, and the observed robot's motion from the
    /// encounter to its scan.
    fn encounter_relations(&self, paths: &[InstancePath]) -> Vec<Relation> {
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        if !(sxy > 0.0 && sth > 0.0) {
            return Vec::new();
        }
        let tolerance = self.config.team.join_time_s + self.config.team.stationary_update_s;
        let nearest = |r: usize, t: f64| -> Option<usize> {
            let robot = &self.robots[r];
            let path = &paths[r];
            let k = path.partition_point(|x| robot.stamps[x.0 as usize] < t);
            [k.checked_sub(1), (k < path.len()).then_some(k)]
                .into_iter()
                .flatten()
                .min_by(|&a, &b| {
                    let d = |j: usize| (robot.stamps[path[j].0 as usize] - t).abs();
                    d(a).total_cmp(&d(b))
                })
                .filter(|&j| (robot.stamps[path[j].0 as usize] - t).abs() <= tolerance)
        };
        // In the observers' log order, whichever order they were read in (a node's
        // pushes or a whole log), so that the graph is the same.
        let mut encounters: Vec<&Encounter> = self.encounters.iter().collect();
        encounters.sort_by_key(|e| (e.observer, e.key));
        encounters
            .into_iter()
            .filter_map(|e| {
                let q = e.observed?;
                let (ja, jb) = (nearest(e.observer, e.stamp_secs)?, nearest(q, e.stamp_secs)?);
                let (observer, observed) = (&self.robots[e.observer], &self.robots[q]);
                let (ia, ib) = (paths[e.observer][ja].0 as usize, paths[q][jb].0 as usize);
                let to_t = observer.motion_poses[ia].between(&observer.motion_at(e.stamp_secs));
                let from_t = observed.motion_at(e.stamp_secs).between(&observed.motion_poses[ib]);
                Some(Relation {
                    a: (e.observer, ja),
                    b: (q, jb),
                    z: to_t * e.pose * from_t,
                    sigma_xy_m: sxy,
                    sigma_theta_rad: sth,
                })
            })
            .collect()
    }

    /// The robots' front ends' counts and times together, when they run.
    pub fn lodometry_stats(&self) -> Option<LodometryStats> {
        let mut front_ends = self.robots.iter().filter_map(|r| r.front_end.as_ref().map(|f| f.stats()));
        let mut total = front_ends.next()?;
        for s in front_ends {
            total.add(&s);
        }
        Some(total)
    }

    /// Every particle's current pose of robot r's causal and acausal instances (empty
    /// for an instance robot r does not have).
    pub fn particle_poses(&self, r: usize) -> (Vec<Pose2>, Vec<Pose2>) {
        let robot = &self.robots[r];
        let poses = |c: &Option<Cursor>| match c {
            Some(c) => self.filter.particles.iter().filter_map(|p| p.instances.get(c.instance).map(|i| i.pose)).collect(),
            None => Vec::new(),
        };
        (poses(&robot.causal), poses(&robot.acausal))
    }

    /// The best particle's path of robot r's causal and acausal instances (scan index,
    /// pose), each in the order the instance drove it.
    /// After `close_loops`, the closed poses.
    pub fn instance_paths(&self, r: usize) -> (InstancePath, InstancePath) {
        let (mut causal, mut acausal) = self.filter_instance_paths(r);
        if self.closed.is_some() {
            let closed = self.closed_path(r);
            for (i, pose) in causal.iter_mut().chain(acausal.iter_mut()) {
                if let Ok(k) = closed.binary_search_by_key(i, |x| x.0) {
                    *pose = closed[k].1;
                }
            }
        }
        (causal, acausal)
    }

    /// The best particle's paths of robot r's instances, as the filter has them.
    fn filter_instance_paths(&self, r: usize) -> (InstancePath, InstancePath) {
        let best = self.filter.best();
        let robot = &self.robots[r];
        let path = |c: &Option<Cursor>| {
            c.as_ref().and_then(|c| best.instances.get(c.instance)).map(|i| PathNode::path(&i.path)).unwrap_or_default()
        };
        (path(&robot.causal), path(&robot.acausal))
    }

    /// Robot r's pose at every scan that entered the map, best particle: (scan index,
    /// stamp, pose). That is the span from the earliest to the latest scan its
    /// instances processed, and on to the last scan read once the causal instance has
    /// taken the last kept one (the scans after it were skipped by decimation); the
    /// skipped scans are chained by the motion source.
    pub fn trajectory(&self, r: usize) -> Vec<(usize, f64, Pose2)> {
        let path = self.closed_path(r);
        let robot = &self.robots[r];
        let Some((first, last)) = self.span(r, &path) else { return Vec::new() };
        let poses = chain_by_motion(&robot.motion_poses, &path);
        (first..=last).map(|i| (i, robot.stamps[i], poses[i])).collect()
    }

    /// The transform from robot r's odometry frame into the map at its last scan in
    /// the map: pose_in_map · odometry⁻¹ (ROS's `map -> <robot>/odom`), None while it
    /// is not in the map. After `close_loops`, the closed path's.
    pub fn map_from_odom(&self, r: usize) -> Option<Pose2> {
        let &(i, _, pose) = self.trajectory(r).last()?;
        Some(pose * self.robots[r].records[i].odom.inverse())
    }

    /// Scan index range [first, last] of robot r that entered the map (see
    /// `trajectory`), given its processed path sorted by scan index.
    fn span(&self, r: usize, path: &[(u32, Pose2)]) -> Option<(usize, usize)> {
        let robot = &self.robots[r];
        let (first, last) = (path.first()?.0 as usize, path.last()?.0 as usize);
        let caught_up = robot.causal.as_ref().is_some_and(|c| c.next as usize >= robot.kept.len());
        let last = if caught_up { robot.stamps.len() - 1 } else { last };
        Some((first, last.max(first)))
    }

    pub fn reports(&self) -> Vec<RobotReport> {
        (0..self.robots.len())
            .map(|r| {
                let robot = &self.robots[r];
                let (causal, acausal) = self.instance_paths(r);
                let mut path: Vec<(u32, Pose2)> = causal.iter().chain(&acausal).copied().collect();
                path.sort_by_key(|x| x.0);
                let in_map = self.span(r, &path);
                RobotReport {
                    name: robot.name.clone(),
                    scans: robot.records.len(),
                    scans_read: robot.stamps.len(),
                    kept: robot.kept.len(),
                    join: robot.join.clone(),
                    in_map,
                    updates: causal.len() + acausal.len(),
                    first_stamp: robot.records.first().map(|x| x.stamp_secs).unwrap_or(0.0),
                    last_stamp: robot.records.last().map(|x| x.stamp_secs).unwrap_or(0.0),
                }
            })
            .collect()
    }
}
