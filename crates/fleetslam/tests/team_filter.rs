//! The team filter on small teams written here: robots driven along a corridor with
//! pillars, scans from a ray caster, ROBOTSEEN detections placed by hand. The
//! scenario is the paper's Fig. 8: robot b sees robot c early (t = 2 s), long before
//! robot a (the origin) sees b (t = 23 s); c never meets a, so c can join only
//! through b's acausal instance.
#![allow(clippy::unwrap_used)] // a panic is how a test fails

use fleetslam::config::{Config, TeamMode};
use fleetslam::geometry::normalize_angle;
use fleetslam::input::ScanRecord;
use fleetslam::io::carmen::{LaserScan, RobotSeen};
use fleetslam::team::{InstanceKind, Outcome, TeamMapper, TeamRobotData, TeamSpec, Via};
use fleetslam::Pose2;
use std::collections::BTreeMap;
use std::f64::consts::PI;

mod common;
use common::Segment;

const MAX_RANGE_M: f64 = 30.0;
const BEAMS: usize = 361;
const RATE_HZ: f64 = 5.0;
const DURATION_S: f64 = 30.0;

/// The corridor of the front end's tests, 46 m long and closed at both ends.
fn corridor() -> Vec<Segment> {
    let mut walls = common::corridor(45.0);
    walls.push(((46.0, -1.2), (46.0, 1.2)));
    walls.extend([((45.0, -1.2), (46.0, -1.2)), ((45.0, 1.2), (46.0, 1.2))]);
    walls
}

fn cast(walls: &[Segment], world_from_robot: &Pose2) -> Vec<f32> {
    cast_among(walls, &[], world_from_robot)
}

/// Ranges against the walls and against other robots, discs of radius 0.2 m.
fn cast_among(walls: &[Segment], robots: &[(f64, f64)], world_from_robot: &Pose2) -> Vec<f32> {
    common::cast(walls, robots, 0.2, world_from_robot, -PI, 2.0 * PI / BEAMS as f64, BEAMS, MAX_RANGE_M)
}

/// True poses of the three robots at time t.
fn truth(robot: &str, t: f64) -> Pose2 {
    match robot {
        // a drives +x, stops where it meets b.
        "a" => Pose2::new(0.5 * t.min(23.0), 0.1, 0.0),
        // b drives -x towards a, stops there.
        "b" => Pose2::new(25.0 - 0.5 * t.min(23.0), -0.1, PI),
        // s stands still all the time.
        "s" => Pose2::new(14.0, -0.3, PI),
        // c drives +x away from both, from behind b.
        _ => Pose2::new(28.0 + 0.5 * t, 0.0, 0.0),
    }
}

/// Odometry with a systematic error: 3 % scale on distance, starting at the origin.
fn robot_data(name: &str, walls: &[Segment], detections: Vec<RobotSeen>) -> TeamRobotData {
    let n = (DURATION_S * RATE_HZ) as usize;
    let start = truth(name, 0.0);
    let mut odom = Pose2::IDENTITY;
    let mut prev = start;
    let records = (0..n)
        .map(|k| {
            let t = 100.0 + k as f64 / RATE_HZ;
            let pose = truth(name, t - 100.0);
            let d = prev.between(&pose);
            odom = odom * Pose2::new(1.03 * d.x, 1.03 * d.y, d.theta);
            prev = pose;
            ScanRecord {
                stamp_secs: t,
                odom,
                scan: LaserScan {
                    stamp_secs: t,
                    line: k + 1,
                    laser_id: 1,
                    angle_min_rad: -PI,
                    angle_increment_rad: 2.0 * PI / BEAMS as f64,
                    max_range_m: MAX_RANGE_M,
                    ranges_m: cast(walls, &pose),
                    robot_from_laser: Pose2::IDENTITY,
                    odom: Some(odom),
                },
            }
        })
        .collect();
    TeamRobotData { name: name.into(), source: format!("{name}.clf"), records, detections }
}

fn seen(observer: &str, observed: &str, t: f64) -> RobotSeen {
    let rel = truth(observer, t).between(&truth(observed, t));
    RobotSeen { stamp_secs: 100.0 + t, line: 1, observed: observed.into(), observed_in_observer: rel }
}

fn spec() -> TeamSpec {
    let mut initial_poses = BTreeMap::new();
    for r in ["a", "b", "c"] {
        initial_poses.insert(r.to_string(), truth(r, 0.0));
    }
    TeamSpec {
        origin: "a".into(),
        robot_radius_m: 0.2,
        detector_sigma_xy_m: 0.02,
        detector_sigma_theta_rad: 0.01,
        initial_poses,
        teammates_in_scans: false,
    }
}

fn team() -> Vec<TeamRobotData> {
    let walls = corridor();
    vec![
        robot_data("a", &walls, vec![seen("a", "b", 23.0), seen("a", "b", 25.0)]),
        robot_data("b", &walls, vec![seen("b", "c", 2.0)]),
        robot_data("c", &walls, vec![]),
    ]
}

fn run(mode: TeamMode, data: Vec<TeamRobotData>) -> TeamMapper {
    let mut config = Config::default();
    config.filter.particles = 20;
    config.team.mode = mode;
    let mut mapper = TeamMapper::new(data, spec(), config).unwrap();
    while !mapper.done() {
        mapper.step(50);
    }
    mapper
}

/// Largest position error of robot r's trajectory against the truth (the map frame
/// is a's first pose, which is the world frame here).
fn worst_error(mapper: &TeamMapper, r: usize, name: &str) -> f64 {
    let traj = mapper.trajectory(r);
    assert!(!traj.is_empty(), "{name} has no trajectory");
    traj.iter()
        .map(|&(_, stamp, pose)| {
            let want = truth(name, stamp - 100.0);
            let heading = normalize_angle(pose.theta - want.theta).abs();
            assert!(heading < 0.1, "{name} at {stamp}: heading off by {heading}");
            (pose.x - want.x).hypot(pose.y - want.y)
        })
        .fold(0.0, f64::max)
}

#[test]
fn virtual_mode_joins_c_through_bs_acausal_instance_and_maps_every_scan() {
    let mapper = run(TeamMode::Virtual, team());
    let reports = mapper.reports();
    let n = (DURATION_S * RATE_HZ) as usize;
    for (r, report) in reports.iter().enumerate() {
        let join = report.join.as_ref().unwrap_or_else(|| panic!("{} did not join", report.name));
        assert_eq!(report.in_map, Some((0, n - 1)), "{}: every scan in the map", report.name);
        assert_eq!(mapper.trajectory(r).len(), n);
        match (report.name.as_str(), &join.via) {
            ("a", Via::Origin) => {}
            ("b", Via::Encounter { observer: 0, instance: InstanceKind::Causal, .. }) => {}
            ("c", Via::Encounter { observer: 1, instance: InstanceKind::Acausal, .. }) => {}
            (name, via) => panic!("{name} joined via {via:?}"),
        }
    }
    let outcomes: Vec<Outcome> = mapper.encounters().iter().map(|e| e.outcome).collect();
    // a sees b twice: the first joins b, the second is recorded and ignored.
    assert_eq!(outcomes, vec![Outcome::Joined, Outcome::Ignored, Outcome::Joined]);
    for (r, name) in ["a", "b", "c"].iter().enumerate() {
        let worst = worst_error(&mapper, r, name);
        assert!(worst < 0.35, "{name}: worst position error {worst:.3} m");
    }
}

#[test]
fn later_encounters_weigh_the_particles_when_asked() {
    let mut config = Config::default();
    config.filter.particles = 20;
    config.team.encounter_updates = true;
    let mut mapper = TeamMapper::new(team(), spec(), config).unwrap();
    while !mapper.done() {
        mapper.step(50);
    }
    let outcomes: Vec<Outcome> = mapper.encounters().iter().map(|e| e.outcome).collect();
    // a's second sighting of b (both in the map, both at 25 s) is now a measurement.
    assert_eq!(outcomes, vec![Outcome::Joined, Outcome::Weighed, Outcome::Joined]);
    for (r, name) in ["a", "b", "c"].iter().enumerate() {
        assert!(worst_error(&mapper, r, name) < 0.35, "{name}");
    }
}

#[test]
fn join_mode_drops_the_data_before_each_join() {
    let mapper = run(TeamMode::Join, team());
    let reports = mapper.reports();
    let n = (DURATION_S * RATE_HZ) as usize;
    assert_eq!(reports[0].in_map, Some((0, n - 1)));
    // b enters at its kept scan nearest t = 23 s (decimation keeps one per 0.1 m).
    let (first, last) = reports[1].in_map.unwrap();
    assert!(first.abs_diff((23.0 * RATE_HZ) as usize) <= 1 && last == n - 1, "b in map {first}..{last}");
    // c was seen only by b before b joined: it never enters the map.
    assert!(reports[2].join.is_none() && reports[2].in_map.is_none());
    assert_eq!(mapper.encounters()[2].outcome, Outcome::Unused);
    assert!(worst_error(&mapper, 1, "b") < 0.35);
}

#[test]
fn known_mode_starts_every_robot_at_its_given_pose() {
    let mapper = run(TeamMode::Known, team());
    let n = (DURATION_S * RATE_HZ) as usize;
    for (r, (report, name)) in mapper.reports().iter().zip(["a", "b", "c"]).enumerate() {
        assert_eq!(report.in_map, Some((0, n - 1)), "{name}");
        assert!(worst_error(&mapper, r, name) < 0.35, "{name}");
    }
    assert!(mapper.encounters().iter().all(|e| e.outcome == Outcome::Ignored));
}

#[test]
fn each_arrival_costs_at_most_one_causal_and_one_acausal_update() {
    let mut config = Config::default();
    config.filter.particles = 5;
    let mut mapper = TeamMapper::new(team(), spec(), config).unwrap();
    let mut before = 0;
    while mapper.events_read() < mapper.event_count() {
        mapper.step(1);
        let now = mapper.timings().len();
        assert!(now - before <= 2, "{} updates for one arrival", now - before);
        before = now;
    }
    // The backlog drains afterwards, at the same pace (one cycle per step).
    while !mapper.done() {
        mapper.step(1);
        let now = mapper.timings().len();
        assert!(now - before <= 2 * 3);
        before = now;
    }
}

/// A team of a and b with no initial poses, mapped at 10 particles.
fn run_pair(data: Vec<TeamRobotData>) -> TeamMapper {
    let mut s = spec();
    s.initial_poses.clear();
    let mut config = Config::default();
    config.filter.particles = 10;
    let mut mapper = TeamMapper::new(data, s, config).unwrap();
    while !mapper.done() {
        mapper.step(100);
    }
    mapper
}

#[test]
fn an_encounter_at_the_very_first_scan_joins() {
    let walls = corridor();
    let mapper = run_pair(vec![robot_data("a", &walls, vec![seen("a", "b", 0.0)]), robot_data("b", &walls, vec![])]);
    let b = &mapper.reports()[1];
    assert!(b.join.is_some());
    assert_eq!(b.in_map, Some((0, (DURATION_S * RATE_HZ) as usize - 1)));
}

#[test]
fn a_robot_standing_still_joins_at_its_first_sighting() {
    // s keeps one scan per [team] stationary_update_s (5 s); a sees it at 12.1 s, 2 s
    // from its nearest kept scan, and s must join right there.
    let walls = corridor();
    let data = vec![robot_data("a", &walls, vec![seen("a", "s", 12.1)]), robot_data("s", &walls, vec![])];
    let mut s = spec();
    s.initial_poses.insert("s".into(), truth("s", 0.0));
    let mut config = Config::default();
    config.filter.particles = 10;
    let mut mapper = TeamMapper::new(data, s, config).unwrap();
    while !mapper.done() {
        mapper.step(100);
    }
    assert_eq!(mapper.encounters()[0].outcome, Outcome::Joined, "{:?}", mapper.warnings);
    assert_eq!(mapper.reports()[1].in_map, Some((0, (DURATION_S * RATE_HZ) as usize - 1)));
    assert!(worst_error(&mapper, 1, "s") < 0.2);
}

/// Two robots drive down a bare corridor 0.6 m apart, each in the other's scans,
/// each seeing the other once a second: with the detection mask the scan matcher
/// does not take the robot ahead for a wall that moves along.
fn convoy(mask_s: f64) -> f64 {
    let walls = vec![((-2.0, -1.2), (80.0, -1.2)), ((-2.0, 1.2), (80.0, 1.2)), ((-2.0, -1.2), (-2.0, 1.2))];
    let pose = |name: &str, t: f64| Pose2::new(0.5 * t + if name == "p" { 0.6 } else { 0.0 }, 0.0, 0.0);
    let n = 100;
    let data: Vec<TeamRobotData> = ["f", "p"]
        .iter()
        .map(|&name| {
            let other = if name == "f" { "p" } else { "f" };
            let mut odom = Pose2::IDENTITY;
            let records = (0..n)
                .map(|k| {
                    let t = k as f64 / RATE_HZ;
                    if k > 0 {
                        odom = odom * Pose2::new(1.03 * 0.5 / RATE_HZ, 0.0, 0.0);
                    }
                    let o = pose(other, t);
                    ScanRecord {
                        stamp_secs: 100.0 + t,
                        odom,
                        scan: LaserScan {
                            stamp_secs: 100.0 + t,
                            line: k + 1,
                            laser_id: 1,
                            angle_min_rad: -PI,
                            angle_increment_rad: 2.0 * PI / BEAMS as f64,
                            max_range_m: MAX_RANGE_M,
                            ranges_m: cast_among(&walls, &[(o.x, o.y)], &pose(name, t)),
                            robot_from_laser: Pose2::IDENTITY,
                            odom: Some(odom),
                        },
                    }
                })
                .collect();
            let detections = (0..n / 5)
                .map(|k| {
                    let t = k as f64;
                    let rel = pose(name, t).between(&pose(other, t));
                    RobotSeen { stamp_secs: 100.0 + t, line: 1, observed: other.into(), observed_in_observer: rel }
                })
                .collect();
            TeamRobotData { name: name.into(), source: format!("{name}.clf"), records, detections }
        })
        .collect();
    let spec = TeamSpec {
        origin: "f".into(),
        robot_radius_m: 0.2,
        detector_sigma_xy_m: 0.02,
        detector_sigma_theta_rad: 0.01,
        initial_poses: BTreeMap::new(),
        teammates_in_scans: false,
    };
    let mut config = Config::default();
    config.filter.particles = 10;
    config.team.detection_mask_s = mask_s;
    let mut mapper = TeamMapper::new(data, spec, config).unwrap();
    while !mapper.done() {
        mapper.step(100);
    }
    mapper.trajectory(0).iter().map(|&(_, t, p)| (p.x - pose("f", t - 100.0).x).abs()).fold(0.0, f64::max)
}

#[test]
fn a_robot_seen_ahead_is_not_taken_for_a_wall() {
    let masked = convoy(1.0);
    let unmasked = convoy(0.0);
    eprintln!("convoy: worst error {masked:.3} m with the detection mask, {unmasked:.3} m without");
    assert!(masked < 0.3, "with the detection mask, worst error {masked:.3} m");
    assert!(unmasked > 2.0 * masked, "without it {unmasked:.3} m (with it {masked:.3} m)");
}

#[test]
fn bad_teams_are_refused_or_reported() {
    let walls = corridor();
    // An unknown robot in a ROBOTSEEN: recorded with a note, never used.
    let data = vec![robot_data("a", &walls, vec![seen("a", "zed", 3.0)])];
    let mut config = Config::default();
    config.filter.particles = 5;
    let mut mapper = TeamMapper::new(data, spec(), config.clone()).unwrap();
    while !mapper.done() {
        mapper.step(100);
    }
    assert!(mapper.warnings.iter().any(|w| w.contains("zed") && w.contains("a.clf")), "{:?}", mapper.warnings);
    assert_eq!(mapper.encounters()[0].outcome, Outcome::Unused);
    // An origin that is not in the team.
    let mut s = spec();
    s.origin = "nobody".into();
    let e = TeamMapper::new(vec![robot_data("a", &walls, vec![])], s, config.clone()).err().unwrap().to_string();
    assert!(e.contains("nobody"), "{e}");
    // Known mode without initial poses.
    let mut s = spec();
    s.initial_poses.remove("b");
    config.team.mode = TeamMode::Known;
    let e = TeamMapper::new(team(), s, config).err().unwrap().to_string();
    assert!(e.contains("initial_poses") && e.contains('b'), "{e}");
}

#[test]
fn the_same_seed_gives_the_same_team_result() {
    let a = run(TeamMode::Virtual, team());
    let b = run(TeamMode::Virtual, team());
    for r in 0..3 {
        assert_eq!(format!("{:?}", a.trajectory(r)), format!("{:?}", b.trajectory(r)));
    }
}

#[test]
fn the_map_drawn_anew_is_the_best_particles_own() {
    // With whole beams in the particles' maps, replaying the updates along the best
    // particle's paths must give that particle's very map.
    let mut config = Config::default();
    config.filter.particles = 20;
    config.grid.particle_free_m = f64::INFINITY;
    let mut mapper = TeamMapper::new(team(), spec(), config).unwrap();
    while !mapper.done() {
        mapper.step(50);
    }
    let own = mapper.filter().best().map.to_dense();
    let drawn = mapper.draw_best_map().to_dense();
    assert!(own.1 * own.2 > 1000);
    assert_eq!((own.1, own.2, own.3), (drawn.1, drawn.2, drawn.3));
    let differ = own.0.iter().zip(&drawn.0).filter(|(a, b)| a != b).count();
    assert_eq!(differ, 0, "{differ} of {} cells differ", own.0.len());
}

/// The team's data pushed piece by piece, in time batches (as a networked node
/// releases it), with partial steps in between: the same joins, trajectories and
/// weights as the complete logs, bit for bit.
#[test]
fn incremental_mapper_equals_the_offline_one() {
    for mode in [TeamMode::Virtual, TeamMode::Join] {
        let offline = run(mode, team());
        let mut config = Config::default();
        config.filter.particles = 20;
        config.team.mode = mode;
        let data = team();
        let names: Vec<String> = data.iter().map(|d| d.name.clone()).collect();
        let mut mapper = TeamMapper::incremental(names, spec(), config, true).unwrap();
        let (mut next_scan, mut next_seen) = (vec![0usize; data.len()], vec![0usize; data.len()]);
        // Batches end at uneven times; a batch takes every event before its end.
        let mut end = 100.0;
        while end < 100.0 + DURATION_S + 2.0 {
            end += 0.7 + 0.45 * (end * 3.1).sin().abs();
            for (r, d) in data.iter().enumerate() {
                while next_seen[r] < d.detections.len() && d.detections[next_seen[r]].stamp_secs < end {
                    mapper.push_detection(r, d.detections[next_seen[r]].clone(), &d.source).unwrap();
                    next_seen[r] += 1;
                }
                while next_scan[r] < d.records.len() && d.records[next_scan[r]].stamp_secs < end {
                    mapper.push_scan(r, d.records[next_scan[r]].clone()).unwrap();
                    next_scan[r] += 1;
                }
                if next_scan[r] == d.records.len() && next_seen[r] == d.detections.len() && r == 2 {
                    mapper.end_robot(r).ok();
                }
            }
            mapper.step(7);
            assert!(!mapper.done());
        }
        assert!(mapper.push_scan(2, data[2].records[0].clone()).is_err(), "c has ended");
        assert!(mapper.push_scan(9, data[2].records[0].clone()).is_err(), "no robot 9");
        mapper.finish();
        while !mapper.done() {
            mapper.step(50);
        }
        assert_eq!(mapper.event_count(), offline.event_count());
        for r in 0..3 {
            assert_eq!(mapper.trajectory(r), offline.trajectory(r), "{mode:?}: robot {r}'s trajectory");
        }
        // Encounters are numbered in push order; compare them by observer and time.
        let outcomes = |m: &TeamMapper| {
            let mut v: Vec<_> =
                m.encounters().iter().map(|e| (e.observer, e.stamp_secs.to_bits(), e.outcome, e.instance)).collect();
            v.sort_by_key(|x| (x.0, x.1));
            v
        };
        assert_eq!(outcomes(&mapper), outcomes(&offline));
        let weights = |m: &TeamMapper| m.filter().particles.iter().map(|p| p.log_weight).collect::<Vec<_>>();
        assert_eq!(weights(&mapper), weights(&offline));
    }
}

#[test]
fn parallel_and_serial_team_runs_are_identical() {
    // In parallel, the robots' front ends run side by side, a few events ahead,
    // beside the filter (over a step's events, and past its end once all data is
    // in), and the particles are updated on several threads; the result must not
    // change, whatever the steps' sizes.
    let run_with = |parallel: bool, chunk: usize| {
        let mut config = Config::default();
        config.filter.particles = 20;
        config.filter.parallel = parallel;
        let mut mapper = TeamMapper::new(team(), spec(), config).unwrap();
        while !mapper.done() {
            mapper.step(chunk);
        }
        (0..3).map(|r| format!("{:?}", mapper.trajectory(r))).collect::<Vec<_>>()
    };
    let serial = run_with(false, 50);
    assert_eq!(run_with(true, 50), serial);
    assert_eq!(run_with(true, 7), serial);
    assert_eq!(run_with(true, 1000), serial);
}

#[test]
fn a_team_map_drawn_along_the_way_equals_one_drawn_at_the_end() {
    // The drawing kept between calls (continued, or started over when the best
    // particle changed lineage) must give what one drawing at the end gives.
    let mut config = Config::default();
    config.filter.particles = 20;
    config.grid.particle_free_m = 0.0;
    let mut along = TeamMapper::new(team(), spec(), config.clone()).unwrap();
    while !along.done() {
        along.step(40);
        along.draw_best_map();
    }
    let mut once = TeamMapper::new(team(), spec(), config).unwrap();
    while !once.done() {
        once.step(1000);
    }
    assert_eq!(along.draw_best_map().to_dense(), once.draw_best_map().to_dense());
    let (cells, ..) = once.draw_best_map().to_dense();
    assert!(cells.iter().filter(|&&l| l < 0.0).count() > 1000, "the drawn map has free space");
}

/// Largest position error of robot r's trajectory against the truth, each scan
/// judged by its place in the log (its stamp may lie).
fn worst_error_by_index(mapper: &TeamMapper, r: usize, name: &str) -> f64 {
    let traj = mapper.trajectory(r);
    assert!(!traj.is_empty(), "{name} has no trajectory");
    traj.iter()
        .map(|&(i, _, pose)| {
            let want = truth(name, i as f64 / RATE_HZ);
            (pose.x - want.x).hypot(pose.y - want.y)
        })
        .fold(0.0, f64::max)
}

/// Robot data whose stamps go as Intel's do: every 7th scan stamped 0.35 s before
/// the scan before it, and every 5th with the stamp of the one before it.
fn jittered(mut d: TeamRobotData) -> TeamRobotData {
    for k in 1..d.records.len() {
        let before = d.records[k - 1].stamp_secs;
        let r = &mut d.records[k];
        if k % 7 == 3 {
            r.stamp_secs = before - 0.35;
        } else if k % 5 == 1 {
            r.stamp_secs = before;
        }
        r.scan.stamp_secs = r.stamp_secs;
    }
    d
}

#[test]
fn stamps_that_go_back_or_repeat_keep_each_robots_own_order() {
    // A global sort by stamp would hand the filter b's scan k + 1 before scan k (the
    // Intel log as a team panicked so); each robot's scans must go in file order.
    let walls = corridor();
    let data = vec![
        robot_data("a", &walls, vec![seen("a", "b", 23.0), seen("a", "b", 25.0)]),
        jittered(robot_data("b", &walls, vec![seen("b", "c", 2.0)])),
        jittered(robot_data("c", &walls, vec![])),
    ];
    let backwards = data[1].records.windows(2).filter(|w| w[1].stamp_secs < w[0].stamp_secs).count();
    let repeated = data[1].records.windows(2).filter(|w| w[1].stamp_secs == w[0].stamp_secs).count();
    assert!(backwards > 10 && repeated > 10, "{backwards} backwards, {repeated} repeated");
    let n = (DURATION_S * RATE_HZ) as usize;
    for parallel in [false, true] {
        let mut config = Config::default();
        config.filter.particles = 20;
        config.filter.parallel = parallel;
        let mut mapper = TeamMapper::new(data.clone(), spec(), config).unwrap();
        while !mapper.done() {
            mapper.step(50);
        }
        for (r, name) in ["a", "b", "c"].iter().enumerate() {
            let traj = mapper.trajectory(r);
            assert_eq!(
                traj.iter().map(|x| x.0).collect::<Vec<_>>(),
                (0..n).collect::<Vec<_>>(),
                "{name}: every scan, in file order"
            );
            // The bound of the tests above, plus what a stamp 0.35 s off at 0.5 m/s
            // puts into a join (c joins at a scan nearest in stamp, not in time).
            let worst = worst_error_by_index(&mapper, r, name);
            assert!(worst < 0.35 + 0.5 * 0.35, "{name}: worst position error {worst:.3} m");
        }
        mapper.close_loops().unwrap();
        assert_eq!(mapper.trajectory(1).len(), n);
    }
}

#[test]
fn a_detection_of_a_robot_whose_log_starts_later() {
    // b's log starts at 10 s. a sees it at 4 s (b has no scan within [team]
    // join_time_s: reported, not used) and at 9.6 s (b joins at its first scan).
    let walls = corridor();
    let mut b = robot_data("b", &walls, vec![]);
    b.records.drain(..(10.0 * RATE_HZ) as usize);
    let mapper = run_pair(vec![robot_data("a", &walls, vec![seen("a", "b", 4.0), seen("a", "b", 9.6)]), b]);
    let e = mapper.encounters();
    assert_eq!(e[0].outcome, Outcome::Unused);
    assert!(e[0].note.as_deref().is_some_and(|n| n.contains("no scan within")), "{:?}", e[0].note);
    assert_eq!(e[1].outcome, Outcome::Joined);
    let b = &mapper.reports()[1];
    let n = ((DURATION_S - 10.0) * RATE_HZ) as usize;
    assert_eq!(b.in_map, Some((0, n - 1)));
    // b's first scan is its 10 s pose: judge it against the truth shifted so.
    let worst = mapper
        .trajectory(1)
        .iter()
        .map(|&(i, _, p)| {
            let want = truth("b", 10.0 + i as f64 / RATE_HZ);
            (p.x - want.x).hypot(p.y - want.y)
        })
        .fold(0.0, f64::max);
    assert!(worst < 0.35, "b: worst position error {worst:.3} m");
}

#[test]
fn the_team_back_end_ties_the_encounters_and_rejects_a_wrong_one() {
    // a's second sighting of b (25 s, both in the map) comes back 2 m off. The back
    // end's graph holds it as an encounter edge, but its kernel leaves it without
    // weight: the closed paths are those closed without it. (Here the robots' paths
    // barely overlap: c is tied to the others by one encounter and no match, and the
    // closed paths are only held to the filter tests' bound.)
    let walls = corridor();
    let mut wrong = seen("a", "b", 25.0);
    wrong.observed_in_observer = wrong.observed_in_observer * Pose2::new(2.0, 0.0, 0.0);
    let with = |second: RobotSeen| {
        vec![
            robot_data("a", &walls, vec![seen("a", "b", 23.0), second]),
            robot_data("b", &walls, vec![seen("b", "c", 2.0)]),
            robot_data("c", &walls, vec![]),
        ]
    };
    let closed = |data: Vec<TeamRobotData>| {
        let mut mapper = run(TeamMode::Virtual, data);
        let stats = mapper.close_loops().expect("[loops] is on by default");
        (mapper, stats)
    };
    let (right, right_stats) = closed(with(seen("a", "b", 25.0)));
    let (bad, bad_stats) = closed(with(wrong));
    for stats in [&right_stats, &bad_stats] {
        // a-b twice and b-c: every encounter between two robots in the map.
        assert_eq!(stats.encounter_edges, 3, "{stats:?}");
        assert!(stats.motion_edges > 20, "{stats:?}");
    }
    assert_eq!(right_stats.rejected_encounters, 0, "{right_stats:?}");
    assert_eq!(bad_stats.rejected_encounters, 1, "{bad_stats:?}");
    for (r, name) in ["a", "b", "c"].iter().enumerate() {
        let (good, worse) = (worst_error(&right, r, name), worst_error(&bad, r, name));
        assert!(good < 0.35, "{name}: worst position error {good:.3} m after closing");
        assert!(worse < good + 0.05, "{name}: the wrong detection bent the paths: {worse:.3} m against {good:.3} m");
    }
}

#[test]
fn a_loop_closing_taken_midway_is_carried_on_and_the_last_one_is_the_offline_runs() {
    // What `fleetslam node` does: a job taken while the filter runs, solved while it
    // goes on, applied later; then the one at the end.
    let mut config = Config::default();
    config.filter.particles = 20;
    let mut offline = TeamMapper::new(team(), spec(), config.clone()).unwrap();
    while !offline.done() {
        offline.step(1000);
    }
    offline.close_loops().unwrap();

    let mut online = TeamMapper::new(team(), spec(), config).unwrap();
    while online.reports()[2].in_map.is_none() {
        online.step(50);
    }
    let job = online.loop_job().expect("[loops] is on by default");
    let taken = job.updates();
    for _ in 0..4 {
        online.step(50);
    }
    let closed = job.run();
    assert!(closed.stats.motion_edges > 10 && closed.stats.encounter_edges >= 1, "{:?}", closed.stats);
    online.apply_loops(closed).unwrap();
    // The scans taken since the job are carried on from the closed ones.
    let now = online.loop_job().unwrap().updates();
    assert!(now > taken, "{now} updates, {taken} at the job");
    for (r, name) in ["a", "b", "c"].iter().enumerate() {
        let worst = worst_error(&online, r, name);
        assert!(worst < 0.35, "{name}: worst position error {worst:.3} m, midway");
        assert!(online.map_from_odom(r).is_some(), "{name}");
    }
    let (cells, ..) = online.best_map().to_dense();
    assert!(cells.iter().filter(|&&l| l < 0.0).count() > 1000, "the closed map has free space");
    // Another team's job is refused.
    let walls = corridor();
    let pair = run_pair(vec![robot_data("a", &walls, vec![seen("a", "b", 23.0)]), robot_data("b", &walls, vec![])]);
    assert!(online.apply_loops(pair.loop_job().unwrap().run()).is_err());

    while !online.done() {
        online.step(50);
    }
    online.close_loops().unwrap();
    for r in 0..3 {
        assert_eq!(online.trajectory(r), offline.trajectory(r), "robot {r}");
    }
    assert_eq!(online.best_map().to_dense(), offline.best_map().to_dense());
}
