//! Loop closing again on a saved path, for tuning `[loops]` without the filter:
//! `loops_replay dump LOG PATH.txt [CONFIG.toml]` runs the filter and saves what loop
//! closing takes; `loops_replay close PATH.txt OUT.tum [CONFIG.toml]` closes loops on it.
//! With REPLAY_PATH_MOTION set, the motion edges follow the path instead of the
//! front end. A developer's tool; users run `fleetslam map`.

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;
use fleetslam::config::Config;
use fleetslam::geometry::Pose2;
use fleetslam::input::chain_by_motion;
use fleetslam::io::carmen::read_carmen;
use fleetslam::loops::{close_loops, PathScan};
use fleetslam::slam::SingleRobotMapper;
use std::io::Write;

/// A node of the saved path: stamp, pose, front-end pose, end points.
type Row = (f64, Pose2, Pose2, Vec<(f64, f64)>);

fn config(path: Option<&String>) -> Result<Config, Box<dyn std::error::Error>> {
    Ok(match path {
        Some(p) => Config::from_toml(&std::fs::read_to_string(p)?, p)?,
        None => Config::default(),
    })
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("dump") if args.len() >= 4 => {
            let log = read_carmen(std::path::Path::new(&args[2]))?;
            let mut mapper = SingleRobotMapper::new(&log, config(args.get(4))?)?;
            while !mapper.done() {
                mapper.step(1000);
            }
            let (path, points) = mapper.loop_input();
            let mut f = std::io::BufWriter::new(std::fs::File::create(&args[3])?);
            // First every scan's stamp and motion pose, then the path's nodes.
            writeln!(f, "{}", mapper.records().len())?;
            for (r, o) in mapper.records().iter().zip(mapper.motion_poses()) {
                writeln!(f, "{:.6} {} {} {}", r.stamp_secs, o.x, o.y, o.theta)?;
            }
            for (&(tag, p), pts) in path.iter().zip(&points) {
                let o = mapper.motion_poses()[tag as usize];
                let stamp = mapper.records()[tag as usize].stamp_secs;
                write!(f, "{tag} {stamp:.6} {} {} {} {} {} {} {}", p.x, p.y, p.theta, o.x, o.y, o.theta, pts.len())?;
                for (x, y) in pts {
                    write!(f, " {x} {y}")?;
                }
                writeln!(f)?;
            }
        }
        Some("close") if args.len() >= 4 => {
            let cfg = config(args.get(4))?;
            let text = std::fs::read_to_string(&args[2])?;
            let mut lines = text.lines().enumerate();
            let mut numbers = || -> Result<Vec<f64>, String> {
                let (n, line) = lines.next().ok_or(format!("{}: ends early", args[2]))?;
                line.split_whitespace()
                    .map(|t| t.parse().map_err(|_| format!("{}:{}: not a number: {t}", args[2], n + 1)))
                    .collect()
            };
            let records = numbers()?.first().copied().unwrap_or(0.0) as usize;
            let mut motion: Vec<(f64, Pose2)> = Vec::with_capacity(records);
            for _ in 0..records {
                let v = numbers()?;
                motion.push((v[0], Pose2::new(v[1], v[2], v[3])));
            }
            let mut tags = Vec::new();
            let mut rows: Vec<Row> = Vec::new();
            while let Ok(v) = numbers() {
                tags.push(v[0] as u32);
                let v = &v[1..];
                let n = v[7] as usize;
                let pts = (0..n).map(|k| (v[8 + 2 * k], v[9 + 2 * k])).collect();
                rows.push((v[0], Pose2::new(v[1], v[2], v[3]), Pose2::new(v[4], v[5], v[6]), pts));
            }
            let scans: Vec<PathScan> = rows
                .iter()
                .map(|(t, p, o, pts)| PathScan {
                    world_from_robot: *p,
                    odom_from_robot: std::env::var_os("REPLAY_PATH_MOTION").is_none().then_some(*o),
                    stamp_secs: *t,
                    points_in_robot: pts,
                })
                .collect();
            let (poses, stats) = close_loops(&scans, &cfg.lodometry, &cfg.loops, true);
            eprintln!("{stats:?}");
            let path: Vec<(u32, Pose2)> = tags.into_iter().zip(poses).collect();
            let motion_poses: Vec<Pose2> = motion.iter().map(|m| m.1).collect();
            let all = chain_by_motion(&motion_poses, &path);
            let mut f = std::io::BufWriter::new(std::fs::File::create(&args[3])?);
            for ((t, _), p) in motion.iter().zip(&all) {
                writeln!(f, "{t:.6} {:.6} {:.6} 0 0 0 {:.9} {:.9}", p.x, p.y, (p.theta / 2.0).sin(), (p.theta / 2.0).cos())?;
            }
        }
        _ => {
            eprintln!("usage: loops_replay dump LOG PATH.txt [CONFIG.toml] | close PATH.txt OUT.tum [CONFIG.toml]");
            std::process::exit(2);
        }
    }
    Ok(())
}
