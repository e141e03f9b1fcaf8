//! The team's loop closing as a job that owns its inputs, so that it can run away
//! from the mapper: `fleetslam node` solves one in a thread every few seconds while
//! the filter goes on, `fleetslam team` one at the end (`TeamMapper::close_loops`).
//!
//! 1. `TeamMapper::loop_job` takes the snapshot: each robot's best-particle path
//!    (both instances, in scan order) with the scans as the filter took them and
//!    their motion-source poses (the motion edges follow lodometry's), the
//!    encounters as relations between path scans, and the filter's updates in order.
//! 2. `LoopJob::run` closes the loops in one graph (`loops::close_team_loops`) and
//!    draws the map with whole beams along the closed paths, in the filter's order.
//! 3. `TeamMapper::apply_loops` keeps the result (`ClosedLoops`). Until the next
//!    one, a scan the snapshot had is at its closed pose, and a scan the filter took
//!    since is carried from the nearest closed scan by the filter's own path
//!    (`ClosedLoops::correct`); the map is the drawn one plus those later scans. A
//!    robot that joined since keeps the filter's poses. Offline, the job covers every
//!    update, so nothing is carried.

use crate::config::{Config, SensorConfig};
use crate::frontend::select_points;
use crate::geometry::Pose2;
use crate::grid::TiledGrid;
use crate::input::ScanRecord;
use crate::loops::{close_team_loops, LoopStats, PathScan, Relation};
use crate::models::{draw_scans, integrate_scan, PreparedScan};

use super::*;

/// Whether the back end all but ignored so many encounters (`rejected_encounters`)
/// that the map likely holds a robot in the wrong place: at least `CONTRADICTED_MIN`
/// of them, and more than `CONTRADICTED_SHARE` of all. On the simulated teams'
/// healthy runs the share was 0-2.6%, and 55% after a false join by overlap
/// (docs/team.md).
fn encounters_contradict_map(stats: &LoopStats) -> bool {
    const CONTRADICTED_MIN: usize = 3;
    const CONTRADICTED_SHARE: f64 = 0.25;
    stats.rejected_encounters >= CONTRADICTED_MIN
        && stats.rejected_encounters as f64 > CONTRADICTED_SHARE * stats.encounter_edges as f64
}

/// A scan as the filter took it: the record, and the discs (x, y, radius, robot
/// frame) around the robots it saw, whose points were left out.
#[derive(Clone, Debug)]
pub(super) struct TakenScan {
    pub record: ScanRecord,
    pub mask: Vec<(f64, f64, f64)>,
}

impl TakenScan {
    pub fn prepare(&self, sensor: &SensorConfig) -> PreparedScan {
        prepare_taken(&self.record, &self.mask, sensor)
    }
}

/// A record's scan prepared, less the points in the discs `mask` (robots it saw).
pub(super) fn prepare_taken(record: &ScanRecord, mask: &[(f64, f64, f64)], sensor: &SensorConfig) -> PreparedScan {
    let scan = record.prepare(sensor);
    if mask.is_empty() {
        return scan;
    }
    scan.without_points_near(mask)
}

/// The team's loop-closing problem at one moment, owned (step 1).
#[derive(Debug)]
pub struct LoopJob {
    /// Each robot's path on the best particle, in scan order.
    pub(super) paths: Vec<InstancePath>,
    pub(super) stamps: Vec<Vec<f64>>,
    /// Each path scan's motion-source pose (lodometry or odometry).
    pub(super) motions: Vec<Vec<Pose2>>,
    /// Each path scan as the filter took it (None: not a kept scan).
    pub(super) scans: Vec<Vec<Option<TakenScan>>>,
    pub(super) relations: Vec<Relation>,
    /// The filter's updates in order, as (robot, position on its path).
    pub(super) draws: Vec<(usize, usize)>,
    /// How many updates the filter had made.
    pub(super) updates: usize,
    pub(super) config: Config,
}

/// A solved job (step 2), for `TeamMapper::apply_loops`.
#[derive(Debug)]
pub struct ClosedLoops {
    /// Each robot's closed path, in scan order.
    pub(super) paths: Vec<InstancePath>,
    /// The map drawn along the closed paths.
    pub(super) map: TiledGrid,
    /// The updates the job covered (the first `updates` of the filter's).
    pub(super) updates: usize,
    pub stats: LoopStats,
}

impl LoopJob {
    /// How many filter updates the snapshot holds.
    pub fn updates(&self) -> usize {
        self.updates
    }

    /// Step 2: the closed paths and the map along them.
    pub fn run(self) -> ClosedLoops {
        let c = &self.config;
        let points: Vec<Vec<Vec<(f64, f64)>>> = self
            .scans
            .iter()
            .map(|scans| {
                scans
                    .iter()
                    .map(|s| s.as_ref().map(|s| select_points(&s.prepare(&c.sensor), &c.lodometry)).unwrap_or_default())
                    .collect()
            })
            .collect();
        let chains: Vec<Vec<PathScan>> = (0..self.paths.len())
            .map(|r| {
                (0..self.paths[r].len())
                    .map(|k| PathScan {
                        world_from_robot: self.paths[r][k].1,
                        odom_from_robot: c.input.motion.steers_motion_edges().then(|| self.motions[r][k]),
                        stamp_secs: self.stamps[r][k],
                        points_in_robot: &points[r][k],
                    })
                    .collect()
            })
            .collect();
        let chain_refs: Vec<&[PathScan]> = chains.iter().map(|c| c.as_slice()).collect();
        let (poses, stats) = close_team_loops(&chain_refs, &self.relations, &c.lodometry, &c.loops, c.filter.parallel);
        let paths: Vec<InstancePath> = self
            .paths
            .iter()
            .zip(poses)
            .map(|(path, poses)| path.iter().zip(poses).map(|(&(i, _), p)| (i, p)).collect())
            .collect();
        let scan = |d: usize| {
            let (r, k) = self.draws[d];
            self.scans[r][k].as_ref().map(|scan| (paths[r][k].1, scan.prepare(&c.sensor)))
        };
        let map = draw_scans(&c.grid, self.draws.len(), scan, c.filter.parallel);
        ClosedLoops { paths, map, updates: self.updates, stats }
    }
}

impl ClosedLoops {
    /// Robot r's path, `filter` being the filter's path now (scan order): the closed
    /// pose at a scan the job had, else the filter's pose carried from the nearest
    /// (by scan index) closed scan: closed(a) · filter(a)⁻¹ · filter(i). The filter's
    /// path unchanged for a robot the job did not have.
    pub(super) fn correct(&self, r: usize, filter: &[(u32, Pose2)]) -> InstancePath {
        let closed = &self.paths[r];
        if closed.is_empty() {
            return filter.to_vec();
        }
        let nearest = |i: u32| -> usize {
            let k = closed.partition_point(|x| x.0 < i);
            match (k.checked_sub(1), (k < closed.len()).then_some(k)) {
                (Some(a), Some(b)) if closed[b].0 - i < i - closed[a].0 => b,
                (Some(a), _) => a,
                (None, b) => b.unwrap_or(0),
            }
        };
        filter
            .iter()
            .map(|&(i, pose)| {
                let (a, closed_a) = closed[nearest(i)];
                if a == i {
                    return (i, closed_a);
                }
                match filter.binary_search_by_key(&a, |x| x.0) {
                    Ok(f) => (i, closed_a * filter[f].1.between(&pose)),
                    Err(_) => (i, pose),
                }
            })
            .collect()
    }
}

impl TeamMapper {
    /// The map drawn with whole beams along the closed paths: the job's map, and the
    /// updates the filter made since at their carried poses (`ClosedLoops::correct`),
    /// each scan as the filter took it (the robots it saw masked out).
    pub(super) fn draw_closed_map(&self, closed: &ClosedLoops) -> TiledGrid {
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
        // The motion edges follow the motions the filter took (raw odometry's where
        // a robot's scan showed a teammate).
        let motions = paths
            .iter()
            .enumerate()
            .map(|(r, path)| {
                let kept_motion = self.robots[r].kept_motion_poses();
                let motion_of = |i: usize| match self.kept_position(r, i) {
                    Some(p) => kept_motion[p],
                    None => self.robots[r].motion_poses[i],
                };
                path.iter().map(|&(i, _)| motion_of(i as usize)).collect()
            })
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
        Some(LoopJob {
            paths,
            stamps,
            motions,
            scans,
            relations,
            draws,
            updates: self.update_log.len(),
            config: self.config.clone(),
        })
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
        // Encounters the graph all but ignored, many of them: a robot is in the map in
        // the wrong place, most likely from a false join. Said once, when it starts.
        let before = self.closed.as_ref().is_some_and(|c| encounters_contradict_map(&c.stats));
        if encounters_contradict_map(&closed.stats) && !before {
            let (rejected, total) = (closed.stats.rejected_encounters, closed.stats.encounter_edges);
            self.warnings.push(format!(
                "{rejected} of {total} encounters between robots in the map disagree with it by more than 9 \
                 standard deviations (the back end gave them under a tenth of their weight): a robot may have \
                 joined in the wrong place; encounters.csv lists who saw whom"
            ));
        }
        self.closed = Some(closed);
        Ok(())
    }

    /// Robot r's path in scan order: the filter's, or after a loop closing its closed
    /// path carried on to the scans taken since.
    pub(super) fn closed_path(&self, r: usize) -> InstancePath {
        let path = self.filter_path(r);
        match &self.closed {
            Some(closed) => closed.correct(r, &path),
            None => path,
        }
    }

    /// Each overlap join's match as a relation from its anchor scan to the joining
    /// scan, with the match's spread.
    fn overlap_relations(&self, paths: &[InstancePath]) -> Vec<Relation> {
        let on_path = |r: usize, i: usize| paths[r].binary_search_by_key(&(i as u32), |x| x.0).ok();
        self.robots
            .iter()
            .enumerate()
            .filter_map(|(r, robot)| {
                let Some(JoinInfo { via: Via::Overlap(o), .. }) = &robot.join else { return None };
                let (q, iq, z) = o.anchor?;
                Some(Relation {
                    a: (q, on_path(q, iq)?),
                    b: (r, on_path(r, o.scan)?),
                    z,
                    sigma_xy_m: o.sigma_xy_m,
                    sigma_theta_rad: o.sigma_theta_rad,
                })
            })
            .collect()
    }

    /// Every encounter between two robots whose paths have a scan near its time (in
    /// the observers' log order), as a relation between those scans: the observer's motion from its scan to the
    /// encounter, the measurement, and the observed robot's motion from the
    /// encounter to its scan.
    pub(super) fn encounter_relations(&self, paths: &[InstancePath]) -> Vec<Relation> {
        let overlaps = self.overlap_relations(paths);
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        if !(sxy > 0.0 && sth > 0.0) {
            return overlaps;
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
            .chain(overlaps)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn closed(paths: Vec<InstancePath>) -> ClosedLoops {
        ClosedLoops { paths, map: TiledGrid::with_threshold(0.05, 0.0), updates: 0, stats: LoopStats::default() }
    }

    #[test]
    fn a_scan_the_job_had_takes_its_closed_pose_and_a_later_one_the_filters_motion_since() {
        let shift = Pose2::new(1.0, -2.0, 0.5);
        let filter: InstancePath = (0..6u32).map(|i| (i, Pose2::new(i as f64, 0.1 * i as f64, 0.05 * i as f64))).collect();
        // The job had scans 1..=3, closed to the filter's poses moved by `shift`.
        let job: InstancePath = filter[1..4].iter().map(|&(i, p)| (i, shift * p)).collect();
        let path = closed(vec![job]).correct(0, &filter);
        assert_eq!(path.len(), filter.len());
        for ((i, p), (j, f)) in path.iter().zip(&filter) {
            assert_eq!(i, j);
            // Scans 0 (acausal, before the job's first) and 4, 5 (since) are carried by
            // the filter's motion from scan 1 and scan 3: the same rigid shift.
            let want = shift * *f;
            assert!((p.x - want.x).abs() < 1e-12 && (p.y - want.y).abs() < 1e-12 && (p.theta - want.theta).abs() < 1e-12, "{i}");
        }
    }

    #[test]
    fn a_robot_the_job_did_not_have_keeps_the_filters_path() {
        let filter: InstancePath = (0..3u32).map(|i| (i, Pose2::new(i as f64, 0.0, 0.0))).collect();
        assert_eq!(closed(vec![Vec::new()]).correct(0, &filter), filter);
    }
}
