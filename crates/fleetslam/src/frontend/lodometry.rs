//! The lodometry pipeline: predict, match against the local map, fall back to raw
//! odometry when matching cannot be trusted, and grow the local map.
//!
//! Per scan:
//! 1. **Predict.** The raw odometry increment since the last scan whose odometry
//!    was fresh, applied from that scan's lodometric pose. A repeated odometry
//!    pose (a stream that froze, or a robot that stands still) and a log without
//!    odometry predict constant velocity instead; without odometry the search
//!    window is the wide one.
//! 2. **Fall back** to the prediction, without matching, after a gap in the data
//!    (`max_gap_secs`), or with too few end points (`min_match_points`).
//! 3. **Match** in the window around the prediction. A doubtful match (best pose on
//!    the window's border, or inlier fraction below `retry_below_quality`) is
//!    retried from the constant-velocity prediction and in the wide window. A
//!    final inlier fraction below `min_match_quality` falls back to the
//!    prediction.
//! 4. **Grow the map** with matched scans once the robot has moved
//!    `keyscan_min_distance_m` or turned `keyscan_min_rotation_rad` since the last
//!    keyscan; after `reset_after_failures` fallbacks in a row the map restarts
//!    from the current scan.
//!
//! The fitted pose is not filtered further: the particle filter's action model A
//! adds the noise (paper, section III-A).

use super::config::LodometryConfig;
use super::local_map::LocalMap;
use super::matcher::{match_scan, MatchResult, SearchWindow};
use crate::config::SensorConfig;
use crate::geometry::{normalize_angle, Pose2};
use crate::input::{odometry_moves, ScanRecord};
use crate::models::scan::PreparedScan;
use std::time::Instant;

/// Where a scan's lodometric pose came from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PoseSource {
    /// The first scan: the pose is its odometry pose (or the identity).
    #[default]
    First,
    /// Fitted against the local map.
    Matched,
    /// The time since the previous scan exceeded `max_gap_secs`: the prediction
    /// (raw odometry increment; zero motion without odometry) was used.
    GapFallback,
    /// Too few end points (or an empty local map) to match: prediction used.
    FewPointsFallback,
    /// The match's quality was below `min_match_quality`: prediction used.
    PoorMatchFallback,
}

/// What happened to the latest scan.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ScanOutcome {
    pub source: PoseSource,
    /// The predicted pose the search was centred on.
    pub predicted: Pose2,
    /// The lodometric pose returned.
    pub world_from_robot: Pose2,
    /// The match, if one was tried.
    pub match_result: Option<MatchResult>,
    /// Whether the scan joined the local map.
    pub added_to_map: bool,
    /// Whether the local map was dropped and restarted at this scan.
    pub map_reset: bool,
    /// Time spent in `push` for this scan.
    pub push_secs: f64,
}

/// Counts and timings so far.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LodometryStats {
    pub scans: usize,
    /// Scans whose pose was fitted against the local map.
    pub matched: usize,
    pub fallback_gap: usize,
    pub fallback_few_points: usize,
    pub fallback_poor_match: usize,
    /// Scans predicted without odometry (constant velocity, wide window).
    pub no_odometry_predictions: usize,
    /// Matches retried (best pose on the window's border, or quality below
    /// `retry_below_quality`) from the constant-velocity prediction and in the
    /// wide window.
    pub retried_matches: usize,
    /// Times the local map was dropped after `reset_after_failures` failures.
    pub map_resets: usize,
    pub keyscans_added: usize,
    /// Full rebuilds of the local map's field.
    pub map_rebuilds: usize,
    /// Time spent matching (search and refinement), seconds.
    pub match_secs: f64,
    /// Time spent updating the local map, seconds.
    pub map_secs: f64,
    /// Time spent in `push` altogether, seconds.
    pub total_secs: f64,
    /// Slowest single `push`, seconds.
    pub max_push_secs: f64,
}

impl LodometryStats {
    /// Scans that used the prediction instead of a match (the first scan aside).
    pub fn fallbacks(&self) -> usize {
        self.fallback_gap + self.fallback_few_points + self.fallback_poor_match
    }

    /// The counts and times of two front ends together (a team's robots).
    pub fn add(&mut self, o: &LodometryStats) {
        self.scans += o.scans;
        self.matched += o.matched;
        self.fallback_gap += o.fallback_gap;
        self.fallback_few_points += o.fallback_few_points;
        self.fallback_poor_match += o.fallback_poor_match;
        self.no_odometry_predictions += o.no_odometry_predictions;
        self.retried_matches += o.retried_matches;
        self.map_resets += o.map_resets;
        self.keyscans_added += o.keyscans_added;
        self.map_rebuilds += o.map_rebuilds;
        self.match_secs += o.match_secs;
        self.map_secs += o.map_secs;
        self.total_secs += o.total_secs;
        self.max_push_secs = self.max_push_secs.max(o.max_push_secs);
    }

    pub fn mean_push_secs(&self) -> f64 {
        if self.scans == 0 {
            0.0
        } else {
            self.total_secs / self.scans as f64
        }
    }
}

/// A retried match replaces the first only if its inlier fraction is higher by
/// this much: the first search was centred on the better-informed prediction, and
/// a wider search has more chances to find a wrong pose that fits a little better.
const ALTERNATIVE_MARGIN: f64 = 0.05;

#[derive(Clone, Copy, Debug)]
struct Previous {
    stamp_secs: f64,
    world_from_robot: Pose2,
    odom: Option<Pose2>,
    /// The last scan whose odometry was fresh: (lodometric pose, odometry pose).
    /// Odometry increments are applied from there, so a stream that freezes for a
    /// few scans and then jumps to catch up (MIT CSAIL's does, by up to 1.5 rad)
    /// does not count the motion during the freeze twice.
    anchor: Option<(Pose2, Pose2)>,
    /// Lodometric motion from the scan before it, and the time it took, for the
    /// constant-velocity prediction.
    increment: Pose2,
    increment_secs: f64,
}

/// Laser-stabilized odometry (paper, section IV-A): each scan is fitted against a
/// local map of recent scans and then added to it; the fitted pose is the estimate.
/// Its origin is arbitrary and it drifts, like odometry, but far more slowly.
#[derive(Clone, Debug)]
pub struct Lodometry {
    config: LodometryConfig,
    map: LocalMap,
    previous: Option<Previous>,
    consecutive_failures: u32,
    stats: LodometryStats,
    last_outcome: ScanOutcome,
}

impl Lodometry {
    /// A pipeline with this config; see [`Lodometry::try_new`] to check it first.
    /// (An invalid config does not panic, but its results mean little.)
    pub fn new(config: LodometryConfig) -> Self {
        Lodometry {
            map: LocalMap::new(&config),
            config,
            previous: None,
            consecutive_failures: 0,
            stats: LodometryStats::default(),
            last_outcome: ScanOutcome::default(),
        }
    }

    /// [`Lodometry::new`] after [`LodometryConfig::validate`].
    pub fn try_new(config: LodometryConfig) -> Result<Self, String> {
        config.validate()?;
        Ok(Self::new(config))
    }

    pub fn config(&self) -> &LodometryConfig {
        &self.config
    }

    pub fn stats(&self) -> LodometryStats {
        self.stats
    }

    /// What happened to the latest scan pushed.
    pub fn last_outcome(&self) -> &ScanOutcome {
        &self.last_outcome
    }

    pub fn local_map(&self) -> &LocalMap {
        &self.map
    }

    /// Feeds the next scan (in time order) with its raw odometry pose (None if the
    /// log has none); returns the lodometric pose: world_from_robot in lodometry's
    /// own frame, which starts at the first scan's odometry pose (or the identity).
    ///
    /// Stamps may go backwards a little (Intel's do, by up to 0.9 s): a negative
    /// time step counts as no gap, and as no motion for the constant-velocity
    /// prediction.
    pub fn push(&mut self, stamp_secs: f64, odom: Option<Pose2>, scan: &PreparedScan) -> Pose2 {
        let started = Instant::now();
        let points = select_points(scan, &self.config);
        let mut outcome = ScanOutcome::default();
        let pose = match self.previous {
            None => {
                let pose = odom.unwrap_or(Pose2::IDENTITY);
                outcome.source = PoseSource::First;
                outcome.predicted = pose;
                pose
            }
            Some(previous) => self.track(stamp_secs, odom, &previous, &points, &mut outcome),
        };
        outcome.world_from_robot = pose;

        // Grow the map with trusted poses only, and only once the robot has moved
        // since the last keyscan, so standing still does not fill it with copies.
        let trusted = matches!(outcome.source, PoseSource::First | PoseSource::Matched);
        if trusted {
            self.consecutive_failures = 0;
        } else {
            self.consecutive_failures = self.consecutive_failures.saturating_add(1);
        }
        let lost = self.config.reset_after_failures > 0 && self.consecutive_failures >= self.config.reset_after_failures;
        let map_started = Instant::now();
        if lost && points.len() >= self.config.min_match_points {
            // The map no longer fits what the robot sees: start a fresh one here.
            self.map.clear();
            self.stats.map_resets += 1;
            self.consecutive_failures = 0;
            outcome.map_reset = true;
        }
        let moved_enough = match self.map.last_keyscan_pose() {
            None => true,
            Some(last) => {
                let d = last.between(&pose);
                d.translation_norm() >= self.config.keyscan_min_distance_m
                    || d.theta.abs() >= self.config.keyscan_min_rotation_rad
            }
        };
        let seeds_empty_map = self.map.is_empty() && points.len() >= self.config.min_match_points;
        if !points.is_empty() && ((trusted && moved_enough) || seeds_empty_map || outcome.map_reset) {
            let before = self.map.rebuilds();
            self.map.insert(stamp_secs, &pose, &points);
            self.stats.map_rebuilds += self.map.rebuilds() - before;
            self.stats.keyscans_added += 1;
            outcome.added_to_map = true;
        }
        self.stats.map_secs += map_started.elapsed().as_secs_f64();

        let (increment, increment_secs) = match self.previous {
            Some(p) => (p.world_from_robot.between(&pose), stamp_secs - p.stamp_secs),
            None => (Pose2::IDENTITY, 0.0),
        };
        let frozen = odom.is_some() && self.previous.is_some_and(|p| p.odom == odom);
        let anchor = match odom {
            Some(o) if !frozen => Some((pose, o)),
            Some(_) => self.previous.and_then(|p| p.anchor),
            None => None,
        };
        self.previous = Some(Previous { stamp_secs, world_from_robot: pose, odom, anchor, increment, increment_secs });

        let secs = started.elapsed().as_secs_f64();
        outcome.push_secs = secs;
        self.stats.scans += 1;
        self.stats.total_secs += secs;
        self.stats.max_push_secs = self.stats.max_push_secs.max(secs);
        match outcome.source {
            PoseSource::First => {}
            PoseSource::Matched => self.stats.matched += 1,
            PoseSource::GapFallback => self.stats.fallback_gap += 1,
            PoseSource::FewPointsFallback => self.stats.fallback_few_points += 1,
            PoseSource::PoorMatchFallback => self.stats.fallback_poor_match += 1,
        }
        self.last_outcome = outcome;
        pose
    }

    /// Prediction, then a match or a fallback, for every scan after the first.
    fn track(
        &mut self,
        stamp_secs: f64,
        odom: Option<Pose2>,
        previous: &Previous,
        points: &[(f64, f64)],
        outcome: &mut ScanOutcome,
    ) -> Pose2 {
        let dt = stamp_secs - previous.stamp_secs;
        // A negative step (stamps out of order) is no gap; NaN stamps are no gap
        // either, since nothing better is known.
        let gap = dt > self.config.max_gap_secs;
        let window = SearchWindow { linear_m: self.config.search_window_m, angular_rad: self.config.search_window_rad };
        // With odometry's prediction, the headings near it first (`first_window_rad`;
        // 0: the whole window at once).
        let first_rad = self.config.first_window_rad;
        let first_window = SearchWindow {
            angular_rad: if first_rad > 0.0 { first_rad.min(window.angular_rad) } else { window.angular_rad },
            ..window
        };
        let (predicted, window, first_window) = match (odom, previous.anchor) {
            // A repeated odometry pose may mean the robot stands still, or that the
            // stream froze while it moves: predict constant velocity (which is
            // zero motion for a robot that stood still) in the usual window.
            (Some(now), Some(_)) if previous.odom == Some(now) => {
                let increment = if gap { Pose2::IDENTITY } else { constant_velocity(previous, dt) };
                (previous.world_from_robot * increment, window, first_window)
            }
            (Some(now), Some((anchor_pose, anchor_odom))) => {
                // The raw odometry increment since the last fresh odometry pose.
                (anchor_pose * anchor_odom.between(&now), window, first_window)
            }
            _ => {
                self.stats.no_odometry_predictions += 1;
                let increment = if gap { Pose2::IDENTITY } else { constant_velocity(previous, dt) };
                let wide =
                    SearchWindow { linear_m: self.config.no_odometry_window_m, angular_rad: self.config.no_odometry_window_rad };
                (previous.world_from_robot * increment, wide, wide)
            }
        };
        outcome.predicted = predicted;
        if gap {
            outcome.source = PoseSource::GapFallback;
            return predicted;
        }
        if self.map.is_empty() || points.len() < self.config.min_match_points {
            outcome.source = PoseSource::FewPointsFallback;
            return predicted;
        }
        let match_started = Instant::now();
        let search_points = every_nth(points, self.config.max_search_points);
        let field = self.map.field();
        let mut result = match_scan(field, points, &search_points, &predicted, first_window, &self.config);
        if first_window != window && (result.at_window_edge || result.quality < self.config.retry_below_quality) {
            result = match_scan(field, points, &search_points, &predicted, window, &self.config);
        }
        // The prediction may be off by more than the window: odometry that froze
        // while the robot turned and then jumped to catch up (MIT CSAIL's reports
        // jumps of 0.5 rad that the robot made over a second), a wheel that slipped.
        // When the best pose lies on the window's border or fits poorly, also try
        // the constant-velocity prediction, then the wide window; keep the best fit.
        let doubtful = |r: &MatchResult| r.at_window_edge || r.quality < self.config.retry_below_quality;
        if doubtful(&result) {
            let by_velocity = previous.world_from_robot * constant_velocity(previous, dt);
            let wide = SearchWindow {
                linear_m: self.config.no_odometry_window_m.max(window.linear_m),
                angular_rad: self.config.no_odometry_window_rad.max(window.angular_rad),
            };
            if by_velocity != predicted || wide != window {
                self.stats.retried_matches += 1;
            }
            if by_velocity != predicted {
                let retry = match_scan(field, points, &search_points, &by_velocity, window, &self.config);
                if retry.quality > result.quality + ALTERNATIVE_MARGIN {
                    result = retry;
                }
            }
            if doubtful(&result) && wide != window {
                let retry = match_scan(field, points, &search_points, &predicted, wide, &self.config);
                if retry.quality > result.quality + ALTERNATIVE_MARGIN {
                    result = retry;
                }
            }
        }
        self.stats.match_secs += match_started.elapsed().as_secs_f64();
        outcome.match_result = Some(result);
        if result.quality < self.config.min_match_quality {
            outcome.source = PoseSource::PoorMatchFallback;
            return predicted;
        }
        outcome.source = PoseSource::Matched;
        result.world_from_robot
    }
}

/// The previous scan's motion, scaled to this time step (clamped, since stamps
/// jitter); zero motion for a step that is not positive.
fn constant_velocity(previous: &Previous, dt: f64) -> Pose2 {
    if !(dt > 0.0 && previous.increment_secs > 0.0) {
        return Pose2::IDENTITY;
    }
    let f = (dt / previous.increment_secs).clamp(0.0, 2.0);
    let u = previous.increment;
    Pose2::new(u.x * f, u.y * f, normalize_angle(u.theta) * f)
}

/// The end points that take part (robot frame, beam order): within
/// [min_range_m, max_range_m] of the laser, and at least `point_spacing_m` from the
/// last one kept.
pub fn select_points(scan: &PreparedScan, config: &LodometryConfig) -> Vec<(f64, f64)> {
    let (ox, oy) = scan.origin_in_robot;
    let (min2, max2) = (config.min_range_m * config.min_range_m, config.max_range_m * config.max_range_m);
    let spacing2 = config.point_spacing_m * config.point_spacing_m;
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(scan.hits_in_robot.len());
    for &(x, y) in &scan.hits_in_robot {
        let r2 = (x - ox) * (x - ox) + (y - oy) * (y - oy);
        if !(r2 >= min2 && r2 <= max2) {
            continue;
        }
        if let Some(&(lx, ly)) = out.last() {
            if (x - lx) * (x - lx) + (y - ly) * (y - ly) < spacing2 {
                continue;
            }
        }
        out.push((x, y));
    }
    out
}

/// At most `max` points (or anything), evenly spread over the input.
pub(crate) fn every_nth<T: Copy>(points: &[T], max: usize) -> Vec<T> {
    if points.len() <= max || max == 0 {
        return points.to_vec();
    }
    (0..max).filter_map(|k| points.get(k * points.len() / max).copied()).collect()
}

/// Lodometric poses for all records of a log, in record order. A log whose
/// odometry stream never moves (no odometry, filled in as a constant) is treated as
/// having none: constant-velocity prediction with the wider window.
pub fn lodometry_for_records(
    records: &[ScanRecord],
    config: &LodometryConfig,
    sensor: &SensorConfig,
) -> (Vec<Pose2>, LodometryStats) {
    let has_odometry = odometry_moves(records);
    let mut lodometry = Lodometry::new(config.clone());
    let poses =
        records.iter().map(|r| lodometry.push(r.stamp_secs, has_odometry.then_some(r.odom), &r.prepare(sensor))).collect();
    (poses, lodometry.stats())
}
