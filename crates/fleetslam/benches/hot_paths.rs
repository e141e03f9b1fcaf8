//! Criterion micro-benchmarks of the engine's hot paths (issue 6):
//!
//! - `sensor_model`: S, `SensorModel::log_likelihood` of a scan against a map built
//!   from the scans before it, at the scan's pose and a few centimetres off it;
//! - `map_update`: M, `models::integrate_scan` into a map the grid owns alone, and
//!   into a fresh copy that shares every tile (the copy-on-write a resampled
//!   particle pays);
//! - `filter_update`: one `ParticleFilter::update` at 100 particles with
//!   `resample_threshold` 1.0 (resamples every update, so every particle's touched
//!   tiles are cloned on write) and 0.0 (never resamples), and cloning the 100
//!   particles alone (Arc-shared maps and paths);
//! - `scan_matcher`: one `frontend::Lodometry::push` (search, refinement, local-map
//!   update) of the next scan after a local map of the scans before it.
//!
//! Data: Intel's scans up to the 200th that the filter would use (decimated as the
//! filter does, 0.1 m or 0.1 rad, on the front end's poses) where `../shared/datasets`
//! is beside the checkout, else a robot in a synthetic corridor (the tests' ray
//! caster; also with `FLEETSLAM_BENCH_SYNTHETIC=1`). Maps are built from those scans at the front end's (lodometry) poses; the
//! measured scan is the last one, against the map of the scans before it.
//!
//! ```text
//! cargo bench -p fleetslam --bench hot_paths              # all, criterion's default sampling
//! cargo bench -p fleetslam --bench hot_paths -- --quick   # a fast pass
//! cargo bench -p fleetslam --bench hot_paths -- sensor    # one group (a name filter)
//! ```
#![allow(clippy::unwrap_used)] // a benchmark's setup may panic

use criterion::{black_box, criterion_group, criterion_main, BatchSize, Criterion};
use fleetslam::config::Config;
use fleetslam::filter::{Motion, ParticleFilter};
use fleetslam::frontend::{lodometry_for_records, Lodometry};
use fleetslam::grid::TiledGrid;
use fleetslam::input::{scan_records, ScanRecord};
use fleetslam::io::carmen::{read_carmen, LaserScan};
use fleetslam::models::{integrate_scan, PreparedScan, SensorModel};
use fleetslam::Pose2;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Duration;

#[path = "../tests/common/mod.rs"]
mod common;

/// Scans the filter uses (after decimation); the last one is the one measured.
const USED_SCANS: usize = 200;
/// Scans read from the log to find them (Intel's first 200 used scans are within its
/// first 1200 or so).
const SCANS_READ: usize = 2000;
const PARTICLES: usize = 100;

struct Data {
    config: Config,
    records: Vec<ScanRecord>,
    /// Lodometric pose of every record.
    poses: Vec<Pose2>,
    /// Indices of the records the filter would use (decimated).
    used: Vec<usize>,
    prepared: Vec<PreparedScan>,
}

fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let config = Config::default();
        let (source, records) = intel_records().unwrap_or_else(|| ("synthetic corridor".to_string(), corridor_records()));
        let (poses, _) = lodometry_for_records(&records, &config.lodometry, &config.sensor);
        let mut used = vec![0];
        for i in 1..records.len() {
            if used.len() == USED_SCANS {
                break;
            }
            let d = poses[*used.last().unwrap()].between(&poses[i]);
            if d.translation_norm() >= config.decimation.min_distance_m || d.theta.abs() >= config.decimation.min_rotation_rad {
                used.push(i);
            }
        }
        let mut records = records;
        records.truncate(used.last().unwrap() + 1);
        let poses = poses[..records.len()].to_vec();
        let prepared = records.iter().map(|r| r.prepare(&config.sensor)).collect();
        eprintln!("hot_paths: {source}, the first {} scans, {} of them used by the filter", records.len(), used.len());
        Data { config, records, poses, used, prepared }
    })
}

fn intel_records() -> Option<(String, Vec<ScanRecord>)> {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets/intel.clf.gz"));
    if std::env::var_os("FLEETSLAM_BENCH_SYNTHETIC").is_some() {
        eprintln!("hot_paths: FLEETSLAM_BENCH_SYNTHETIC is set; using a synthetic corridor");
        return None;
    }
    if !path.exists() {
        eprintln!("hot_paths: {} is absent; using a synthetic corridor", path.display());
        return None;
    }
    let log = read_carmen(&path).unwrap();
    let mut records = scan_records(&log, &fleetslam::config::InputConfig::default()).unwrap();
    records.truncate(SCANS_READ);
    Some(("Intel".to_string(), records))
}

/// A robot driving down the tests' corridor at 0.5 m/s with a 180-beam laser at 5 Hz.
fn corridor_records() -> Vec<ScanRecord> {
    let walls = common::corridor(40.0);
    let increment_rad = std::f64::consts::PI / 179.0;
    (0..USED_SCANS + 50)
        .map(|i| {
            let t = i as f64 * 0.2;
            let pose = Pose2::new(0.1 * i as f64, 0.3 * (0.05 * i as f64).sin(), 0.15 * (0.05 * i as f64).cos());
            let ranges_m = common::cast(&walls, &[], 0.2, &pose, -std::f64::consts::FRAC_PI_2, increment_rad, 180, 50.0);
            let scan = LaserScan {
                stamp_secs: t,
                line: i + 1,
                laser_id: 1,
                angle_min_rad: -std::f64::consts::FRAC_PI_2,
                angle_increment_rad: increment_rad,
                max_range_m: 50.0,
                ranges_m,
                robot_from_laser: Pose2::IDENTITY,
                odom: Some(pose),
            };
            ScanRecord { stamp_secs: t, odom: pose, scan }
        })
        .collect()
}

/// The map of the used scans before `last` (at their lodometric poses).
fn map_before(d: &Data, last: usize) -> TiledGrid {
    let mut grid = TiledGrid::new(d.config.grid.resolution_m);
    for &i in d.used.iter().filter(|&&i| i < last) {
        integrate_scan(&mut grid, &d.config.grid, &d.poses[i], &d.prepared[i]);
    }
    grid
}

fn sensor_model(c: &mut Criterion) {
    let d = data();
    let last = *d.used.last().unwrap();
    let map = map_before(d, last);
    let sensor = SensorModel::new(&d.config.sensor, &d.config.grid);
    let scan = &d.prepared[last];
    let pose = d.poses[last];
    let off = pose * Pose2::new(0.05, -0.03, 0.02);
    let mut g = c.benchmark_group("sensor_model");
    g.bench_function("log_likelihood/at_pose", |b| b.iter(|| sensor.log_likelihood(black_box(&map), black_box(&pose), scan)));
    g.bench_function("log_likelihood/off_pose", |b| b.iter(|| sensor.log_likelihood(black_box(&map), black_box(&off), scan)));
    g.finish();
}

fn map_update(c: &mut Criterion) {
    let d = data();
    let last = *d.used.last().unwrap();
    let map = map_before(d, last);
    let (scan, pose) = (&d.prepared[last], d.poses[last]);
    let mut g = c.benchmark_group("map_update");
    // The same scan again and again: log odds clamp, so the work per call stays the same.
    let mut owned = map.clone();
    integrate_scan(&mut owned, &d.config.grid, &pose, scan);
    g.bench_function("integrate_scan/owned", |b| b.iter(|| integrate_scan(&mut owned, &d.config.grid, black_box(&pose), scan)));
    // A copy sharing every tile: the touched ones are cloned on write.
    g.bench_function("integrate_scan/shared_copy", |b| {
        b.iter_batched_ref(|| map.clone(), |m| integrate_scan(m, &d.config.grid, black_box(&pose), scan), BatchSize::SmallInput)
    });
    g.finish();
}

/// A filter of PARTICLES particles that has taken the used scans before `last`.
fn filter_before(d: &Data, last: usize, resample_threshold: f64, parallel: bool) -> ParticleFilter {
    let mut filter = new_filter(d, resample_threshold, parallel);
    let start = d.poses[d.used[0]];
    let instance = filter.add_instance(|_, _| start);
    let mut previous: Option<usize> = None;
    for &i in d.used.iter().filter(|&&i| i < last) {
        let motion = previous.map_or(Motion::Stay, |j| Motion::Forward(d.poses[j].between(&d.poses[i])));
        filter.update(instance, motion, &d.prepared[i], i as u32);
        previous = Some(i);
    }
    filter
}

fn filter_update(c: &mut Criterion) {
    let d = data();
    let (prev, last) = (d.used[d.used.len() - 2], *d.used.last().unwrap());
    let motion = Motion::Forward(d.poses[prev].between(&d.poses[last]));
    let scan = &d.prepared[last];
    let mut g = c.benchmark_group("filter_update");
    g.sample_size(20);
    for (name, threshold, parallel) in
        [("resample_always", 1.0, true), ("resample_never", 0.0, true), ("resample_always_serial", 1.0, false)]
    {
        let base = filter_before(d, last, threshold, parallel);
        // ParticleFilter is not Clone: rebuild it from its particles for every batch.
        g.bench_function(format!("{PARTICLES}p/{name}"), |b| {
            b.iter_batched_ref(
                || {
                    let mut f = new_filter(d, threshold, parallel);
                    f.particles = base.particles.clone();
                    f
                },
                |f| f.update(0, motion, scan, last as u32),
                BatchSize::SmallInput,
            )
        });
    }
    let base = filter_before(d, last, 1.0, true);
    g.bench_function(format!("{PARTICLES}p/clone_particles"), |b| b.iter(|| black_box(base.particles.clone())));
    g.finish();
}

/// A filter of PARTICLES empty particles.
fn new_filter(d: &Data, resample_threshold: f64, parallel: bool) -> ParticleFilter {
    let mut config = d.config.clone();
    config.filter.particles = PARTICLES;
    config.filter.resample_threshold = resample_threshold;
    config.filter.parallel = parallel;
    ParticleFilter::new(&config)
}

fn scan_matcher(c: &mut Criterion) {
    let d = data();
    let last = d.records.len() - 1;
    let mut lodometry = Lodometry::new(d.config.lodometry.clone());
    for (r, scan) in d.records.iter().zip(&d.prepared).take(last) {
        lodometry.push(r.stamp_secs, Some(r.odom), scan);
    }
    let r = &d.records[last];
    let mut g = c.benchmark_group("scan_matcher");
    g.bench_function("lodometry_push", |b| {
        b.iter_batched_ref(|| lodometry.clone(), |l| l.push(r.stamp_secs, Some(r.odom), &d.prepared[last]), BatchSize::SmallInput)
    });
    g.finish();
}

fn config() -> Criterion {
    // Short runs: the machine is shared; pass criterion's own flags to change them.
    Criterion::default().warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2)).sample_size(30)
}

criterion_group! { name = benches; config = config(); targets = sensor_model, map_update, filter_update, scan_matcher }
criterion_main!(benches);
