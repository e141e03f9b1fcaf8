//! Developer tool (no Python): simulate a team and print timings and encounters.
//! `cargo run --release --example simulate -- [DURATION_S] [SEED] [ROBOTS] [OUTDIR]`

use fleetslam::sim::{SimConfig, Simulation};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let mut config = SimConfig::default();
    if let Some(d) = args.get(1) {
        config.sim.duration_s = d.parse()?;
    }
    if let Some(s) = args.get(2) {
        config.sim.seed = s.parse()?;
    }
    if let Some(n) = args.get(3) {
        config.sim.robots = n.parse()?;
    }
    let t0 = Instant::now();
    let mut sim = Simulation::new(config, None)?;
    let setup = t0.elapsed().as_secs_f64();
    if let Some(dir) = args.get(4) {
        sim.open_logs(std::path::Path::new(dir))?;
    }
    while !sim.done() {
        sim.run(200)?;
        if args.get(4).is_none() {
            for i in 0..sim.names().len() {
                sim.take_log(i);
            }
        }
    }
    sim.finish()?;
    let total = t0.elapsed().as_secs_f64();
    let groups = sim.groups().to_vec();
    let cross = sim.encounters().iter().find(|e| groups[e.observer] != groups[e.observed]);
    println!("setup {setup:.2} s, total {total:.2} s; {} detections", sim.encounters().len());
    println!("first cross-group encounter: {:?}", cross);
    for (i, (d, b)) in sim.robot_stats().iter().enumerate() {
        println!("robot{i}: group {:?}, start {:?}, drove {d:.1} m, blocked {b} steps", groups[i], sim.config().robots[i].start);
    }
    Ok(())
}
