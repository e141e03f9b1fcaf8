//! Maps a CARMEN log and writes the trajectory (TUM) to stdout's named file:
//! `cargo run --release --example map_log -- LOG OUT.tum [CONFIG.toml]`.
//! A developer's tool for tuning; users run `fleetslam map`.

// The Python module's allocator (crates/fleetslam-py), so that this times what users get.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use fleetslam::config::Config;
use fleetslam::io::carmen::read_carmen;
use fleetslam::slam::SingleRobotMapper;
use std::io::Write;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: map_log LOG OUT.tum [CONFIG.toml]");
        std::process::exit(2);
    }
    let config = match args.get(3) {
        Some(p) => Config::from_toml(&std::fs::read_to_string(p)?, p)?,
        None => Config::default(),
    };
    let t0 = Instant::now();
    let log = read_carmen(std::path::Path::new(&args[1]))?;
    let t_parse = t0.elapsed().as_secs_f64();
    let mut mapper = SingleRobotMapper::new(&log, config)?;
    while !mapper.done() {
        mapper.step(1000);
    }
    let loops = mapper.close_loops();
    let stats = mapper.stats();
    let wall = t0.elapsed().as_secs_f64();
    if let Some(l) = loops {
        eprintln!("loops: {} keyframes, {} matches tried, {} edges, {:.2}s", l.keyframes, l.matches_tried, l.loop_edges, l.secs);
    }
    let traj = mapper.trajectory();
    let mut f = std::io::BufWriter::new(std::fs::File::create(&args[2])?);
    for (r, p) in mapper.records().iter().zip(&traj) {
        writeln!(f, "{:.6} {:.6} {:.6} 0 0 0 {:.9} {:.9}", r.stamp_secs, p.x, p.y, (p.theta / 2.0).sin(), (p.theta / 2.0).cos())?;
    }
    let mut u = stats.update_secs.clone();
    u.sort_by(|a, b| a.total_cmp(b));
    let mean = u.iter().sum::<f64>() / u.len().max(1) as f64;
    let p99 = u.get((u.len() as f64 * 0.99) as usize).copied().unwrap_or(0.0);
    let mem = mapper.grid_memory();
    eprintln!(
        "parse {:.2}s, total {:.1}s, scans {} used {}, resamples {}, refined {}, update mean {:.2} ms p99 {:.2} ms, tiles {} unique / {} refs",
        t_parse, wall, stats.scans_read, stats.scans_used, stats.resamples, stats.refined_updates, mean * 1e3, p99 * 1e3, mem.unique_tiles, mem.tile_refs
    );
    Ok(())
}
