//! Maps a team folder (`<robot>.clf` per robot and `team.toml`, as `fleetslam
//! simulate` writes) with the team filter and prints where the time went:
//! `cargo run --release --example map_team -- DIR [CONFIG.toml]`.
//! A developer's tool for profiling; users run `fleetslam team`.

// The Python module's allocator (crates/fleetslam-py), so that this times what users get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use fleetslam::config::Config;
use fleetslam::io::carmen::read_carmen;
use fleetslam::team::{TeamMapper, TeamRobotData, TeamSpec};
use std::collections::BTreeMap;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 2 {
        eprintln!("usage: map_team DIR [CONFIG.toml]");
        std::process::exit(2);
    }
    let dir = std::path::Path::new(&args[1]);
    let config = match args.get(2) {
        Some(p) => Config::from_toml(&std::fs::read_to_string(p)?, p)?,
        None => Config::default(),
    };
    let team: toml::Table = toml::from_str(&std::fs::read_to_string(dir.join("team.toml"))?)?;
    let detector = team.get("detector").and_then(|d| d.as_table());
    let number =
        |t: Option<&toml::Table>, k: &str, default: f64| t.and_then(|t| t.get(k)).and_then(|v| v.as_float()).unwrap_or(default);
    let spec = TeamSpec {
        origin: team.get("origin").and_then(|v| v.as_str()).unwrap_or("robot0").to_string(),
        robot_radius_m: number(Some(&team), "robot_radius_m", 0.2),
        detector_sigma_xy_m: number(detector, "sigma_xy_m", 0.03),
        detector_sigma_theta_rad: number(detector, "sigma_theta_rad", 0.02),
        initial_poses: BTreeMap::new(),
        teammates_in_scans: team.get("teammates_in_scans").and_then(|v| v.as_bool()).unwrap_or(false),
    };
    let t0 = Instant::now();
    let mut paths: Vec<_> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "clf"))
        .collect();
    paths.sort();
    let mut data = Vec::new();
    for p in &paths {
        let name = p.file_stem().and_then(|s| s.to_str()).unwrap_or("robot").to_string();
        data.push(TeamRobotData::from_log(&name, &read_carmen(p)?, &config.input)?);
    }
    let t_read = t0.elapsed().as_secs_f64();
    let mut mapper = TeamMapper::new(data, spec, config)?;
    while !mapper.done() {
        mapper.step(1000);
    }
    let t_map = t0.elapsed().as_secs_f64() - t_read;
    let t1 = Instant::now();
    let map = mapper.best_map();
    let t_draw = t1.elapsed().as_secs_f64();
    let mut secs: Vec<f64> = mapper.timings().iter().map(|t| t.secs).collect();
    let filter_secs: f64 = secs.iter().sum();
    secs.sort_by(|a, b| a.total_cmp(b));
    let p99 = secs.get((secs.len() as f64 * 0.99) as usize).copied().unwrap_or(0.0);
    let mem = mapper.grid_memory();
    // FNV-1a over the best map's cells: equal runs give equal maps (a check that a
    // speed change left the results alone).
    let (cells, width, height, _) = map.to_dense();
    let checksum = cells.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, c| (h ^ u64::from(c.to_bits())).wrapping_mul(0x100_0000_01b3));
    eprintln!("best map {width} x {height} cells, checksum {checksum:016x}");
    eprintln!(
        "read {t_read:.1} s, mapping {t_map:.1} s (filter updates {filter_secs:.1} s: {} updates, mean {:.2} ms, p99 {:.2} ms), map drawn in {t_draw:.2} s ({} tiles); grid: {} unique tiles of {} refs, {} shared; {} resamplings",
        secs.len(),
        filter_secs / secs.len().max(1) as f64 * 1e3,
        p99 * 1e3,
        map.tile_count(),
        mem.unique_tiles,
        mem.tile_refs,
        mem.shared_tiles,
        mapper.filter().stats.resamples
    );
    for r in mapper.reports() {
        eprintln!(
            "  {}: {} scans, {} kept, joined {:?}, updates {}",
            r.name,
            r.scans,
            r.kept,
            r.join.map(|j| j.stamp_secs),
            r.updates
        );
    }
    Ok(())
}
