#![allow(clippy::unwrap_used)] // a panic is how a test fails

use super::config::RobotSpec;
use super::*;
use crate::io::carmen::parse_carmen;

/// Whether a disc overlaps an occupied cell (exact: distance to each cell square).
fn overlaps_wall(world: &World, x: f64, y: f64, r: f64) -> bool {
    let res = world.resolution_m();
    let (ox, oy) = world.origin_m();
    let span = (r / res).ceil() as i64 + 1;
    let (cx, cy) = (((x - ox) / res).floor() as i64, ((y - oy) / res).floor() as i64);
    for iy in cy - span..=cy + span {
        for ix in cx - span..=cx + span {
            if ix < 0 || iy < 0 || ix >= world.width() as i64 || iy >= world.height() as i64 {
                return true;
            }
            if !world.cells()[iy as usize * world.width() + ix as usize] {
                continue;
            }
            let (x0, y0) = (ox + ix as f64 * res, oy + iy as f64 * res);
            let dx = (x0 - x).max(0.0).max(x - (x0 + res));
            let dy = (y0 - y).max(0.0).max(y - (y0 + res));
            if dx.hypot(dy) < r {
                return true;
            }
        }
    }
    false
}

fn assert_no_overlaps(sim: &Simulation) {
    let r = sim.config().robot.radius_m;
    let poses = sim.true_poses();
    for (i, p) in poses.iter().enumerate() {
        assert!(!overlaps_wall(sim.world(), p.x, p.y, r), "robot{i} overlaps a wall at {p:?}, step {}", sim.steps_done());
        for (j, q) in poses.iter().enumerate().skip(i + 1) {
            let d = (p.x - q.x).hypot(p.y - q.y);
            assert!(d >= 2.0 * r, "robot{i} and robot{j} overlap ({d} m) at step {}", sim.steps_done());
        }
    }
}

fn short(duration_s: f64, robots: usize, seed: u64) -> SimConfig {
    let mut c = SimConfig::default();
    c.sim.duration_s = duration_s;
    c.sim.robots = robots;
    c.sim.seed = seed;
    c
}

/// A 20 x 10 m room (0.05 m cells) with a wall across x = 10 from y = 0 to 7.
fn room_with_wall() -> World {
    let (w, h, res) = (400, 200, 0.05);
    let mut cells = vec![false; w * h];
    for iy in 0..h {
        for ix in 0..w {
            let border = ix < 2 || iy < 2 || ix >= w - 2 || iy >= h - 2;
            let wall = (199..=201).contains(&ix) && iy < 140;
            cells[iy * w + ix] = border || wall;
        }
    }
    World::from_occupancy(w, h, cells, res, (0.0, 0.0)).unwrap()
}

fn standing(starts: &[[f64; 3]]) -> Vec<RobotSpec> {
    starts.iter().map(|&s| RobotSpec { start: Some(s), route: Some(vec![]), group: None }).collect()
}

fn all_logs(sim: &mut Simulation) -> Vec<String> {
    (0..sim.names().len()).map(|i| sim.take_log(i)).collect()
}

#[test]
fn default_team_never_overlaps_walls_or_each_other() {
    let mut sim = Simulation::new(short(150.0, 4, 1), None).unwrap();
    while !sim.done() {
        sim.run(1).unwrap();
        assert_no_overlaps(&sim);
    }
    // They explore: every robot drove a fair distance.
    for (i, (d, _)) in sim.robot_stats().iter().enumerate() {
        assert!(*d > 20.0, "robot{i} drove only {d} m");
    }
    // Pairs see each other at the start.
    let first: Vec<&Encounter> = sim.encounters().iter().filter(|e| e.stamp_secs == 0.0).collect();
    assert!(first.len() >= 4, "{first:?}");
}

#[test]
fn scripted_robots_pass_each_other_in_a_corridor() {
    // Two robots drive the bottom corridor of the generated world in opposite
    // directions, a third crosses their way.
    let mut c = short(90.0, 3, 2);
    let y = c.world.outer_room_depth_m + 0.5 * c.world.corridor_width_m;
    c.robots = vec![
        RobotSpec { start: Some([6.0, y, 0.0]), route: Some(vec![[25.0, y]]), group: None },
        RobotSpec { start: Some([25.0, y, std::f64::consts::PI]), route: Some(vec![[6.0, y]]), group: None },
        RobotSpec { start: Some([15.0, y + 0.5, 0.0]), route: Some(vec![[10.0, y - 0.4], [20.0, y]]), group: None },
    ];
    let mut sim = Simulation::new(c, None).unwrap();
    while !sim.done() {
        sim.run(1).unwrap();
        assert_no_overlaps(&sim);
    }
    let p = sim.true_poses();
    assert!((p[0].x - 25.0).abs() < 0.2 && (p[1].x - 6.0).abs() < 0.2, "{p:?}");
    assert!((p[2].x - 20.0).abs() < 0.2, "{p:?}");
    // They met, so the lasers saw them: some beams ended on a robot, not a wall.
    assert!(sim.encounters().iter().any(|e| e.observer == 0 && e.observed == 1));
}

#[test]
fn laser_ranges_hit_walls_and_robots_at_the_right_distance() {
    let mut c = short(0.2, 2, 3);
    c.laser.range_sigma_m = 0.0;
    c.laser.dropout_rate = 0.0;
    // robot0 at (5, 5) facing +x; the room's right wall of the left half is the
    // inner wall at x = 9.95; robot1 at (5, 8) straight to its left (+y).
    c.robots = standing(&[[5.0, 5.0, 0.0], [5.0, 8.0, 0.0]]);
    let mut sim = Simulation::new(c, Some(room_with_wall())).unwrap();
    sim.run(1).unwrap();
    let log = sim.take_log(0);
    let parsed = parse_carmen(log.as_bytes(), "r0.clf").unwrap();
    let s = &parsed.scans[0];
    assert_eq!(s.ranges_m.len(), 181);
    let centre = s.ranges_m[90] as f64; // straight ahead
    assert!((centre - 4.95).abs() < 1e-3, "{centre}");
    let left = s.ranges_m[180] as f64; // +90°: robot1's disc, 3 m away minus its radius
    assert!((left - 2.8).abs() < 1e-3, "{left}");
    let right = s.ranges_m[0] as f64; // -90°: the outer wall at y = 0.1
    assert!((right - 4.9).abs() < 1e-3, "{right}");
}

#[test]
fn detector_respects_range_and_line_of_sight() {
    let mut c = short(3.0, 4, 4);
    c.detector.sigma_xy_m = 0.0;
    c.detector.sigma_theta_rad = 0.0;
    // robot0 sees robot1 (3 m, clear); robot2 is 7.2 m away behind the wall's end;
    // robot3 is 9 m away in the open (beyond 8 m).
    c.robots = standing(&[[5.0, 8.5, 0.0], [8.0, 8.5, 0.0], [11.5, 5.5, 0.0], [14.0, 8.5, 0.0]]);
    let mut sim = Simulation::new(c, Some(room_with_wall())).unwrap();
    while !sim.done() {
        sim.run(100).unwrap();
    }
    let logs = all_logs(&mut sim);
    let seen = |log: &str| -> Vec<String> {
        parse_carmen(log.as_bytes(), "x").unwrap().detections.iter().map(|d| d.observed.clone()).collect()
    };
    let s0 = seen(&logs[0]);
    assert!(s0.contains(&"robot1".to_string()), "{s0:?}");
    assert!(!s0.contains(&"robot3".to_string()), "9 m is beyond range: {s0:?}");
    assert!(!s0.contains(&"robot2".to_string()), "behind the wall: {s0:?}");
    // robot1 (8, 8.5) sees robot3 (14, 8.5) 6 m away above the wall's end (y = 7).
    assert!(seen(&logs[1]).contains(&"robot3".to_string()));
    // At most one per second per pair: stamps 0, 1, 2, 3 over 3 s.
    let n01 = sim.encounters().iter().filter(|e| e.observer == 0 && e.observed == 1).count();
    assert_eq!(n01, 4);
    // The pose is robot1's centre in robot0's frame (exact without noise).
    let d = &parse_carmen(logs[0].as_bytes(), "x").unwrap().detections[0];
    assert!((d.observed_in_observer.x - 3.0).abs() < 1e-6 && d.observed_in_observer.y.abs() < 1e-6);
}

#[test]
fn same_seed_same_logs() {
    let run = |seed| {
        let mut sim = Simulation::new(short(40.0, 4, seed), None).unwrap();
        while !sim.done() {
            sim.run(50).unwrap();
        }
        all_logs(&mut sim)
    };
    let a = run(9);
    assert_eq!(a, run(9));
    assert_ne!(a, run(10));
    // Every log parses, with scans at 5 Hz and odometry at 10 Hz.
    for log in &a {
        let parsed = parse_carmen(log.as_bytes(), "x").unwrap();
        assert_eq!(parsed.scans.len(), 201);
        assert_eq!(parsed.odometry.len(), 401);
    }
}

#[test]
fn bad_starts_and_routes_are_errors() {
    let mut c = short(1.0, 2, 1);
    c.robots = standing(&[[5.0, 5.0, 0.0], [5.1, 5.0, 0.0]]);
    let e = Simulation::new(c.clone(), Some(room_with_wall())).err().unwrap().to_string();
    assert!(e.contains("overlapping"), "{e}");
    c.robots = standing(&[[10.0, 3.0, 0.0], [5.0, 5.0, 0.0]]);
    let e = Simulation::new(c.clone(), Some(room_with_wall())).err().unwrap().to_string();
    assert!(e.contains("robot0") && e.contains("wall"), "{e}");
    c.robots = standing(&[[3.0, 3.0, 0.0], [5.0, 5.0, 0.0]]);
    c.robots[1].route = Some(vec![[10.0, 2.0]]);
    let e = Simulation::new(c, Some(room_with_wall())).err().unwrap().to_string();
    assert!(e.contains("route point 0"), "{e}");
}
