//! The CARMEN reader on the public benchmark logs in `../shared/datasets` (beside the
//! checkout). Each test skips, saying so, where that folder is absent.
#![allow(clippy::unwrap_used)] // a panic is how a test fails

use fleetslam::io::carmen::{read_carmen, CarmenLog};
use std::time::Instant;

mod common;
use common::datasets;

/// Reads `name` (timing it), or None if the datasets are absent.
fn load(name: &str) -> Option<CarmenLog> {
    let path = datasets()?.join(name);
    let started = Instant::now();
    let log = read_carmen(&path).unwrap_or_else(|e| panic!("{e}"));
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{name}: {} lines, {} scans, {} ODOM, {} params, skipped {:?}, parsed in {secs:.3} s",
        log.line_count,
        log.scans.len(),
        log.odometry.len(),
        log.params.len(),
        log.skipped
    );
    Some(log)
}

/// Checks that hold for every log, and prints the mount pose's spread.
fn common_checks(log: &CarmenLog, scans: usize, beams: &[usize]) {
    assert_eq!(log.scans.len(), scans);
    assert_eq!(log.scans_of(1).len(), scans, "all scans are the front laser");
    assert!(log.scans.iter().all(|s| beams.contains(&s.ranges_m.len())));
    assert!(log.scans.windows(2).all(|w| w[0].line < w[1].line));
    let odometry = log.scan_odometry(&log.scans_of(1)).unwrap();
    assert_eq!(odometry.len(), scans);
    assert!(odometry.iter().all(|p| p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()));
    let xs: Vec<f64> = log.scans.iter().map(|s| s.robot_from_laser.x).collect();
    let (lo, hi) = xs.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let max_abs_y = log.scans.iter().map(|s| s.robot_from_laser.y.abs()).fold(0.0, f64::max);
    let max_abs_theta = log.scans.iter().map(|s| s.robot_from_laser.theta.abs()).fold(0.0, f64::max);
    let no_return =
        log.scans.iter().flat_map(|s| s.ranges_m.iter().map(move |&r| f64::from(r) >= s.max_range_m)).filter(|&b| b).count();
    let readings: usize = log.scans.iter().map(|s| s.ranges_m.len()).sum();
    let backwards = log.scans.windows(2).filter(|w| w[1].stamp_secs < w[0].stamp_secs).count();
    eprintln!(
        "  robot_from_laser x in [{lo:.6}, {hi:.6}], |y| <= {max_abs_y:.2e}, |theta| <= {max_abs_theta:.2e}; \
         {no_return} of {readings} readings >= max range; {backwards} scan stamps go backwards"
    );
}

fn mean_mount_x(log: &CarmenLog) -> f64 {
    log.scans.iter().map(|s| s.robot_from_laser.x).sum::<f64>() / log.scans.len() as f64
}

#[test]
fn carmen_intel() {
    let Some(log) = load("intel.clf.gz") else { return };
    common_checks(&log, 13631, &[180]);
    assert!(mean_mount_x(&log).abs() < 1e-3);
    assert!(log.odometry.len() > 20_000);
    // Intel writes "no return" as 81.83, not 81.91: the default cut must catch it.
    let no_return = log.scans.iter().flat_map(|s| s.ranges_m.iter().filter(move |&&r| f64::from(r) >= s.max_range_m)).count();
    assert!(no_return > 60_000, "{no_return}");
    // Its IPC stamps are not monotonic in file order (jitter of up to ~0.9 s).
    let backwards = log.odometry.windows(2).filter(|w| w[1].stamp_secs < w[0].stamp_secs).count();
    eprintln!("  intel: {backwards} ODOM stamps go backwards in file order");
}

#[test]
fn carmen_aces() {
    let Some(log) = load("aces.clf.gz") else { return };
    common_checks(&log, 7374, &[180]);
    assert!(mean_mount_x(&log).abs() < 1e-3);
}

#[test]
fn carmen_fr079() {
    let Some(log) = load("fr079.clf.gz") else { return };
    common_checks(&log, 4934, &[360]);
    // The laser sits 0.04 m behind the robot's centre, whatever the header comment says.
    assert!((mean_mount_x(&log) + 0.04).abs() < 2e-3, "{}", mean_mount_x(&log));
    assert!(log.scans.iter().all(|s| (s.robot_from_laser.x + 0.04).abs() < 0.01));
    let step = log.scans[0].angle_increment_rad;
    assert!((step - std::f64::consts::PI / 360.0).abs() < 1e-12);
}

#[test]
fn carmen_mit_csail() {
    let Some(log) = load("mit-csail.clf.gz") else { return };
    common_checks(&log, 1988, &[361]);
    assert!(log.odometry.is_empty(), "MIT CSAIL has no ODOM lines");
    assert!(log.scans.iter().all(|s| s.odom.is_some()), "every scan carries odometry");
}

#[test]
fn carmen_fr_clinic() {
    let Some(log) = load("fr-clinic.clf.gz") else { return };
    common_checks(&log, 6917, &[180, 181]);
    assert!((mean_mount_x(&log) - 0.22).abs() < 2e-3, "{}", mean_mount_x(&log));
    assert!(log.scans.iter().all(|s| (s.robot_from_laser.x - 0.22).abs() < 0.01));
    let mut starts: Vec<i64> = log.scans.iter().map(|s| (s.angle_min_rad.to_degrees() * 100.0).round() as i64).collect();
    starts.sort_unstable();
    starts.dedup();
    eprintln!("  start angles (centidegrees): {starts:?}");
}
