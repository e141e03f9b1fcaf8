//! Joins from map overlap (issue 22): a robot that no robot in the map has seen
//! joins where its recent scans fit the map that the joined robots drew. The
//! paper's robots join only at a detection (section III-C); most fleets have no
//! detector, but their robots share a building. This is Cartographer's global
//! constraint search across trajectories, done only until a robot is in the map.
//!
//! 1. **When.** Every `[team] overlap_every` kept scans of a robot not in the map
//!    (none while a join by encounter waits for its scans: encounters stay first),
//!    once some robot is in the map.
//! 2. **The query.** Its kept scans over the last `overlap_span_m` of travel (every
//!    `QUERY_STEP`-th), laid out by its motion source around the newest one: a
//!    small local map, more telling than one scan.
//! 3. **The map.** The best particle's occupied cells, stamped into a coarse field
//!    (0.15 m) and its max pyramid; rebuilt once the filter has made
//!    `REBUILD_UPDATES` updates since.
//! 4. **The search.** Branch and bound (`frontend::matcher::branch_and_bound_on`)
//!    over the whole map finds the query's best pose exactly, at the headings that
//!    line its walls up with the map's: the peaks of the correlation of the two
//!    wall-direction histograms (the map's summed from every scan the filter took
//!    while a robot was out of the map, each turned by its pose on the best
//!    particle). A building's walls run a few ways, so this searches a fifth to a
//!    tenth of the headings; a query without walls searches them all. It
//!    counts when it scores at least `overlap_min_score`, when no place
//!    `overlap_exclusion_m` or more away scores within `overlap_margin` of it (a
//!    corridor that fits anywhere along itself does not count), and when the fine
//!    match there (a 0.05 m field of the occupied cells) fits: `overlap_min_quality`
//!    of the points on the map's walls, at most `overlap_max_conflict` of its beams
//!    contradicted by the map (an end point in the map's free space, a beam through
//!    its walls: a room like another, but another), and its spread (below) at most
//!    `MAX_SIGMA_M` and `MAX_SIGMA_RAD`. Where the robots show in each other's scans
//!    (team.toml's `teammates_in_scans`), nor may a robot in the map see through it
//!    there, nor it through one (`seen_through`): a place like another, where the
//!    robots stand otherwise.
//! 5. **Verification.** After a counted match, the robot's next queries (every
//!    `overlap_every / 2` kept scans) are matched near where it puts them (0.5 m,
//!    0.1 rad), against the same map; `overlap_verify` counted matches in a row that
//!    agree on where the robot's motion frame lies in the map (within 0.5 m and
//!    0.05 rad) join it. One that fails breaks the row, and the whole-map tries go
//!    on.
//! 6. **The join.** At the last of them, in every particle, the robot's causal (and,
//!    in virtual mode, acausal) instance starts at the matched pose, spread by the
//!    match's covariance: the inverse of the fine match's information, weighed as
//!    loop closing weighs its edges (`[loops] match_points`). The pose is the map
//!    frame's, the same in every particle: the particles' maps agree where they
//!    share ancestry, and where they do not the robot's next scans weigh them.
//!    From then on it is a join like any other. The back end gets the match as a
//!    relation to the joined robots' scan nearest the matched pose.
//! 7. **Encounters stay first.** A robot that joins at an encounter does not search;
//!    its scans at the join are matched once against the map, and a match that puts
//!    it elsewhere than the join did is reported, not applied.

use super::*;
use crate::frontend::field::SurfaceField;
use crate::frontend::lodometry::every_nth;
use crate::frontend::matcher::{branch_and_bound_on, match_scan, normal_equations, ScorePyramid, SearchWindow, Split};
use crate::frontend::select_points;
use crate::geometry::normalize_angle;
use crate::grid::CellState;
use crate::loops::{inverse3, Mat3};

/// Every this many kept scans of the span make the query.
const QUERY_STEP: usize = 4;
/// Query points farther than this from their scan are left out (the heading step
/// moves them by up to 0.16 m, about a coarse cell).
const QUERY_RANGE_M: f64 = 8.0;
/// Points that drive the coarse search (the fine match takes up to FINE_POINTS).
const SEARCH_POINTS: usize = 100;
const FINE_POINTS: usize = 800;
/// The coarse field's cells and the coarse heading step.
const COARSE_RESOLUTION_M: f64 = 0.15;
const COARSE_ANGLE_STEP_RAD: f64 = 0.02;
/// The whole-map search's headings are split into this many runs, searched side by
/// side (`frontend::matcher::Split`): the filter's threads wait for it.
const SEARCH_PARTS: usize = 2;
/// The map's field is rebuilt after this many filter updates.
const REBUILD_UPDATES: u64 = 50;
/// Matches agree when the motion frames they put in the map differ by at most this.
const AGREE_M: f64 = 0.5;
const AGREE_RAD: f64 = 0.05;
/// A match is verified within this much of where the first one puts the robot.
const CHECK_M: f64 = 0.5;
const CHECK_RAD: f64 = 0.1;
/// A match spread wider than this is not counted (it does not say where).
const MAX_SIGMA_M: f64 = 0.3;
const MAX_SIGMA_RAD: f64 = 0.1;
/// The spread's floor, added to the match's covariance.
const MIN_SIGMA_M: f64 = 0.01;
const MIN_SIGMA_RAD: f64 = 0.005;
/// A beam's last this many metres may cross the map's walls (its end point's wall
/// is drawn thick by the map's noise and the match's error).
const BEAM_END_M: f64 = 0.25;
/// Bins of the wall-direction histograms, over [0, π) (a wall has no sense).
const DIRECTION_BINS: usize = 90;
/// Consecutive points of a scan this close make a piece of wall.
const DIRECTION_GAP_M: f64 = 0.3;
/// The headings searched: within this many bins of each of the correlation's
/// highest peaks (at most MAX_PEAKS, each at least PEAK_FRACTION of the highest).
const PEAK_HALF_WIDTH_BINS: f64 = 2.0;
const MAX_PEAKS: usize = 2;
const PEAK_FRACTION: f64 = 0.5;
/// Stream key of the join noise of overlap joins.
const OVERLAP_KEY: u64 = 0x4F56_4552_0000_0000;
/// A robot in the map sees through a match's place when at least this many of its
/// beams aimed at the robot's disc there, and more than half of them, end beyond it.
const SEEN_THROUGH_MIN_BEAMS: usize = 3;
/// A beam ends beyond a disc when it ends this much past the disc's far side (the
/// poses' error).
const SEEN_THROUGH_MARGIN_M: f64 = 0.1;
/// A teammate's scan is compared only when it is this close in time to the match's.
const SEEN_THROUGH_MAX_DT_S: f64 = 0.5;

/// One robot's place recognition so far.
#[derive(Clone, Debug, Default)]
pub(super) struct OverlapState {
    /// Kept position of the last try.
    last_try: Option<usize>,
    /// The counted matches in a row, each as the map_from_motion it gives.
    run: Vec<Pose2>,
    /// Tries (searches made), matches counted, and the seconds they took.
    pub(super) tries: u32,
    pub(super) matches: u32,
    pub(super) secs: f64,
    /// Headings searched, over all tries.
    pub(super) headings: u64,
    /// Matches that did not count because a robot in the map saw through the robot
    /// there, or it through one (`seen_through`).
    pub(super) seen_through: u32,
    /// For a robot that joined at an encounter: where its scans fit the map then.
    pub(super) check: Option<OverlapCheck>,
}

/// A join by encounter checked against the map (step 7): the robot's scans at the
/// join fit the map `offset_m` and `offset_rad` from where the join put it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverlapCheck {
    pub stamp_secs: f64,
    pub offset_m: f64,
    pub offset_rad: f64,
    /// Within the verification's agreement (0.5 m, 0.05 rad).
    pub agrees: bool,
}

/// An overlap join, as `Via::Overlap` reports it and the back end takes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverlapJoin {
    /// The joining robot's scan (index) where it joined.
    pub scan: usize,
    /// The coarse score of the last match of the row, in [0, 1].
    pub score: f64,
    /// Its fine match's share of points on the map's walls.
    pub quality: f64,
    /// The spread the join pose was drawn with (the larger of x and y; heading).
    pub sigma_xy_m: f64,
    pub sigma_theta_rad: f64,
    /// The joined robot's scan nearest the matched pose (robot, scan index) and the
    /// matched pose in that scan's frame, on the best particle at the join.
    pub anchor: Option<(usize, usize, Pose2)>,
}

/// The map's coarse field and its pyramid, as of `updates` filter updates.
pub(super) struct OverlapMap {
    field: SurfaceField,
    pyramid: ScorePyramid,
    updates: u64,
    /// Centre of the occupied cells and the half-width that covers them.
    centre: (f64, f64),
    half_m: f64,
}

impl std::fmt::Debug for OverlapMap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OverlapMap").field("updates", &self.updates).finish_non_exhaustive()
    }
}

/// A beam: its origin and its end point.
type Beam = ((f64, f64), (f64, f64));

/// Step 2's query, in the frame of its newest scan: every end point, up to
/// FINE_POINTS of them with their scan's origin (the fine match takes their end
/// points), and those the search takes.
struct Query {
    all: Vec<(f64, f64)>,
    beams: Vec<Beam>,
    fine: Vec<(f64, f64)>,
    search: Vec<(f64, f64)>,
}

/// A counted match: robot pose in the map, its covariance, coarse score, quality.
struct Counted {
    pose: Pose2,
    covariance: Mat3,
    score: f64,
    quality: f64,
}

impl OverlapState {
    /// Kept scans from one try to the next: `every`, or half as many while a match
    /// waits to be verified.
    fn interval(&self, every: u32) -> usize {
        if self.run.is_empty() {
            every as usize
        } else {
            (every as usize / 2).max(1)
        }
    }
}

impl TeamMapper {
    /// Whether robots join by map overlap at all (not in known mode).
    fn overlap_on(&self) -> bool {
        self.config.team.join_by_overlap && self.config.team.mode != TeamMode::Known
    }

    /// Whether some robot may still join by overlap: then the map's wall directions
    /// are summed (step 4).
    pub(super) fn overlap_wanted(&self) -> bool {
        self.overlap_on() && self.robots.iter().any(|x| x.join.is_none())
    }

    /// Step 4: the wall directions of a scan the filter took, at the heading its
    /// instance has on the best particle, into the map's histogram.
    pub(super) fn add_map_directions(&mut self, instance: usize, scan: &PreparedScan) {
        let theta = self.filter.best().instances[instance].pose.theta;
        if self.overlap_directions.is_empty() {
            self.overlap_directions = vec![0.0; DIRECTION_BINS];
        }
        add_directions(&mut self.overlap_directions, &scan.hits_in_robot, theta);
    }

    /// Step 1: whether robot r, at its kept position p, tries to join by overlap now.
    pub(super) fn overlap_due(&self, r: usize, p: usize) -> bool {
        let team = &self.config.team;
        let robot = &self.robots[r];
        self.overlap_on()
            && robot.join.is_none()
            && robot.name != self.spec.origin
            && self.robots.iter().any(|x| x.join.is_some())
            && !self.deferred.iter().any(|&(_, _, e)| self.encounters[e].observed == Some(r))
            && robot.overlap.last_try.is_none_or(|last| p >= last + robot.overlap.interval(team.overlap_every))
    }

    /// Steps 2 to 6 for robot r at its kept position p.
    pub(super) fn try_overlap(&mut self, r: usize, p: usize) {
        let started = Instant::now();
        self.robots[r].overlap.last_try = Some(p);
        self.robots[r].overlap.tries += 1;
        let motion = self.robots[r].kept_pose(p);
        let predicted = self.robots[r].overlap.run.last().map(|&frame| frame * motion);
        let counted = self.overlap_match(r, p, predicted);
        let team = &self.config.team;
        let state = &mut self.robots[r].overlap;
        match counted {
            None => state.run.clear(),
            Some(m) => {
                state.matches += 1;
                let frame = m.pose * motion.inverse();
                let agrees = state.run.last().is_some_and(|last| {
                    let d = last.between(&frame);
                    d.x.hypot(d.y) <= AGREE_M && normalize_angle(d.theta).abs() <= AGREE_RAD
                });
                if !agrees {
                    state.run.clear();
                }
                state.run.push(frame);
                if state.run.len() >= team.overlap_verify as usize {
                    state.run.clear();
                    state.secs += started.elapsed().as_secs_f64();
                    self.join_by_overlap(r, p, &m);
                    return;
                }
            }
        }
        self.robots[r].overlap.secs += started.elapsed().as_secs_f64();
    }

    /// Step 7: robot q has just joined at an encounter, its causal instance at kept
    /// position k; where its scans up to k fit the map (one search of the whole map,
    /// as a first try; its scans are not in the map yet), if they fit one place, is
    /// compared with where the join put it. A match that contradicts the join is
    /// reported (`OverlapState::check`, a warning), not applied.
    pub(super) fn check_join_by_overlap(&mut self, q: usize, k: usize, instance: usize) {
        if !self.overlap_on() {
            return;
        }
        let started = Instant::now();
        let matched = self.overlap_match(q, k, None);
        self.robots[q].overlap.secs += started.elapsed().as_secs_f64();
        let Some(m) = matched else { return };
        let joined = self.filter.best().instances[instance].pose;
        let d = joined.between(&m.pose);
        let (offset_m, offset_rad) = (d.x.hypot(d.y), normalize_angle(d.theta).abs());
        let agrees = offset_m <= AGREE_M && offset_rad <= AGREE_RAD;
        let stamp_secs = self.robots[q].kept_stamp(k);
        if !agrees {
            self.warnings.push(format!(
                "{}: joined at an encounter at {stamp_secs:.3} s, but its scans fit the map {offset_m:.2} m and \
                 {offset_rad:.3} rad from there (score {:.2}; reported, not applied)",
                self.robots[q].name, m.score
            ));
        }
        self.robots[q].overlap.check = Some(OverlapCheck { stamp_secs, offset_m, offset_rad, agrees });
    }

    /// Steps 2 to 5: robot r's query at kept position p against the whole map, or,
    /// to verify a match, near the pose it `predicted`.
    fn overlap_match(&mut self, r: usize, p: usize, predicted: Option<Pose2>) -> Option<Counted> {
        let query = self.overlap_query(r, p)?;
        let (points, search_points) = (&query.fine, &query.search);
        let updates = self.filter.stats.updates;
        if self.overlap_map.as_ref().is_none_or(|m| updates >= m.updates + REBUILD_UPDATES) {
            self.overlap_map = overlap_map(&self.filter.best().map, updates);
        }
        let team = &self.config.team;
        let map = self.overlap_map.as_ref()?;
        let (centre, linear_m, headings, runner_up_fraction) = match predicted {
            // Verifying: near the prediction, where the first match was unambiguous.
            Some(at) => {
                let k = (CHECK_RAD / COARSE_ANGLE_STEP_RAD).ceil() as i64;
                let headings = (-k..=k).map(|i| at.theta + i as f64 * COARSE_ANGLE_STEP_RAD).collect();
                (at, CHECK_M, headings, f64::INFINITY)
            }
            None => {
                let mut query_directions = vec![0.0; DIRECTION_BINS];
                add_directions(&mut query_directions, &query.all, 0.0);
                let headings = candidate_headings(&query_directions, &self.overlap_directions);
                (Pose2::new(map.centre.0, map.centre.1, 0.0), map.half_m, headings, 1.0 - team.overlap_margin)
            }
        };
        self.robots[r].overlap.headings += headings.len() as u64;
        let wide = branch_and_bound_on(
            &map.pyramid,
            &map.field,
            search_points,
            &centre,
            linear_m,
            &headings,
            team.overlap_min_score,
            team.overlap_exclusion_m,
            runner_up_fraction,
            Split { parts: SEARCH_PARTS, parallel: self.config.filter.parallel },
        )?;
        if wide.runner_up.is_some() {
            return None;
        }
        let found = Pose2::new(wide.world_from_robot.x, wide.world_from_robot.y, normalize_angle(wide.world_from_robot.theta));
        let grid = &self.filter.best().map;
        let lodometry = &self.config.lodometry;
        let fine = fine_field(grid, points, &found, lodometry);
        let near = SearchWindow { linear_m: COARSE_RESOLUTION_M, angular_rad: COARSE_ANGLE_STEP_RAD };
        let search = LodometryConfig {
            prior_translation_sigma_m: COARSE_RESOLUTION_M,
            prior_rotation_sigma_rad: COARSE_ANGLE_STEP_RAD,
            ..lodometry.clone()
        };
        let result = match_scan(&fine, points, search_points, &found, near, &search);
        if result.quality < team.overlap_min_quality {
            return None;
        }
        let pose = result.world_from_robot;
        // The robot's own body, where teammates drew it into the map, is no wall.
        let own_radius = self.spec.robot_radius_m + team.teammate_margin_m;
        let conflict = conflict_share(grid, &fine, &query.beams, &pose, own_radius);
        if conflict > team.overlap_max_conflict {
            return None;
        }
        if self.spec.teammates_in_scans && self.seen_through(r, p, &pose) {
            self.robots[r].overlap.seen_through += 1;
            return None;
        }
        let (hessian, _) = normal_equations(&fine, points, &pose, lodometry.refine_residual_scale_m)?;
        let scale = self.config.loops.match_points / points.len() as f64;
        let info = hessian.map(|row| row.map(|v| v * scale));
        let mut covariance = inverse3(&info)?;
        covariance[0][0] += MIN_SIGMA_M * MIN_SIGMA_M;
        covariance[1][1] += MIN_SIGMA_M * MIN_SIGMA_M;
        covariance[2][2] += MIN_SIGMA_RAD * MIN_SIGMA_RAD;
        let spread_ok = covariance[0][0].max(covariance[1][1]) <= MAX_SIGMA_M * MAX_SIGMA_M
            && covariance[2][2] <= MAX_SIGMA_RAD * MAX_SIGMA_RAD;
        spread_ok.then_some(Counted { pose, covariance, score: wide.score, quality: result.quality })
    }

    /// Step 2: robot r's kept scans over the last `overlap_span_m` of travel up to
    /// kept position p, in the frame of p, each scan's in beam order: (all points,
    /// the search's), if enough.
    fn overlap_query(&self, r: usize, p: usize) -> Option<Query> {
        let robot = &self.robots[r];
        let lodometry = &self.config.lodometry;
        let here = robot.kept_pose(p);
        let mut points = Vec::new();
        let mut beams = Vec::new();
        let mut travel = 0.0;
        let mut q = p;
        // Scans since the last one taken, back from p.
        let mut skipped = 0;
        loop {
            if skipped == 0 {
                let to_here = here.between(&robot.kept_pose(q)).transform();
                let scan = self.kept_scan(r, q);
                let origin = to_here.apply(scan.origin_in_robot.0, scan.origin_in_robot.1);
                for (x, y) in select_points(&scan, lodometry) {
                    if (x - scan.origin_in_robot.0).hypot(y - scan.origin_in_robot.1) <= QUERY_RANGE_M {
                        let point = to_here.apply(x, y);
                        points.push(point);
                        beams.push((origin, point));
                    }
                }
            }
            skipped = (skipped + 1) % QUERY_STEP;
            if q == 0 {
                break;
            }
            travel += robot.kept_pose(q - 1).between(&robot.kept_pose(q)).translation_norm();
            if travel > self.config.team.overlap_span_m {
                break;
            }
            q -= 1;
        }
        if points.len() < lodometry.min_match_points {
            return None;
        }
        let search = every_nth(&points, SEARCH_POINTS);
        let beams = every_nth(&beams, FINE_POINTS);
        let fine = beams.iter().map(|&(_, point)| point).collect();
        Some(Query { beams, all: points, fine, search })
    }

    /// Step 6: robot r joins at kept position p, at the counted match `m`.
    fn join_by_overlap(&mut self, r: usize, p: usize, m: &Counted) {
        let spread = cholesky3(&m.covariance);
        let seed = self.filter.seed();
        let key = ((r as u64) << 32) | p as u64;
        let poses: Vec<Pose2> = (0..self.filter.particles.len())
            .map(|i| {
                let mut rng = stream(seed, OVERLAP_KEY ^ mix64(key), i as u64);
                let z: [f64; 3] = std::array::from_fn(|_| rng.sample(StandardNormal));
                let d: [f64; 3] = std::array::from_fn(|a| (0..3).map(|b| spread[a][b] * z[b]).sum());
                Pose2::new(m.pose.x + d[0], m.pose.y + d[1], m.pose.theta + d[2])
            })
            .collect();
        let anchor = self.overlap_anchor(r, &m.pose);
        let join = OverlapJoin {
            scan: self.robots[r].kept[p],
            score: m.score,
            quality: m.quality,
            sigma_xy_m: m.covariance[0][0].max(m.covariance[1][1]).sqrt(),
            sigma_theta_rad: m.covariance[2][2].sqrt(),
            anchor,
        };
        let stamp = self.robots[r].kept_stamp(p);
        self.start_instances(r, p, &poses, JoinInfo { stamp_secs: stamp, via: Via::Overlap(join) });
    }

    /// Whether robot r at `pose` (map frame) at its kept position p contradicts what
    /// the robots in the map saw then: a joined robot's scan nearest in time (within
    /// SEEN_THROUGH_MAX_DT_S) sees through r's disc there, or r's own scan sees through that
    /// robot's (`sees_through`). Each robot at the scan's time: the best particle's
    /// pose at its nearest path node, moved on by its motion source. Two discs that
    /// overlap are left alone (`sees_through`).
    fn seen_through(&self, r: usize, p: usize, pose: &Pose2) -> bool {
        let radius = self.spec.robot_radius_m;
        let sensor = SensorConfig { clear_on_no_return: true, ..self.config.sensor.clone() };
        let me = &self.robots[r];
        let t = me.kept_stamp(p);
        // r at time s: the match's pose moved on by r's motion source.
        let me_at = |s: f64| *pose * me.kept_pose(p).between(&me.motion_at(s));
        let my_scan = me.records[me.kept[p]].prepare(&sensor);
        (0..self.robots.len()).filter(|&q| q != r && self.robots[q].join.is_some()).any(|q| {
            let other = &self.robots[q];
            let path = self.filter_path(q);
            let stamp = |i: u32| other.stamps[i as usize];
            let Some(&(node, at)) = path.iter().min_by(|a, b| (stamp(a.0) - t).abs().total_cmp(&(stamp(b.0) - t).abs())) else {
                return false;
            };
            let other_at = |s: f64| at * other.motion_poses[node as usize].between(&other.motion_at(s));
            // q's scan nearest t among those read (stamps may go backwards).
            let Some((j, &tj)) = other.stamps.iter().enumerate().min_by(|a, b| (a.1 - t).abs().total_cmp(&(b.1 - t).abs()))
            else {
                return false;
            };
            if (tj - t).abs() > SEEN_THROUGH_MAX_DT_S {
                return false;
            }
            let their_scan = other.records[j].prepare(&sensor);
            sees_through(&other_at(tj), &their_scan, &me_at(tj), radius)
                || sees_through(&me_at(t), &my_scan, &other_at(t), radius)
        })
    }

    /// The joined robots' scan nearest `pose` on the best particle, and `pose` in
    /// its frame.
    fn overlap_anchor(&self, r: usize, pose: &Pose2) -> Option<(usize, usize, Pose2)> {
        (0..self.robots.len())
            .filter(|&q| q != r && self.robots[q].join.is_some())
            .flat_map(|q| self.filter_path(q).into_iter().map(move |(i, at)| (q, i as usize, at)))
            .min_by(|a, b| {
                let d = |x: &Pose2| (x.x - pose.x).hypot(x.y - pose.y);
                d(&a.2).total_cmp(&d(&b.2))
            })
            .map(|(q, i, at)| (q, i, at.between(pose)))
    }
}

/// The share of the query's beams (origin, end point; query frame) that the map
/// contradicts with the query at `pose`: an end point where the map has seen free
/// space, away from its walls (`fine` has no wall within its reach), or a beam that
/// passes through a wall of the map short of its end point (by more than
/// BEAM_END_M) and beyond `own_radius_m` of its origin (the robot's own body, which
/// teammates that saw it drew into the map). A room like another, but another: its
/// furniture and doors differ.
fn conflict_share(grid: &TiledGrid, fine: &SurfaceField, beams: &[Beam], pose: &Pose2, own_radius_m: f64) -> f64 {
    if beams.is_empty() {
        return 0.0;
    }
    let to_world = pose.transform();
    let step = 0.5 * grid.resolution_m();
    let conflicts = beams
        .iter()
        .filter(|&&(origin, point)| {
            let (ox, oy) = to_world.apply(origin.0, origin.1);
            let (px, py) = to_world.apply(point.0, point.1);
            if fine.nearest_at(px, py).is_none() && grid.state(grid.cell_of(px, py)) == CellState::Free {
                return true;
            }
            let length = (px - ox).hypot(py - oy);
            let free_length = length - BEAM_END_M;
            let n = (free_length / step).floor().max(0.0) as usize;
            let first = (own_radius_m / step).ceil() as usize;
            (first.max(1)..=n).any(|k| {
                let f = k as f64 * step / length;
                grid.state(grid.cell_of(ox + f * (px - ox), oy + f * (py - oy))) == CellState::Occupied
            })
        })
        .count();
    conflicts as f64 / beams.len() as f64
}

/// Whether a robot at `observer` (map frame) with `scan` sees through a disc of
/// `radius_m` round `seen`'s position: at least SEEN_THROUGH_MIN_BEAMS of its beams
/// (returns and no-returns) aimed at the disc, and more than half of them, end more
/// than SEEN_THROUGH_MARGIN_M beyond it. A robot there would have stopped them. A
/// beam stopped short of the disc (something between) says nothing; nor do discs
/// that overlap (the observer's own body).
fn sees_through(observer: &Pose2, scan: &PreparedScan, seen: &Pose2, radius_m: f64) -> bool {
    if (observer.x - seen.x).hypot(observer.y - seen.y) < 2.0 * radius_m {
        return false;
    }
    let to_world = observer.transform();
    let origin = to_world.apply(scan.origin_in_robot.0, scan.origin_in_robot.1);
    let ends = scan.hits_in_robot.iter().chain(&scan.clear_ends_in_robot).map(|&(x, y)| to_world.apply(x, y));
    let (through, aimed) = beams_through_disc(origin, ends, (seen.x, seen.y), radius_m);
    through >= SEEN_THROUGH_MIN_BEAMS && 2 * through > aimed
}

/// Of the beams from `origin` to each of `ends` whose line passes within `radius_m`
/// of `centre`, the centre more than `radius_m` ahead of the origin along it: (how
/// many end more than SEEN_THROUGH_MARGIN_M beyond the disc's far side, how many).
fn beams_through_disc(
    origin: (f64, f64),
    ends: impl Iterator<Item = (f64, f64)>,
    centre: (f64, f64),
    radius_m: f64,
) -> (usize, usize) {
    let (cx, cy) = (centre.0 - origin.0, centre.1 - origin.1);
    let (mut through, mut aimed) = (0, 0);
    for (ex, ey) in ends {
        let (dx, dy) = (ex - origin.0, ey - origin.1);
        let length = dx.hypot(dy);
        if length == 0.0 {
            continue;
        }
        // The centre's distance along the beam and off it.
        let along = (cx * dx + cy * dy) / length;
        let off = (cx * dy - cy * dx) / length;
        if along <= radius_m || off.abs() > radius_m {
            continue;
        }
        aimed += 1;
        if length > along + radius_m + SEEN_THROUGH_MARGIN_M {
            through += 1;
        }
    }
    (through, aimed)
}

/// Adds the directions (turned by `theta`) of the pieces of wall between
/// consecutive points to a histogram over [0, π), one count per piece.
fn add_directions(histogram: &mut [f64], points: &[(f64, f64)], theta: f64) {
    let bins = histogram.len();
    let per_rad = bins as f64 / std::f64::consts::PI;
    for pair in points.windows(2) {
        let (dx, dy) = (pair[1].0 - pair[0].0, pair[1].1 - pair[0].1);
        if dx * dx + dy * dy > DIRECTION_GAP_M * DIRECTION_GAP_M || (dx == 0.0 && dy == 0.0) {
            continue;
        }
        let angle = (dy.atan2(dx) + theta).rem_euclid(std::f64::consts::PI);
        histogram[((angle * per_rad) as usize).min(bins - 1)] += 1.0;
    }
}

/// Step 4's headings (absolute, on the coarse step over [-π, π)): those near the
/// peaks of the circular correlation of the query's and the map's wall
/// directions, both at heading s where the query's walls turned by s lie on the
/// map's, and s + π. Every heading when either histogram is empty.
fn candidate_headings(query: &[f64], map: &[f64]) -> Vec<f64> {
    use std::f64::consts::PI;
    let steps = (2.0 * PI / COARSE_ANGLE_STEP_RAD).round() as usize;
    let all = || (0..steps).map(|k| -PI + k as f64 * COARSE_ANGLE_STEP_RAD).collect();
    let bins = query.len();
    if map.len() != bins || query.iter().sum::<f64>() == 0.0 || map.iter().sum::<f64>() == 0.0 {
        return all();
    }
    let smooth = |h: &[f64]| -> Vec<f64> {
        (0..bins).map(|b| 0.25 * h[(b + bins - 1) % bins] + 0.5 * h[b] + 0.25 * h[(b + 1) % bins]).collect()
    };
    let (q, m) = (smooth(query), smooth(map));
    let correlation: Vec<f64> = (0..bins).map(|s| (0..bins).map(|b| q[b] * m[(b + s) % bins]).sum()).collect();
    let highest = correlation.iter().copied().fold(0.0, f64::max);
    let mut peaks: Vec<usize> = (0..bins)
        .filter(|&s| {
            let c = correlation[s];
            c >= PEAK_FRACTION * highest && c >= correlation[(s + bins - 1) % bins] && c > correlation[(s + 1) % bins]
        })
        .collect();
    peaks.sort_by(|&a, &b| correlation[b].total_cmp(&correlation[a]).then(a.cmp(&b)));
    peaks.truncate(MAX_PEAKS);
    let bin_rad = PI / bins as f64;
    let half = PEAK_HALF_WIDTH_BINS * bin_rad + 0.5 * bin_rad;
    let near = |theta: f64| {
        peaks.iter().any(|&s| {
            let centre = (s as f64 + 0.5) * bin_rad;
            [centre, centre + PI].iter().any(|c| normalize_angle(theta - c).abs() <= half)
        })
    };
    let headings: Vec<f64> = (0..steps).map(|k| -PI + k as f64 * COARSE_ANGLE_STEP_RAD).filter(|&t| near(t)).collect();
    if headings.is_empty() {
        all()
    } else {
        headings
    }
}

/// Step 3: the coarse field of a grid's occupied cells and its pyramid; None for a
/// map with none.
fn overlap_map(grid: &TiledGrid, updates: u64) -> Option<OverlapMap> {
    let res = grid.resolution_m();
    let cells: Vec<(f64, f64)> = grid.occupied_cells().map(|c| grid.cell_center(c)).collect();
    let (x0, y0, x1, y1) =
        cells.iter().fold((f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY), |(a, b, c, d), &(x, y)| {
            (a.min(x), b.min(y), c.max(x), d.max(y))
        });
    if !x0.is_finite() {
        return None;
    }
    let distance = 2.0 * COARSE_RESOLUTION_M;
    let pad = distance + COARSE_RESOLUTION_M + res;
    let mut field = SurfaceField::new(COARSE_RESOLUTION_M, distance, COARSE_RESOLUTION_M);
    field.reset(x0 - pad, y0 - pad, x1 + pad, y1 + pad);
    for &c in &cells {
        field.stamp_point(c);
    }
    let half_m = 0.5 * (x1 - x0).max(y1 - y0) + pad;
    let n = (half_m / COARSE_RESOLUTION_M).ceil() as i64;
    let pyramid = ScorePyramid::new(&field, ScorePyramid::depth_for(2 * n + 1));
    Some(OverlapMap { field, pyramid, updates, centre: (0.5 * (x0 + x1), 0.5 * (y0 + y1)), half_m })
}

/// The fine field (the front end's cells) of the grid's occupied cells where the
/// query's points fall at `found`, with room for the fine search.
fn fine_field(grid: &TiledGrid, points: &[(f64, f64)], found: &Pose2, lodometry: &LodometryConfig) -> SurfaceField {
    let to_world = found.transform();
    let (mut x0, mut y0, mut x1, mut y1) = (found.x, found.y, found.x, found.y);
    for &(x, y) in points {
        let (wx, wy) = to_world.apply(x, y);
        (x0, y0, x1, y1) = (x0.min(wx), y0.min(wy), x1.max(wx), y1.max(wy));
    }
    let distance = lodometry.field_max_distance_m;
    let pad = COARSE_RESOLUTION_M + COARSE_ANGLE_STEP_RAD * QUERY_RANGE_M + distance + lodometry.resolution_m;
    let (x0, y0, x1, y1) = (x0 - pad, y0 - pad, x1 + pad, y1 + pad);
    let mut field = SurfaceField::new(lodometry.resolution_m, distance, lodometry.score_sigma_m);
    field.reset(x0, y0, x1, y1);
    let (lo, hi) = (grid.cell_of(x0, y0), grid.cell_of(x1, y1));
    for cy in lo.1..=hi.1 {
        for cx in lo.0..=hi.0 {
            if grid.state((cx, cy)) == CellState::Occupied {
                field.stamp_point(grid.cell_center((cx, cy)));
            }
        }
    }
    field
}

/// The lower-triangular L with L Lᵀ = m, for a positive definite m (else its
/// diagonal's square roots).
fn cholesky3(m: &Mat3) -> Mat3 {
    let mut l = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let d = m[i][i] - s;
                if d <= 0.0 {
                    return std::array::from_fn(|a| std::array::from_fn(|b| if a == b { m[a][a].max(0.0).sqrt() } else { 0.0 }));
                }
                l[i][i] = d.sqrt();
            } else {
                l[i][j] = (m[i][j] - s) / l[j][j];
            }
        }
    }
    l
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points 0.05 m apart along the walls of a 4 x 3 m room with a 1 m wall
    /// across at 30°, turned by `theta`.
    fn room(theta: f64) -> Vec<(f64, f64)> {
        let mut points = Vec::new();
        let mut wall = |(ax, ay): (f64, f64), (bx, by): (f64, f64)| {
            let n = ((bx - ax).hypot(by - ay) / 0.05) as usize;
            points.extend((0..=n).map(|k| {
                let f = k as f64 / n as f64;
                let (x, y) = (ax + f * (bx - ax), ay + f * (by - ay));
                (theta.cos() * x - theta.sin() * y, theta.sin() * x + theta.cos() * y)
            }));
        };
        wall((0.0, 0.0), (4.0, 0.0));
        wall((4.0, 0.0), (4.0, 3.0));
        wall((4.0, 3.0), (0.0, 3.0));
        wall((0.0, 3.0), (0.0, 0.0));
        wall((1.0, 1.0), (1.0 + 30f64.to_radians().cos(), 1.0 + 30f64.to_radians().sin()));
        points
    }

    #[test]
    fn the_headings_searched_line_the_query_walls_up_with_the_maps() {
        let mut map = vec![0.0; DIRECTION_BINS];
        add_directions(&mut map, &room(0.0), 0.0);
        let all = candidate_headings(&[0.0; DIRECTION_BINS], &map);
        assert_eq!(all.len(), (2.0 * std::f64::consts::PI / COARSE_ANGLE_STEP_RAD).round() as usize);
        for turn in [0.0, 0.7, -2.0, 3.0] {
            // The robot's frame is the room's turned by `turn`: its walls, in its frame,
            // are the room's turned back.
            let mut query = vec![0.0; DIRECTION_BINS];
            add_directions(&mut query, &room(-turn), 0.0);
            let headings = candidate_headings(&query, &map);
            assert!(headings.len() * 5 < all.len(), "{turn}: {} headings", headings.len());
            let nearest = headings.iter().map(|&h| normalize_angle(h - turn).abs()).fold(f64::INFINITY, f64::min);
            assert!(nearest <= COARSE_ANGLE_STEP_RAD, "{turn}: nearest {nearest}");
        }
    }

    /// A 180° scan at 1° from the origin, facing +x, in a 10 m square room, with a
    /// disc of `radius` at each of `discs` (centres) in it.
    fn scan_in_room(discs: &[(f64, f64)], radius: f64) -> PreparedScan {
        let ranges: Vec<f32> = (0..181)
            .map(|i| {
                let a = (-90.0 + i as f64).to_radians();
                let (dx, dy) = (a.cos(), a.sin());
                let wall = [dx, dy].iter().filter(|d| d.abs() > 1e-12).map(|d| 5.0 / d.abs()).fold(f64::INFINITY, f64::min);
                let disc = discs
                    .iter()
                    .filter_map(|&(cx, cy)| {
                        let along = cx * dx + cy * dy;
                        let off2 = cx * cx + cy * cy - along * along;
                        (along > 0.0 && off2 <= radius * radius).then(|| along - (radius * radius - off2).sqrt())
                    })
                    .fold(f64::INFINITY, f64::min);
                wall.min(disc) as f32
            })
            .collect();
        let sensor = SensorConfig { clear_on_no_return: true, ..SensorConfig::default() };
        PreparedScan::new(&ranges, -std::f64::consts::FRAC_PI_2, 1f64.to_radians(), 20.0, &Pose2::IDENTITY, &sensor)
    }

    #[test]
    fn a_robot_sees_through_a_disc_where_nothing_stands_but_not_through_one_that_does() {
        let (me, r) = (Pose2::IDENTITY, 0.2);
        let there = Pose2::new(3.0, 0.5, 1.0);
        // Empty room: about 2 asin(0.2 / 3.04) = 7.5 beams aimed at the disc, all past it.
        let empty = scan_in_room(&[], r);
        let ends = || empty.hits_in_robot.iter().copied();
        let (through, aimed) = beams_through_disc((0.0, 0.0), ends(), (there.x, there.y), r);
        assert!((7..=8).contains(&aimed) && through == aimed, "{through} of {aimed}");
        assert!(sees_through(&me, &empty, &there, r));
        // A robot standing there stops them.
        let seen = scan_in_room(&[(3.0, 0.5)], r);
        assert_eq!(beams_through_disc((0.0, 0.0), seen.hits_in_robot.iter().copied(), (3.0, 0.5), r), (0, aimed));
        assert!(!sees_through(&me, &seen, &there, r));
        // Something in between hides the place: no beam says anything of it.
        let hidden = scan_in_room(&[(1.5, 0.25)], 0.3);
        assert!(!sees_through(&me, &hidden, &there, r));
        // A place behind the laser, or a disc on the observer's own body, is not seen.
        assert!(!sees_through(&me, &empty, &Pose2::new(-3.0, 0.0, 0.0), r));
        assert!(!sees_through(&me, &empty, &Pose2::new(0.3, 0.0, 0.0), r));
        // The observer's pose turns and moves its beams: turned a half turn, it looks away.
        assert!(!sees_through(&Pose2::new(0.0, 0.0, std::f64::consts::PI), &empty, &there, r));
        assert!(sees_through(&Pose2::new(-1.0, 0.0, 0.0), &empty, &Pose2::new(2.0, 0.5, 0.0), r));
    }

    #[test]
    fn cholesky_factors_a_covariance() {
        let m = [[0.04, 0.01, 0.002], [0.01, 0.09, -0.003], [0.002, -0.003, 0.01]];
        let l = cholesky3(&m);
        for a in 0..3 {
            for b in 0..3 {
                let v: f64 = (0..3).map(|k| l[a][k] * l[b][k]).sum();
                assert!((v - m[a][b]).abs() < 1e-12, "{a} {b}: {v} vs {}", m[a][b]);
            }
        }
    }
}
