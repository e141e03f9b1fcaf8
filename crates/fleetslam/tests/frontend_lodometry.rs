//! Laser-stabilized odometry on synthetic scans written here: a ray caster over a
//! few wall segments stands in for the laser.
#![allow(clippy::unwrap_used)] // a panic is how a test fails

use fleetslam::config::SensorConfig;
use fleetslam::frontend::{
    lodometry_for_records, match_scan, select_points, LocalMap, Lodometry, LodometryConfig, PoseSource, SearchWindow,
};
use fleetslam::geometry::normalize_angle;
use fleetslam::input::ScanRecord;
use fleetslam::io::carmen::LaserScan;
use fleetslam::models::PreparedScan;
use fleetslam::Pose2;
use std::f64::consts::PI;

mod common;
use common::{corridor, Segment};

const MAX_RANGE_M: f64 = 30.0;
const BEAMS: usize = 361;

/// A 12 m x 8 m room with a few boxes and a pillar, so no pose looks like another.
fn room() -> Vec<Segment> {
    let mut walls = Vec::new();
    let mut rect = |x0: f64, y0: f64, x1: f64, y1: f64| {
        walls.push(((x0, y0), (x1, y0)));
        walls.push(((x1, y0), (x1, y1)));
        walls.push(((x1, y1), (x0, y1)));
        walls.push(((x0, y1), (x0, y0)));
    };
    rect(-5.0, -3.0, 7.0, 5.0);
    rect(2.0, 1.5, 3.0, 2.2);
    rect(-3.5, -2.5, -2.6, -1.2);
    rect(4.5, -2.0, 4.8, -1.7);
    walls.push(((-1.0, 3.5), (1.5, 4.2)));
    walls
}

/// Ranges seen from `world_from_robot` (laser at the robot's centre), beams over
/// the full circle; beams that hit nothing read MAX_RANGE_M (no return).
fn cast(walls: &[Segment], world_from_robot: &Pose2) -> Vec<f32> {
    common::cast(walls, &[], 0.0, world_from_robot, angle_min(), increment(), BEAMS, MAX_RANGE_M)
}

fn angle_min() -> f64 {
    -PI
}

fn increment() -> f64 {
    2.0 * PI / BEAMS as f64
}

fn prepare(ranges: &[f32]) -> PreparedScan {
    PreparedScan::new(ranges, angle_min(), increment(), MAX_RANGE_M, &Pose2::IDENTITY, &SensorConfig::default())
}

fn scan_at(walls: &[Segment], world_from_robot: &Pose2) -> PreparedScan {
    prepare(&cast(walls, world_from_robot))
}

fn assert_close(got: &Pose2, want: &Pose2, tol_m: f64, tol_rad: f64, what: &str) {
    let (dx, dy) = (got.x - want.x, got.y - want.y);
    let dt = normalize_angle(got.theta - want.theta);
    assert!(
        dx.hypot(dy) < tol_m && dt.abs() < tol_rad,
        "{what}: got {got:?}, want {want:?} (off by {:.4} m, {:.3} deg)",
        dx.hypot(dy),
        dt.to_degrees()
    );
}

/// Inside a module named `frontend`, so `cargo test frontend` selects these tests.
mod frontend {
    use super::*;

    #[test]
    fn a_scan_is_matched_back_to_a_known_offset() {
        let config = LodometryConfig::default();
        let walls = room();
        let mut map = LocalMap::new(&config);
        let at_origin = select_points(&scan_at(&walls, &Pose2::IDENTITY), &config);
        map.insert(0.0, &Pose2::IDENTITY, &at_origin);
        // Offsets up to 0.3 m and 10 degrees; the prediction is the map's own pose, so
        // the window must reach them.
        let window = SearchWindow { linear_m: 0.35, angular_rad: 0.2 };
        for truth in [
            Pose2::new(0.3, 0.0, 0.0),
            Pose2::new(0.0, -0.25, 0.1),
            Pose2::new(-0.2, 0.2, -10f64.to_radians()),
            Pose2::new(0.12, 0.3, 10f64.to_radians()),
            Pose2::new(-0.27, -0.13, 0.05),
            Pose2::new(0.013, -0.021, 0.003),
        ] {
            let points = select_points(&scan_at(&walls, &truth), &config);
            let result = match_scan(map.field(), &points, &points, &Pose2::IDENTITY, window, &config);
            assert_close(&result.world_from_robot, &truth, 0.01, 0.2f64.to_radians(), "matched pose");
            assert!(result.quality > 0.9, "quality {}", result.quality);
            assert_eq!(result.points_used, points.len());
            assert!(result.search_score > 0.5, "search score {}", result.search_score);
        }
    }

    #[test]
    fn lodometry_corrects_noisy_odometry() {
        let walls = room();
        let mut lodometry = Lodometry::try_new(LodometryConfig::default()).unwrap();
        let start = Pose2::new(-2.0, 0.0, 0.0);
        // The first pose is the first odometry pose.
        let first = lodometry.push(0.0, Some(start), &scan_at(&walls, &start));
        assert_eq!(first, start);
        // The robot drives an arc; odometry overestimates every step by 8 % and adds a
        // heading bias, as worn wheels would.
        let step = Pose2::new(0.08, 0.0, 0.03);
        let mut truth = start;
        let mut odom = start;
        for k in 1..40 {
            truth = truth * step;
            odom = odom * Pose2::new(step.x * 1.08, 0.003, step.theta + 0.006);
            let pose = lodometry.push(k as f64 * 0.2, Some(odom), &scan_at(&walls, &truth));
            assert_close(&pose, &truth, 0.01, 0.2f64.to_radians(), &format!("scan {k}"));
            assert_eq!(lodometry.last_outcome().source, PoseSource::Matched);
        }
        let stats = lodometry.stats();
        assert_eq!((stats.scans, stats.matched, stats.fallbacks()), (40, 39, 0));
        assert!(stats.match_secs > 0.0 && stats.total_secs >= stats.match_secs);
        // Odometry alone ends up far off; lodometry does not.
        assert!(odom.between(&truth).translation_norm() > 0.2);
    }

    #[test]
    fn a_heading_error_beyond_the_first_window_is_found_in_the_whole_one() {
        // The search first tries the headings within `first_window_rad` (0.12) of
        // odometry's prediction; odometry that misses a turn by 0.18 rad puts the
        // match on that window's border, and the whole window (0.25) finds it.
        let walls = room();
        let config = LodometryConfig::default();
        assert!(config.first_window_rad < 0.18 && 0.18 < config.search_window_rad);
        let run = |config: LodometryConfig| {
            let mut lodometry = Lodometry::try_new(config).unwrap();
            let mut truth = Pose2::new(-2.0, 0.0, 0.0);
            let mut odom = truth;
            lodometry.push(0.0, Some(odom), &scan_at(&walls, &truth));
            let mut poses = Vec::new();
            for k in 1..12 {
                let step = Pose2::new(0.08, 0.0, if k == 6 { 0.2 } else { 0.02 });
                truth = truth * step;
                odom = odom * Pose2::new(step.x, 0.0, if k == 6 { 0.02 } else { step.theta });
                let pose = lodometry.push(k as f64 * 0.2, Some(odom), &scan_at(&walls, &truth));
                assert_close(&pose, &truth, 0.01, 0.2f64.to_radians(), &format!("scan {k}"));
                poses.push(pose);
            }
            poses
        };
        let whole_at_once = run(LodometryConfig { first_window_rad: 0.0, ..config.clone() });
        assert_eq!(run(config), whole_at_once, "the same poses as searching the whole window at once");
    }

    #[test]
    fn a_gap_falls_back_to_the_odometry_increment() {
        let walls = room();
        let config = LodometryConfig::default();
        let mut lodometry = Lodometry::new(config.clone());
        let odom0 = Pose2::new(10.0, -4.0, 1.0);
        lodometry.push(100.0, Some(odom0), &scan_at(&walls, &Pose2::IDENTITY));
        let odom1 = odom0 * Pose2::new(0.2, 0.05, 0.1);
        let pose = lodometry.push(100.0 + config.max_gap_secs + 1.0, Some(odom1), &scan_at(&walls, &Pose2::new(0.25, 0.0, 0.0)));
        // Lodometry's frame starts at the first odometry pose, so the fallback pose is
        // exactly the odometry pose here.
        assert_close(&pose, &odom1, 1e-9, 1e-9, "gap fallback");
        assert_eq!(lodometry.last_outcome().source, PoseSource::GapFallback);
        assert_eq!(lodometry.stats().fallback_gap, 1);
        assert!(!lodometry.last_outcome().added_to_map, "an unmatched scan does not join the map");
    }

    #[test]
    fn stamps_that_go_backwards_are_no_gap() {
        let walls = room();
        let mut lodometry = Lodometry::new(LodometryConfig::default());
        lodometry.push(50.0, Some(Pose2::IDENTITY), &scan_at(&walls, &Pose2::IDENTITY));
        let truth = Pose2::new(0.05, 0.01, 0.02);
        // 0.9 s backwards, as Intel's stamps go.
        let pose = lodometry.push(49.1, Some(truth), &scan_at(&walls, &truth));
        assert_eq!(lodometry.last_outcome().source, PoseSource::Matched);
        assert_close(&pose, &truth, 0.01, 0.003, "matched despite the stamp");
        assert_eq!(lodometry.stats().fallback_gap, 0);
    }

    #[test]
    fn without_odometry_it_predicts_constant_velocity() {
        let walls = room();
        let mut lodometry = Lodometry::new(LodometryConfig::default());
        let first = lodometry.push(0.0, None, &scan_at(&walls, &Pose2::new(-2.0, 0.0, 0.0)));
        assert_eq!(first, Pose2::IDENTITY, "without odometry the frame starts at the identity");
        // Lodometry's frame is the first scan's pose; the truth in that frame:
        let world_from_lodo = Pose2::new(-2.0, 0.0, 0.0);
        let step = Pose2::new(0.12, 0.01, 0.05);
        let mut truth = Pose2::IDENTITY;
        for k in 1..30 {
            truth = truth * step;
            let pose = lodometry.push(k as f64 * 0.2, None, &scan_at(&walls, &(world_from_lodo * truth)));
            assert_close(&pose, &truth, 0.015, 0.3f64.to_radians(), &format!("scan {k}"));
        }
        let stats = lodometry.stats();
        assert_eq!(stats.no_odometry_predictions, 29);
        assert_eq!(stats.matched, 29);
    }

    #[test]
    fn an_identity_odometry_stream_counts_as_none() {
        let walls = room();
        let records: Vec<ScanRecord> = (0..10)
            .map(|k| {
                let truth = Pose2::new(0.1 * k as f64, 0.0, 0.02 * k as f64);
                let scan = LaserScan {
                    stamp_secs: k as f64 * 0.2,
                    laser_id: 1,
                    angle_min_rad: angle_min(),
                    angle_increment_rad: increment(),
                    max_range_m: MAX_RANGE_M,
                    ranges_m: cast(&walls, &truth),
                    ..LaserScan::default()
                };
                ScanRecord { stamp_secs: scan.stamp_secs, odom: Pose2::IDENTITY, scan }
            })
            .collect();
        let (poses, stats) = lodometry_for_records(&records, &LodometryConfig::default(), &SensorConfig::default());
        assert_eq!(poses.len(), 10);
        assert_eq!(stats.no_odometry_predictions, 9);
        assert_eq!(stats.matched, 9);
        assert_close(&poses[9], &Pose2::new(0.9, 0.0, 0.18), 0.015, 0.005, "last pose");
    }

    #[test]
    fn an_empty_scan_and_a_foreign_scan_fall_back() {
        let walls = room();
        let config = LodometryConfig::default();
        let mut lodometry = Lodometry::new(config.clone());
        lodometry.push(0.0, Some(Pose2::IDENTITY), &scan_at(&walls, &Pose2::IDENTITY));

        // No returns at all: nothing to match.
        let empty = prepare(&vec![MAX_RANGE_M as f32; BEAMS]);
        let odom1 = Pose2::new(0.1, 0.0, 0.0);
        let pose = lodometry.push(0.2, Some(odom1), &empty);
        assert_eq!(lodometry.last_outcome().source, PoseSource::FewPointsFallback);
        assert_close(&pose, &odom1, 1e-12, 1e-12, "few points: odometry");

        // A scan of somewhere else entirely (a narrow diagonal hallway): it fits the
        // map poorly wherever it is put.
        let elsewhere = vec![((-20.0, -20.5), (20.0, 19.5)), ((-20.0, -19.3), (20.0, 20.7))];
        let odom2 = Pose2::new(0.2, 0.0, 0.0);
        let pose = lodometry.push(0.4, Some(odom2), &scan_at(&elsewhere, &Pose2::IDENTITY));
        let outcome = *lodometry.last_outcome();
        assert_eq!(outcome.source, PoseSource::PoorMatchFallback, "{outcome:?}");
        assert!(outcome.match_result.is_some_and(|m| m.quality < config.min_match_quality));
        assert_close(&pose, &odom2, 1e-12, 1e-12, "poor match: odometry");
        let stats = lodometry.stats();
        assert_eq!((stats.fallback_few_points, stats.fallback_poor_match, stats.fallbacks()), (1, 1, 2));
        assert!(stats.retried_matches >= 1, "a poor fit is retried before it is given up");
    }

    #[test]
    fn the_map_restarts_after_repeated_failures() {
        let walls = room();
        let config = LodometryConfig { reset_after_failures: 3, ..LodometryConfig::default() };
        let mut lodometry = Lodometry::new(config);
        lodometry.push(0.0, Some(Pose2::IDENTITY), &scan_at(&walls, &Pose2::IDENTITY));
        // The robot is carried into another building: every scan fits badly.
        let elsewhere = corridor(30.0);
        let mut resets = Vec::new();
        for k in 1..=4 {
            let odom = Pose2::new(0.01 * k as f64, 0.0, 0.0);
            lodometry.push(k as f64 * 0.2, Some(odom), &scan_at(&elsewhere, &Pose2::new(5.0 + 0.01 * k as f64, 0.3, 0.0)));
            resets.push(lodometry.last_outcome().map_reset);
        }
        assert_eq!(resets, [false, false, true, false], "reset on the third failure in a row");
        assert_eq!(lodometry.stats().map_resets, 1);
        assert_eq!(lodometry.last_outcome().source, PoseSource::Matched, "the fresh map matches again");
    }

    #[test]
    fn standing_still_does_not_fill_the_map() {
        let walls = room();
        let mut lodometry = Lodometry::new(LodometryConfig::default());
        let scan = scan_at(&walls, &Pose2::new(0.5, 0.5, 0.5));
        for k in 0..100 {
            lodometry.push(k as f64 * 0.2, Some(Pose2::IDENTITY), &scan);
        }
        assert_eq!(lodometry.local_map().len(), 1);
        assert_eq!(lodometry.stats().keyscans_added, 1);
        assert_eq!(lodometry.stats().matched, 99);
    }

    #[test]
    fn the_local_map_stops_growing_on_a_long_run() {
        let config = LodometryConfig::default();
        let length_m = 120.0;
        let walls = corridor(length_m + 40.0);
        let mut lodometry = Lodometry::new(config.clone());
        let step = 0.1;
        let scans = (length_m / step) as usize;
        let (mut max_keyscans, mut max_points, mut max_cells) = (0, 0, 0);
        let mut truth = Pose2::IDENTITY;
        let mut odom = Pose2::IDENTITY;
        let mut last_pose = Pose2::IDENTITY;
        for k in 0..scans {
            if k > 0 {
                truth = truth * Pose2::new(step, 0.0, 0.0);
                odom = odom * Pose2::new(step * 1.03, 0.0, 0.002);
            }
            // Weave a little, so headings vary.
            let weave = Pose2::new(0.0, 0.3 * (k as f64 * 0.05).sin(), 0.1 * (k as f64 * 0.05).cos());
            let pose_world = truth * weave;
            last_pose = lodometry.push(k as f64 * 0.2, Some(odom * weave), &scan_at(&walls, &pose_world));
            let map = lodometry.local_map();
            max_keyscans = max_keyscans.max(map.len());
            max_points = max_points.max(map.point_count());
            max_cells = max_cells.max(map.field().cell_count());
            if k == scans / 4 {
                // By now the map has filled up to its distance bound (10 m of
                // corridor at a keyscan every 0.3 m); from here on it must not grow.
                assert!(map.len() > 20, "the map fills up: {}", map.len());
            }
        }
        let stats = lodometry.stats();
        assert!(max_keyscans <= config.max_keyscans, "{max_keyscans} keyscans");
        assert!(stats.keyscans_added > 3 * config.max_keyscans, "{} added", stats.keyscans_added);
        assert!(max_points <= config.max_keyscans * BEAMS, "{max_points} points");
        // The field covers at most field_half_size_m (+ margins) around the pose.
        let side_cells =
            2.0 * (config.field_half_size_m + config.field_margin_m + config.field_max_distance_m + 0.1) / config.resolution_m;
        assert!((max_cells as f64) <= side_cells * side_cells, "{max_cells} cells");
        // Every kept scan is near the current pose (eviction happens at rebuilds, so
        // allow the travel between two rebuilds).
        let slack = config.rebuild_batch_keyscans as f64 * (config.keyscan_min_distance_m + 0.2);
        for k in lodometry.local_map().keyscans() {
            let d = k.world_from_robot.between(&last_pose).translation_norm();
            assert!(d <= config.max_keyscan_distance_m + slack, "a keyscan {d:.1} m away");
        }
        assert_eq!(stats.fallbacks(), 0);
        let end = truth * Pose2::new(0.0, 0.3 * ((scans - 1) as f64 * 0.05).sin(), 0.1 * ((scans - 1) as f64 * 0.05).cos());
        // 120 m of corridor: lodometry drifts far less than the 3 % odometry does.
        let error_m = last_pose.between(&end).translation_norm();
        assert!(error_m < 0.5, "drift {error_m:.3} m over {length_m} m");
    }

    #[test]
    fn an_invalid_config_is_refused() {
        let bad = LodometryConfig { max_keyscans: 0, ..LodometryConfig::default() };
        assert!(Lodometry::try_new(bad).is_err_and(|e| e.contains("max_keyscans")));
    }
}
