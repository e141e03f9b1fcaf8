//! What the team mapper gives back: each robot's paths and trajectory (closed ones
//! after loop closing), its `map -> odom` transform, the maps, reports and timings.

use super::*;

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
    /// Updates that moved it by raw odometry, its scan showing a teammate
    /// (`[team] odometry_near_teammates`).
    pub updates_by_odometry: usize,
    pub first_stamp: f64,
    pub last_stamp: f64,
    /// Its tries to join by map overlap (`overlap.rs`): searches made, matches
    /// counted, and the seconds they took.
    pub overlap_tries: u32,
    pub overlap_matches: u32,
    pub overlap_secs: f64,
    /// Headings searched over all its tries.
    pub overlap_headings: u64,
    /// Matches that did not count because a robot in the map saw through it there,
    /// or it through one (team.toml's `teammates_in_scans`).
    pub overlap_seen_through: u32,
    /// Joined at an encounter: where its scans fit the map then.
    pub overlap_check: Option<OverlapCheck>,
}

impl TeamMapper {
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

    /// The run is over: every particle but the best is dropped (`ParticleFilter::
    /// keep_best`), so that drawing and writing the outputs do not hold the others'
    /// grids.
    pub fn keep_best_particle(&mut self) {
        self.filter.keep_best();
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
        if let Some(closed) = &self.closed {
            let closed = closed.correct(r, &in_scan_order(&causal, &acausal));
            for (i, pose) in causal.iter_mut().chain(acausal.iter_mut()) {
                if let Ok(k) = closed.binary_search_by_key(i, |x| x.0) {
                    *pose = closed[k].1;
                }
            }
        }
        (causal, acausal)
    }

    /// The best particle's paths of robot r's instances, as the filter has them.
    pub(super) fn filter_instance_paths(&self, r: usize) -> (InstancePath, InstancePath) {
        let best = self.filter.best();
        let robot = &self.robots[r];
        let path = |c: &Option<Cursor>| {
            c.as_ref().and_then(|c| best.instances.get(c.instance)).map(|i| PathNode::path(&i.path)).unwrap_or_default()
        };
        (path(&robot.causal), path(&robot.acausal))
    }

    /// Robot r's path on the best particle, both instances, in scan order.
    pub(super) fn filter_path(&self, r: usize) -> InstancePath {
        let (causal, acausal) = self.filter_instance_paths(r);
        in_scan_order(&causal, &acausal)
    }

    /// The kept position of robot r's scan i, if it was kept.
    pub(super) fn kept_position(&self, r: usize, i: usize) -> Option<usize> {
        self.robots[r].kept.binary_search(&i).ok()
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
    pub(super) fn span(&self, r: usize, path: &[(u32, Pose2)]) -> Option<(usize, usize)> {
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
                    updates_by_odometry: robot.by_odometry.iter().filter(|&&b| b).count(),
                    first_stamp: robot.records.first().map(|x| x.stamp_secs).unwrap_or(0.0),
                    last_stamp: robot.records.last().map(|x| x.stamp_secs).unwrap_or(0.0),
                    overlap_tries: robot.overlap.tries,
                    overlap_matches: robot.overlap.matches,
                    overlap_secs: robot.overlap.secs,
                    overlap_headings: robot.overlap.headings,
                    overlap_seen_through: robot.overlap.seen_through,
                    overlap_check: robot.overlap.check,
                }
            })
            .collect()
    }
}

/// A robot's two instance paths as one, in scan order (the acausal pose where both
/// have the join scan).
fn in_scan_order(causal: &[(u32, Pose2)], acausal: &[(u32, Pose2)]) -> InstancePath {
    let mut path: InstancePath = acausal.iter().chain(causal).copied().collect();
    path.sort_by_key(|x| x.0);
    path.dedup_by_key(|x| x.0);
    path
}
