//! Lodometry on the public benchmark logs in `../shared/datasets` (beside the
//! checkout), scored by the SLAM benchmark's relation metric (Kümmerle et al. 2009)
//! against raw odometry and the published scan-matching results. Each test skips,
//! saying so, where that folder is absent.
#![allow(clippy::unwrap_used)] // a panic is how a test fails

use fleetslam::config::SensorConfig;
use fleetslam::frontend::{lodometry_for_records, LodometryConfig};
use fleetslam::geometry::normalize_angle;
use fleetslam::input::ScanRecord;
use fleetslam::io::carmen::read_carmen;
use fleetslam::Pose2;
use std::path::PathBuf;
use std::time::Instant;

mod common;
use common::datasets;

/// A relation `t1 t2 x y z roll pitch yaw`: the pose at t2 in the frame of t1.
struct Relation {
    t1: f64,
    t2: f64,
    delta: Pose2,
}

fn load_relations(path: &PathBuf) -> Vec<Relation> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|f| f.parse().unwrap()).collect();
            assert_eq!(v.len(), 8, "{l}");
            Relation { t1: v[0], t2: v[1], delta: Pose2::new(v[2], v[3], v[7]) }
        })
        .collect()
}

/// Mean |translation(ε)| (m) and mean |rotation(ε)| (deg) over the relations, with
/// δ = pose(t1)⁻¹ ⊕ pose(t2) and ε = δ*⁻¹ ⊕ δ; each stamp takes the pose of the
/// nearest scan stamp within 1 ms (stamps need not be sorted: Intel's are not).
fn relation_error(stamps: &[f64], poses: &[Pose2], relations: &[Relation]) -> (f64, f64, usize) {
    let mut order: Vec<usize> = (0..stamps.len()).collect();
    order.sort_by(|&a, &b| stamps[a].total_cmp(&stamps[b]));
    let sorted: Vec<f64> = order.iter().map(|&i| stamps[i]).collect();
    let nearest = |t: f64| -> Option<Pose2> {
        let right = sorted.partition_point(|&s| s < t);
        let candidates = [right.checked_sub(1), Some(right)];
        let best = candidates
            .iter()
            .flatten()
            .filter(|&&k| k < sorted.len())
            .min_by(|&&a, &&b| (sorted[a] - t).abs().total_cmp(&(sorted[b] - t).abs()))?;
        ((sorted[*best] - t).abs() <= 1e-3).then(|| poses[order[*best]])
    };
    let (mut sum_t, mut sum_r, mut n) = (0.0, 0.0, 0usize);
    for r in relations {
        let (Some(a), Some(b)) = (nearest(r.t1), nearest(r.t2)) else { continue };
        let eps = r.delta.inverse() * a.between(&b);
        sum_t += eps.translation_norm();
        sum_r += normalize_angle(eps.theta).abs().to_degrees();
        n += 1;
    }
    (sum_t / n.max(1) as f64, sum_r / n.max(1) as f64, n)
}

/// Runs lodometry (default config) on a log; checks it against raw odometry and the
/// benchmark's published scan-matching error (mean translational, metres).
fn check_log(name: &str, published_scan_matching_m: f64) {
    let Some(dir) = datasets() else { return };
    let log = read_carmen(&dir.join(format!("{name}.clf.gz"))).unwrap_or_else(|e| panic!("{e}"));
    let relations = load_relations(&dir.join(format!("{name}.relations")));
    let scans = log.scans_of(1);
    let odometry = log.scan_odometry(&scans).unwrap();
    let records: Vec<ScanRecord> =
        scans.iter().zip(&odometry).map(|(s, &odom)| ScanRecord { stamp_secs: s.stamp_secs, odom, scan: (*s).clone() }).collect();
    let started = Instant::now();
    let (poses, stats) = lodometry_for_records(&records, &LodometryConfig::default(), &SensorConfig::default());
    let secs = started.elapsed().as_secs_f64();
    assert_eq!(poses.len(), records.len(), "a pose for every scan");
    let stamps: Vec<f64> = records.iter().map(|r| r.stamp_secs).collect();
    let (lodo_m, lodo_deg, matched) = relation_error(&stamps, &poses, &relations);
    let (odom_m, odom_deg, _) = relation_error(&stamps, &odometry, &relations);
    eprintln!(
        "{name}: lodometry {lodo_m:.3} m / {lodo_deg:.2} deg, raw odometry {odom_m:.3} m / {odom_deg:.2} deg, \
         published scan matching {published_scan_matching_m:.3} m; {matched}/{} relations; {:.3} ms/scan \
         ({} scans, {} matched, {} fallbacks, {} retried, {} rebuilds)",
        relations.len(),
        secs / records.len() as f64 * 1e3,
        stats.scans,
        stats.matched,
        stats.fallbacks(),
        stats.retried_matches,
        stats.map_rebuilds
    );
    assert_eq!(matched, relations.len(), "every relation stamp is a scan stamp");
    assert!(lodo_m < 0.5 * odom_m, "{name}: lodometry {lodo_m:.3} m is not well below odometry {odom_m:.3} m");
    assert!(
        lodo_m < published_scan_matching_m,
        "{name}: lodometry {lodo_m:.3} m does not beat the published scan matching {published_scan_matching_m:.3} m"
    );
    assert!(stats.matched as f64 > 0.99 * stats.scans as f64, "{name}: only {} of {} matched", stats.matched, stats.scans);
}

/// Inside a module named `frontend`, so `cargo test frontend` selects these tests.
mod frontend {
    use super::check_log;

    #[test]
    fn lodometry_on_intel() {
        check_log("intel", 0.220);
    }

    #[test]
    fn lodometry_on_aces() {
        check_log("aces", 0.173);
    }

    #[test]
    fn lodometry_on_fr079() {
        check_log("fr079", 0.258);
    }

    #[test]
    fn lodometry_on_mit_csail() {
        check_log("mit-csail", 0.106);
    }
}
