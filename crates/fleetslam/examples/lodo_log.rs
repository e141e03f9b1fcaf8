//! Laser-stabilized odometry over a CARMEN log, written as a TUM trajectory:
//! `cargo run --release --example lodo_log -- LOG OUT.tum [CONFIG.toml]`.
//!
//! CONFIG.toml holds the `[lodometry]` fields at its top level (no section header
//! needed; a `[lodometry]` table is also accepted). Writes a pose for every scan
//! (`t x y 0 0 0 qz qw`) and prints timing percentiles, the slowest scans and the
//! stats. A developer's tool (no Python).

use fleetslam::config::SensorConfig;
use fleetslam::frontend::{Lodometry, LodometryConfig, PoseSource};
use fleetslam::io::carmen::read_carmen;
use fleetslam::models::PreparedScan;
use std::io::Write;
use std::time::Instant;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Sectioned {
    lodometry: LodometryConfig,
}

fn load_config(path: &str) -> Result<LodometryConfig, Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(path)?;
    let config = match toml::from_str::<Sectioned>(&text) {
        Ok(s) => s.lodometry,
        Err(_) => toml::from_str::<LodometryConfig>(&text).map_err(|e| format!("{path}: {e}"))?,
    };
    config.validate().map_err(|e| format!("{path}: {e}"))?;
    Ok(config)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: lodo_log LOG OUT.tum [CONFIG.toml]");
        std::process::exit(2);
    }
    let config = match args.get(3) {
        Some(p) => load_config(p)?,
        None => LodometryConfig::default(),
    };
    let sensor = SensorConfig::default();
    let t0 = Instant::now();
    let log = read_carmen(std::path::Path::new(&args[1]))?;
    let scans = log.scans_of(1);
    let odometry = log.scan_odometry(&scans)?;
    let t_parse = t0.elapsed().as_secs_f64();
    // A stream that never moves carries no odometry; LODO_NO_ODOMETRY=1 ignores it
    // (to try the constant-velocity prediction on a real log).
    let ignore_odometry = std::env::var("LODO_NO_ODOMETRY").is_ok_and(|v| v == "1");
    let has_odometry = !ignore_odometry && (odometry.len() == 1 || odometry.windows(2).any(|w| w[0] != w[1]));

    let mut lodometry = Lodometry::try_new(config)?;
    let mut poses = Vec::with_capacity(scans.len());
    let mut push_secs = Vec::with_capacity(scans.len());
    let mut fallbacks: Vec<(f64, PoseSource, f64)> = Vec::new();
    // LODO_TRACE=FILE writes one line per scan: index, stamp, source, quality,
    // search score, whether the search hit the window's border, the prediction's
    // offset from the result (x, y, theta), and the push time.
    let mut trace = match std::env::var("LODO_TRACE") {
        Ok(p) => Some(std::io::BufWriter::new(std::fs::File::create(p)?)),
        Err(_) => None,
    };
    let t_run = Instant::now();
    for (scan, odom) in scans.iter().zip(&odometry) {
        let prepared = PreparedScan::new(
            &scan.ranges_m,
            scan.angle_min_rad,
            scan.angle_increment_rad,
            scan.max_range_m,
            &scan.robot_from_laser,
            &sensor,
        );
        let pose = lodometry.push(scan.stamp_secs, has_odometry.then_some(*odom), &prepared);
        let outcome = lodometry.last_outcome();
        push_secs.push(outcome.push_secs);
        if !matches!(outcome.source, PoseSource::Matched | PoseSource::First) {
            fallbacks.push((scan.stamp_secs, outcome.source, outcome.match_result.map_or(f64::NAN, |m| m.quality)));
        }
        if let Some(t) = trace.as_mut() {
            let d = outcome.predicted.between(&pose);
            let (q, sc, edge) =
                outcome.match_result.map_or((f64::NAN, f64::NAN, false), |m| (m.quality, m.search_score, m.at_window_edge));
            writeln!(
                t,
                "{} {:.3} {:?} {:.3} {:.3} {} {:.4} {:.4} {:.4} {:.3}",
                poses.len(),
                scan.stamp_secs,
                outcome.source,
                q,
                sc,
                u8::from(edge),
                d.x,
                d.y,
                d.theta,
                outcome.push_secs * 1e3
            )?;
        }
        poses.push(pose);
    }
    let t_lodo = t_run.elapsed().as_secs_f64();

    let mut f = std::io::BufWriter::new(std::fs::File::create(&args[2])?);
    for (scan, p) in scans.iter().zip(&poses) {
        writeln!(
            f,
            "{:.6} {:.6} {:.6} 0 0 0 {:.9} {:.9}",
            scan.stamp_secs,
            p.x,
            p.y,
            (p.theta / 2.0).sin(),
            (p.theta / 2.0).cos()
        )?;
    }
    f.flush()?;

    let mut sorted = push_secs.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let pct = |q: f64| sorted.get(((sorted.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0.0) * 1e3;
    let stats = lodometry.stats();
    println!("{}: {} scans, odometry {}, parsed in {:.2} s", args[1], scans.len(), has_odometry, t_parse);
    println!(
        "time per scan: mean {:.3} ms, median {:.3} ms, p90 {:.3} ms, p99 {:.3} ms, max {:.3} ms; all scans {:.2} s",
        stats.mean_push_secs() * 1e3,
        pct(0.5),
        pct(0.9),
        pct(0.99),
        pct(1.0),
        t_lodo
    );
    let per_scan = |s: f64| s / stats.scans.max(1) as f64 * 1e3;
    println!("  of which matching {:.3} ms/scan, local map {:.3} ms/scan", per_scan(stats.match_secs), per_scan(stats.map_secs));
    let mut slowest: Vec<(usize, f64)> = push_secs.iter().copied().enumerate().collect();
    slowest.sort_by(|a, b| b.1.total_cmp(&a.1));
    for &(i, s) in slowest.iter().take(5) {
        println!("  slow scan {i} (t = {:.3}): {:.3} ms", scans.get(i).map_or(0.0, |s| s.stamp_secs), s * 1e3);
    }
    println!("{stats:#?}");
    for (t, source, quality) in fallbacks.iter().take(20) {
        println!("  fallback at t = {t:.3}: {source:?} (quality {quality:.2})");
    }
    if fallbacks.len() > 20 {
        println!("  ... {} fallbacks in all", fallbacks.len());
    }
    Ok(())
}
