//! Single-robot SLAM over a laser log (paper, sections III-A and IV-B).
//!
//! The mapper reads the log's scans in order and lets one through to the filter each
//! time the robot has moved far enough (decimation). It is driven in chunks by
//! `step`, so a caller can show progress or stop early; the partial map and
//! trajectory are available at any moment.

use crate::config::{Config, ConfigError, MotionSource};
use crate::filter::{DrawnMap, Motion, ParticleFilter, PathNode};
use crate::frontend::{select_points, Lodometry, LodometryStats};
use crate::geometry::Pose2;
use crate::grid::{GridMemory, TiledGrid};
use crate::input::{chain_by_motion, odometry_moves, scan_records, InputError, ScanRecord};
use crate::io::carmen::CarmenLog;
use crate::loops::{close_loops, LoopStats, PathScan};
use crate::models::scan::{detection_discs, DEFAULT_ROBOT_RADIUS_M};
use crate::models::{draw_scans, integrate_scan, PreparedScan};
use std::time::Instant;

#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    #[error(transparent)]
    Input(#[from] InputError),
    #[error(transparent)]
    Config(#[from] ConfigError),
}

/// Counts and timings of a run so far.
#[derive(Clone, Debug, Default)]
pub struct MapperStats {
    pub scans_read: usize,
    pub scans_used: usize,
    pub resamples: u64,
    /// Updates whose particles climbed (the refinement).
    pub refined_updates: u64,
    pub update_secs: Vec<f64>,
}

/// The best particle's path (scan index, pose) and its scans' end points (robot
/// frame): what loop closing takes.
pub type LoopInput = (Vec<(u32, Pose2)>, Vec<Vec<(f64, f64)>>);

pub struct SingleRobotMapper {
    config: Config,
    records: Vec<ScanRecord>,
    filter: ParticleFilter,
    /// The front end, when the action model is fed laser-stabilized odometry.
    lodometry: Option<Lodometry>,
    /// Whether the log's odometry moves at all (a log without odometry has it
    /// filled in as a constant).
    has_odometry: bool,
    /// The pose stream that moves the robot between scans (lodometry or raw
    /// odometry), one per scan read so far.
    motion_poses: Vec<Pose2>,
    next: usize,
    /// Index of the last scan that entered the filter.
    last_used: Option<usize>,
    update_secs: Vec<f64>,
    /// The best particle's map as drawn last.
    drawn: std::sync::Mutex<Option<DrawnMap>>,
    /// The log's detections of other robots (stamp, pose in this robot's frame): they
    /// mask the other robots out of this robot's scans (`[team] detection_mask_s`).
    seen: Vec<(f64, Pose2)>,
    /// The best particle's path after loop closing (`close_loops`), until more
    /// scans are read.
    closed: Option<Vec<(u32, Pose2)>>,
}

impl SingleRobotMapper {
    pub fn new(log: &CarmenLog, config: Config) -> Result<Self, SlamError> {
        config.validate("config")?;
        let records = scan_records(log, &config.input)?;
        let mut mapper = Self::from_records(records, config);
        mapper.seen = log.detections.iter().map(|d| (d.stamp_secs, d.observed_in_observer)).collect();
        mapper.seen.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(mapper)
    }

    pub fn from_records(records: Vec<ScanRecord>, config: Config) -> Self {
        let filter = ParticleFilter::new(&config);
        let lodometry = match config.input.motion {
            MotionSource::Lodometry => Some(Lodometry::new(config.lodometry.clone())),
            MotionSource::Odometry => None,
        };
        let has_odometry = odometry_moves(&records);
        SingleRobotMapper {
            config,
            motion_poses: Vec::with_capacity(records.len()),
            records,
            filter,
            lodometry,
            has_odometry,
            next: 0,
            last_used: None,
            update_secs: Vec::new(),
            drawn: std::sync::Mutex::new(None),
            seen: Vec::new(),
            closed: None,
        }
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn len(&self) -> usize {
        self.records.len()
    }

    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    pub fn done(&self) -> bool {
        self.next >= self.records.len()
    }

    pub fn records(&self) -> &[ScanRecord] {
        &self.records
    }

    /// Reads up to `max_scans` more scans; returns how many were read. With the front
    /// end on and `[filter] parallel`, the front end runs a few scans ahead on its own
    /// thread while the filter takes the scans it has done (the same results as one
    /// after the other).
    pub fn step(&mut self, max_scans: usize) -> usize {
        let end = (self.next + max_scans).min(self.records.len());
        let start = self.next;
        if end > start {
            self.closed = None;
        }
        let SingleRobotMapper {
            config,
            records,
            filter,
            lodometry,
            has_odometry,
            motion_poses,
            last_used,
            update_secs,
            seen,
            ..
        } = self;
        let (config, records, seen, has_odometry) = (&*config, &*records, &*seen, *has_odometry);
        let mut taker = Taker { config, records, seen, filter, motion_poses, last_used, update_secs };
        match lodometry.take() {
            Some(mut front_end) if config.filter.parallel && end - start > 1 => {
                let returned = std::thread::scope(|scope| {
                    let (tx, rx) = std::sync::mpsc::sync_channel(64);
                    let ahead = scope.spawn(move || {
                        for i in start..end {
                            let scan = prepare_scan(config, records, seen, i);
                            let r = &records[i];
                            let pose = front_end.push(r.stamp_secs, has_odometry.then_some(r.odom), &scan);
                            if tx.send((pose, scan)).is_err() {
                                break;
                            }
                        }
                        front_end
                    });
                    for (i, (pose, scan)) in (start..end).zip(rx.iter()) {
                        taker.take(i, pose, Some(scan));
                    }
                    ahead.join().ok()
                });
                *lodometry = returned;
            }
            Some(mut front_end) => {
                for i in start..end {
                    let scan = prepare_scan(config, records, seen, i);
                    let r = &records[i];
                    let pose = front_end.push(r.stamp_secs, has_odometry.then_some(r.odom), &scan);
                    taker.take(i, pose, Some(scan));
                }
                *lodometry = Some(front_end);
            }
            None => {
                for (i, r) in records.iter().enumerate().take(end).skip(start) {
                    taker.take(i, r.odom, None);
                }
            }
        }
        self.next = end;
        end - start
    }

    /// Scan i's end points, without those on the robots seen lately.
    fn prepare(&self, i: usize) -> PreparedScan {
        prepare_scan(&self.config, &self.records, &self.seen, i)
    }

    /// The front end's counts and timings, when it runs.
    pub fn lodometry_stats(&self) -> Option<LodometryStats> {
        self.lodometry.as_ref().map(|l| l.stats())
    }

    /// The motion source's pose (lodometry or odometry) of every scan read so far.
    pub fn motion_poses(&self) -> &[Pose2] {
        &self.motion_poses
    }

    pub fn stats(&self) -> MapperStats {
        MapperStats {
            scans_read: self.next,
            scans_used: self.update_secs.len(),
            resamples: self.filter.stats.resamples,
            refined_updates: self.filter.stats.refined_updates,
            update_secs: self.update_secs.clone(),
        }
    }

    pub fn filter(&self) -> &ParticleFilter {
        &self.filter
    }

    /// The run is over: every particle but the best is dropped (`ParticleFilter::
    /// keep_best`), so that drawing and writing the outputs do not hold the others'
    /// grids.
    pub fn keep_best_particle(&mut self) {
        self.filter.keep_best();
    }

    /// Every particle's current pose.
    pub fn particle_poses(&self) -> Vec<Pose2> {
        self.filter.particles.iter().filter_map(|p| p.instances.first().map(|i| i.pose)).collect()
    }

    /// The best particle's map, with whole beams: after `close_loops`, drawn anew
    /// along the closed path; else its own map when the particles trace whole beams,
    /// or drawn anew along its path (`[grid] particle_free_m`; kept between calls,
    /// see `DrawnMap`).
    pub fn best_map(&self) -> TiledGrid {
        let grid = &self.config.grid;
        if let Some(path) = &self.closed {
            let scan = |k: usize| Some((path[k].1, self.prepare(path[k].0 as usize)));
            return draw_scans(grid, path.len(), scan, self.config.filter.parallel);
        }
        if self.config.grid.particle_free_m.is_infinite() {
            return self.filter.best().map.clone();
        }
        let empty = || TiledGrid::with_threshold(grid.resolution_m, grid.occupied_threshold_log_odds);
        let mut drawn = self.drawn.lock().unwrap_or_else(|e| e.into_inner());
        let map = drawn.get_or_insert_with(|| DrawnMap::new(empty())).catch_up(
            empty,
            self.update_secs.len(),
            |_| 0,
            self.filter.best(),
            |map, _, tag, pose, _| integrate_scan(map, grid, pose, &self.prepare(tag as usize)),
        );
        map.clone()
    }

    pub fn grid_memory(&self) -> GridMemory {
        self.filter.grid_memory()
    }

    /// Closes the loops of the best particle's path so far (`[loops]`, see
    /// `loops.rs`): the trajectory and the map are then the closed path's, until
    /// more scans are read. None if `[loops] enabled` is off.
    pub fn close_loops(&mut self) -> Option<LoopStats> {
        if !self.config.loops.enabled {
            return None;
        }
        let (path, points) = self.loop_input();
        let scans: Vec<PathScan> = path
            .iter()
            .zip(&points)
            .map(|(&(tag, pose), points)| PathScan {
                world_from_robot: pose,
                odom_from_robot: self.config.input.motion.steers_motion_edges().then(|| self.motion_poses[tag as usize]),
                stamp_secs: self.records[tag as usize].stamp_secs,
                points_in_robot: points,
            })
            .collect();
        let (poses, stats) = close_loops(&scans, &self.config.lodometry, &self.config.loops, self.config.filter.parallel);
        self.closed = Some(path.iter().zip(poses).map(|(&(tag, _), pose)| (tag, pose)).collect());
        Some(stats)
    }

    /// What loop closing takes: the best particle's path before closing (scan index,
    /// pose) and each of its scans' end points in the robot frame.
    pub fn loop_input(&self) -> LoopInput {
        let path = self.filter_path();
        let points = path.iter().map(|&(tag, _)| select_points(&self.prepare(tag as usize), &self.config.lodometry)).collect();
        (path, points)
    }

    fn best_path(&self) -> Vec<(u32, Pose2)> {
        match &self.closed {
            Some(path) => path.clone(),
            None => self.filter_path(),
        }
    }

    fn filter_path(&self) -> Vec<(u32, Pose2)> {
        self.filter.best().instances.first().map(|r| PathNode::path(&r.path)).unwrap_or_default()
    }

    /// The best particle's pose at every scan read so far (after `close_loops`, the
    /// closed path's). A scan the filter skipped gets the pose chained by the motion
    /// source (lodometry or odometry) from the last scan it processed.
    pub fn trajectory(&self) -> Vec<Pose2> {
        chain_by_motion(&self.motion_poses, &self.best_path())
    }

    /// Indices of the scans that entered the filter (on the best particle's path).
    pub fn used_indices(&self) -> Vec<usize> {
        self.best_path().into_iter().map(|(tag, _)| tag as usize).collect()
    }
}

/// The filter's side of the mapper, borrowed while the front end runs ahead.
struct Taker<'a> {
    config: &'a Config,
    records: &'a [ScanRecord],
    seen: &'a [(f64, Pose2)],
    filter: &'a mut ParticleFilter,
    motion_poses: &'a mut Vec<Pose2>,
    last_used: &'a mut Option<usize>,
    update_secs: &'a mut Vec<f64>,
}

impl Taker<'_> {
    /// Scan i with its motion-source pose (and its end points, when the front end
    /// made them): if the robot moved enough since the last scan the filter took,
    /// one filter update.
    fn take(&mut self, i: usize, pose: Pose2, prepared: Option<PreparedScan>) {
        self.motion_poses.push(pose);
        let motion = match *self.last_used {
            None => {
                // The map's frame is the first scan's pose as the motion source has it.
                self.filter.add_instance(|_, _| pose);
                Motion::Stay
            }
            Some(j) => {
                let increment = self.motion_poses[j].between(&pose);
                if !self.config.decimation.keeps(&increment, 0.0, 0.0) {
                    return;
                }
                Motion::Forward(increment)
            }
        };
        let t0 = Instant::now();
        let prepared = prepared.unwrap_or_else(|| prepare_scan(self.config, self.records, self.seen, i));
        self.filter.update(0, motion, &prepared, i as u32);
        *self.last_used = Some(i);
        self.update_secs.push(t0.elapsed().as_secs_f64());
    }
}

/// Scan i's end points, without those on the robots seen lately (robots of the
/// usual radius, as a single log does not say theirs).
fn prepare_scan(config: &Config, records: &[ScanRecord], seen: &[(f64, Pose2)], i: usize) -> PreparedScan {
    let record = &records[i];
    let scan = record.prepare(&config.sensor);
    let (t, team) = (record.stamp_secs, &config.team);
    let from = seen.partition_point(|d| d.0 < t - team.detection_mask_s);
    let to = seen.partition_point(|d| d.0 <= t);
    let discs = detection_discs(&seen[from..to.max(from)], t, team, DEFAULT_ROBOT_RADIUS_M);
    if discs.is_empty() {
        return scan;
    }
    scan.without_points_near(&discs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::carmen::LaserScan;

    /// A robot driving 2 m down a corridor 2.5 m wide that ends in a wall, one scan
    /// every 0.05 m.
    fn corridor_records() -> Vec<ScanRecord> {
        (0..40)
            .map(|i| {
                let x = i as f64 * 0.05;
                let ranges: Vec<f32> = (0..181)
                    .map(|b| {
                        let a = -std::f64::consts::FRAC_PI_2 + b as f64 * std::f64::consts::PI / 180.0;
                        let to_wall = if a.sin() > 0.0 {
                            1.0 / a.sin()
                        } else if a.sin() < 0.0 {
                            -1.5 / a.sin()
                        } else {
                            9.0
                        };
                        let to_end = if a.cos() > 1e-6 { (6.0 - x) / a.cos() } else { 9.0 };
                        to_wall.min(to_end).min(9.0) as f32
                    })
                    .collect();
                let scan = LaserScan {
                    stamp_secs: i as f64 * 0.2,
                    ranges_m: ranges,
                    angle_min_rad: -std::f64::consts::FRAC_PI_2,
                    angle_increment_rad: std::f64::consts::PI / 180.0,
                    max_range_m: 20.0,
                    ..LaserScan::default()
                };
                ScanRecord { stamp_secs: scan.stamp_secs, odom: Pose2::new(x, 0.0, 0.0), scan }
            })
            .collect()
    }

    #[test]
    fn the_front_end_running_ahead_changes_nothing() {
        // The front end on its own thread ([filter] parallel) and in line must give
        // the same trajectory, bit for bit, whatever the chunk size.
        let run = |parallel: bool, chunk: usize| {
            let mut config = Config::default();
            config.filter.particles = 8;
            config.filter.parallel = parallel;
            let mut mapper = SingleRobotMapper::from_records(corridor_records(), config);
            while !mapper.done() {
                mapper.step(chunk);
            }
            (format!("{:?}", mapper.trajectory()), mapper.stats().scans_used, mapper.lodometry_stats().map(|s| s.matched))
        };
        let serial = run(false, 1000);
        assert!(serial.1 > 10);
        assert_eq!(run(true, 1000), serial);
        assert_eq!(run(true, 7), serial);
    }

    #[test]
    fn the_map_drawn_along_the_path_is_the_particles_own() {
        // With whole beams in the particles' maps, drawing the best particle's map
        // anew along its path must give that very map.
        let records = corridor_records();
        let mut config = Config::default();
        config.filter.particles = 8;
        config.grid.particle_free_m = f64::INFINITY;
        let mut mapper = SingleRobotMapper::from_records(records.clone(), config.clone());
        mapper.step(1000);
        let own = mapper.filter().best().map.clone();
        let mut drawn = TiledGrid::new(config.grid.resolution_m);
        for (tag, pose) in mapper.best_path() {
            integrate_scan(&mut drawn, &config.grid, &pose, &mapper.prepare(tag as usize));
        }
        assert!(mapper.best_path().len() > 10);
        assert_eq!(own.to_dense(), drawn.to_dense());
        // With end points only in the particles, the map written out still has whole beams.
        config.grid.particle_free_m = 0.0;
        let mut mapper = SingleRobotMapper::from_records(records, config);
        mapper.step(1000);
        let (cells, ..) = mapper.filter().best().map.to_dense();
        assert!(!cells.iter().any(|&l| l < 0.0), "end points only: no free cells in the particle's map");
        let (cells, ..) = mapper.best_map().to_dense();
        assert!(cells.iter().filter(|&&l| l < 0.0).count() > 1000, "the map written out has free space");
    }

    #[test]
    fn a_map_drawn_along_the_way_equals_one_drawn_at_the_end() {
        // The drawing kept between calls (continued or started over) must give the
        // map a single drawing at the end gives.
        let mut config = Config::default();
        config.filter.particles = 8;
        config.grid.particle_free_m = 0.0;
        let mut along = SingleRobotMapper::from_records(corridor_records(), config.clone());
        while !along.done() {
            along.step(3);
            along.best_map();
        }
        let mut once = SingleRobotMapper::from_records(corridor_records(), config);
        once.step(1000);
        assert_eq!(along.best_map().to_dense(), once.best_map().to_dense());
    }

    #[test]
    fn closed_loops_hold_until_more_scans_are_read() {
        // A corridor has no loop: closing leaves path and map as the filter has them
        // (the map drawn anew along the path), and reading on goes back to the filter.
        let mut config = Config::default();
        config.filter.particles = 8;
        let mut mapper = SingleRobotMapper::from_records(corridor_records(), config.clone());
        mapper.step(25);
        let (path, map) = (mapper.trajectory(), mapper.best_map().to_dense());
        let stats = mapper.close_loops().expect("[loops] is on by default");
        assert_eq!(stats.loop_edges, 0);
        assert_eq!(mapper.trajectory(), path);
        assert_eq!(mapper.best_map().to_dense(), map);
        mapper.step(1000);
        assert!(mapper.closed.is_none());
        assert_eq!(mapper.trajectory().len(), corridor_records().len());
        config.loops.enabled = false;
        let mut off = SingleRobotMapper::from_records(corridor_records(), config);
        off.step(1000);
        assert!(off.close_loops().is_none());
    }

    #[test]
    fn skipped_scans_are_chained_by_the_motion_source() {
        let motion: Vec<Pose2> = (0..5).map(|i| Pose2::new(i as f64, 0.0, 0.0)).collect();
        // The filter moved scan 2 up by 1 m; scans 3 and 4 follow it.
        let path = vec![(0, Pose2::new(0.0, 0.0, 0.0)), (2, Pose2::new(2.0, 1.0, 0.0))];
        let poses = chain_by_motion(&motion, &path);
        assert_eq!(poses.len(), 5);
        assert!((poses[1].x - 1.0).abs() < 1e-12 && poses[1].y.abs() < 1e-12);
        assert!((poses[4].x - 4.0).abs() < 1e-12 && (poses[4].y - 1.0).abs() < 1e-12);
    }
}
