//! The multi-robot simulator: a floor plan, disc robots that explore it on their
//! own, noisy odometry, a laser that sees walls and the other robots, and a fiducial
//! detector; it writes a team dataset (one CARMEN log per robot, see the team formats).
//!
//! One step of the simulation (at `step_hz`, all robots on one clock):
//! 1. each robot picks a command (plan to a frontier or waypoint, follow the path),
//!    drives it unless that would overlap a wall or another robot, and its odometry
//!    measures the motion with its own errors;
//! 2. at the odometry rate, each robot logs `ODOM`;
//! 3. at the laser rate, each robot scans (ray casting against the grid and the other
//!    discs), logs `ROBOTLASER1`, adds the scan to its own knowledge grid, and logs a
//!    `ROBOTSEEN` for each robot its detector sees.
//!
//! Every random draw comes from a stream keyed by (seed, robot, use), and robots are
//! stepped in index order, so a seed gives the same logs byte for byte.

pub mod config;
pub mod nav;
pub mod output;
pub mod robot;
pub mod world;

pub use config::{SimConfig, SimConfigError};
pub use world::{World, WorldError};

use crate::filter::rng::stream;
use crate::geometry::Pose2;
use crate::io::lines::{self, BeamGeometry};
use nav::{default_starts, Knowledge, NavGrid, Planner};
use rand::Rng;
use rand_distr::StandardNormal;
use robot::{dist, Agent, Context, OdometryErrors, Task, Team};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Config(#[from] SimConfigError),
    #[error(transparent)]
    World(#[from] WorldError),
    #[error("{0}")]
    Setup(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// Lanes of each robot's random streams.
const LANE_MOTION: u64 = 1;
const LANE_ODOMETRY: u64 = 2;
const LANE_LASER: u64 = 3;
const LANE_DETECTOR: u64 = 4;
const LANE_ERRORS: u64 = 5;
const LANE_STARTS: u64 = 6;

/// Gap kept between two robots' discs (m).
const ROBOT_GAP_M: f64 = 0.02;

/// One ROBOTSEEN the simulation wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Encounter {
    pub stamp_secs: f64,
    pub observer: usize,
    pub observed: usize,
}

pub struct Simulation {
    config: SimConfig,
    world: World,
    nav: NavGrid,
    agents: Vec<Agent>,
    groups: Vec<Option<usize>>,
    planner: Planner,
    step: u64,
    last_step: u64,
    laser_every: u64,
    odometry_every: u64,
    beam_angles_rad: Vec<f64>,
    geometry: BeamGeometry,
    robot_from_laser: Pose2,
    last_seen_secs: Vec<f64>,
    encounters: Vec<Encounter>,
    /// Pending log text per robot, and the files it goes to (when opened).
    logs: Vec<String>,
    sinks: Vec<(PathBuf, BufWriter<File>)>,
    truth: Vec<Vec<(f64, Pose2)>>,
    ranges: Vec<f64>,
    hits: Vec<Hit>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Hit {
    Nothing,
    Wall,
    Robot,
}

impl Simulation {
    /// Sets up a run: the world (`None`: generated from the seed), the start poses
    /// (the config's, else the default placement), the robots. The resolved config
    /// (with the start poses) is `config()`.
    pub fn new(mut config: SimConfig, world: Option<World>) -> Result<Simulation, SimError> {
        config.validate("config")?;
        let seed = config.sim.seed;
        let world = match world {
            Some(w) => w,
            None => World::generate(seed, &config.world)?,
        };
        let r = &config.robot;
        let nav = NavGrid::new(&world, config.exploration.grid_resolution_m, r.radius_m, r.safety_margin_m);
        let n = config.sim.robots;
        config.robots.resize(n, config::RobotSpec::default());

        // Start poses: the config's where given, the default placement for the rest.
        if config.robots.iter().any(|s| s.start.is_none()) {
            let mut rng = stream(seed, 0, LANE_STARTS);
            let open_m = r.radius_m + r.safety_margin_m + 0.3;
            let starts = default_starts(&world, &nav, n, open_m, r.radius_m, &mut rng).map_err(SimError::Setup)?;
            for (spec, s) in config.robots.iter_mut().zip(starts) {
                if spec.start.is_none() {
                    spec.start = Some([round6(s.pose.x), round6(s.pose.y), round6(s.pose.theta)]);
                    spec.group = Some(s.group);
                }
            }
        }
        let mut agents = Vec::with_capacity(n);
        for (i, spec) in config.robots.iter().enumerate() {
            let [x, y, theta] = spec.start.unwrap_or([0.0; 3]);
            if !world.disc_is_free(x, y, r.radius_m) {
                return Err(SimError::Setup(format!("robot{i}'s start ({x}, {y}) overlaps a wall or lies outside the world")));
            }
            for (j, other) in agents.iter().enumerate() {
                let o: &Agent = other;
                if dist((x, y), (o.pose.x, o.pose.y)) < 2.0 * r.radius_m + ROBOT_GAP_M {
                    return Err(SimError::Setup(format!("robot{i} and robot{j} start overlapping")));
                }
            }
            let task = match &spec.route {
                Some(route) => {
                    for (k, w) in route.iter().enumerate() {
                        if !nav.index_of(w[0], w[1]).is_some_and(|c| nav.free[c]) {
                            return Err(SimError::Setup(format!(
                                "robot{i}'s route point {k} ({}, {}) is not free space for the robot",
                                w[0], w[1]
                            )));
                        }
                    }
                    Task::Route { waypoints: route.iter().map(|w| (w[0], w[1])).collect(), next: 0 }
                }
                None => Task::Explore(Knowledge::new(&nav)),
            };
            let lane = |l: u64| stream(seed, i as u64 + 1, l);
            let errors = OdometryErrors::draw(&config.odometry, &mut lane(LANE_ERRORS));
            agents.push(Agent::new(
                format!("robot{i}"),
                Pose2::new(x, y, theta),
                task,
                errors,
                config.exploration.initial_spin,
                [lane(LANE_MOTION), lane(LANE_ODOMETRY), lane(LANE_LASER), lane(LANE_DETECTOR)],
            ));
        }

        let l = &config.laser;
        let fov = l.field_of_view_deg.to_radians();
        let full_circle = (fov - 2.0 * std::f64::consts::PI).abs() < 1e-9;
        let increment = if l.beams < 2 {
            0.0
        } else if full_circle {
            fov / l.beams as f64
        } else {
            fov / (l.beams - 1) as f64
        };
        let start = if l.beams < 2 { 0.0 } else { -0.5 * fov };
        let beam_angles_rad = (0..l.beams).map(|b| start + b as f64 * increment).collect();
        let geometry = BeamGeometry {
            start_angle_rad: start,
            field_of_view_rad: fov,
            resolution_rad: if l.beams < 2 { 1.0 } else { increment },
            max_range_m: l.max_range_m,
        };
        let robot_from_laser = Pose2::new(l.mount[0], l.mount[1], l.mount[2]);
        let step_hz = config.sim.step_hz;
        let laser_every = (step_hz / l.rate_hz).round() as u64;
        let odometry_every = (step_hz / config.sim.odometry_hz).round() as u64;
        let last_step = (config.sim.duration_s * step_hz).round() as u64;
        let groups = config.robots.iter().map(|s| s.group).collect();
        let mut logs = vec![String::new(); n];
        for (i, log) in logs.iter_mut().enumerate() {
            log.push_str(&format!(
                "# fleetslam simulator: robot{i} of {n}, seed {seed}, world {} ({} x {} cells of {} m)\n",
                config.world.source,
                world.width(),
                world.height(),
                world.resolution_m()
            ));
        }
        Ok(Simulation {
            groups,
            world,
            nav,
            agents,
            planner: Planner::default(),
            step: 0,
            last_step,
            laser_every,
            odometry_every,
            beam_angles_rad,
            geometry,
            robot_from_laser,
            last_seen_secs: vec![f64::NEG_INFINITY; n * n],
            encounters: Vec::new(),
            logs,
            sinks: Vec::new(),
            truth: vec![Vec::new(); n],
            ranges: Vec::new(),
            hits: Vec::new(),
            config,
        })
    }

    /// The resolved config, with the start poses used.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    pub fn world(&self) -> &World {
        &self.world
    }
    pub fn names(&self) -> Vec<String> {
        self.agents.iter().map(|a| a.name.clone()).collect()
    }
    /// The start site of each robot under the default placement (pairs share one).
    pub fn groups(&self) -> &[Option<usize>] {
        &self.groups
    }
    pub fn total_steps(&self) -> u64 {
        self.last_step + 1
    }
    pub fn steps_done(&self) -> u64 {
        self.step
    }
    pub fn done(&self) -> bool {
        self.step > self.last_step
    }
    pub fn step_hz(&self) -> f64 {
        self.config.sim.step_hz
    }
    /// True poses (world frame) at each robot's scans, with their stamps.
    pub fn truth(&self, robot: usize) -> &[(f64, Pose2)] {
        &self.truth[robot]
    }
    pub fn true_poses(&self) -> Vec<Pose2> {
        self.agents.iter().map(|a| a.pose).collect()
    }
    pub fn encounters(&self) -> &[Encounter] {
        &self.encounters
    }
    /// Distance driven and steps spent blocked, per robot.
    pub fn robot_stats(&self) -> Vec<(f64, u64)> {
        self.agents.iter().map(|a| (a.distance_m, a.blocked_steps)).collect()
    }

    /// The team's `team.toml` text.
    pub fn team_toml(&self) -> String {
        let initial: Vec<Pose2> =
            self.config.robots.iter().map(|s| s.start.map_or(Pose2::IDENTITY, |[x, y, t]| Pose2::new(x, y, t))).collect();
        output::team_toml(&self.names(), self.config.robot.radius_m, &self.config.detector, &initial)
    }

    /// The truth map as occupancy probabilities (row 0 lowest y; NaN where no robot
    /// can see), with the grid's resolution and origin.
    pub fn truth_map(&self) -> (Vec<f32>, usize, usize, f64, (f64, f64)) {
        let seeds: Vec<(f64, f64)> = self.config.robots.iter().filter_map(|s| s.start.map(|p| (p[0], p[1]))).collect();
        let w = &self.world;
        (w.truth_probability(&seeds), w.width(), w.height(), w.resolution_m(), w.origin_m())
    }

    /// Sends the logs to `DIR/<robot>.clf` from now on (what was logged so far first).
    pub fn open_logs(&mut self, dir: &Path) -> Result<(), SimError> {
        std::fs::create_dir_all(dir).map_err(|source| SimError::Io { path: dir.to_path_buf(), source })?;
        self.sinks.clear();
        for a in &self.agents {
            let path = dir.join(format!("{}.clf", a.name));
            let f = File::create(&path).map_err(|source| SimError::Io { path: path.clone(), source })?;
            self.sinks.push((path, BufWriter::with_capacity(1 << 20, f)));
        }
        self.flush_pending()
    }

    /// Takes the log text not yet sent to files (all of it, when no files are open).
    pub fn take_log(&mut self, robot: usize) -> String {
        std::mem::take(&mut self.logs[robot])
    }

    /// Writes what the logs hold to the files and flushes them.
    pub fn finish(&mut self) -> Result<(), SimError> {
        self.flush_pending()?;
        for (path, w) in &mut self.sinks {
            w.flush().map_err(|source| SimError::Io { path: path.clone(), source })?;
        }
        Ok(())
    }

    fn flush_pending(&mut self) -> Result<(), SimError> {
        for ((path, w), log) in self.sinks.iter_mut().zip(&mut self.logs) {
            w.write_all(log.as_bytes()).map_err(|source| SimError::Io { path: path.clone(), source })?;
            log.clear();
        }
        Ok(())
    }

    /// Runs up to `max_steps` more steps; returns how many ran.
    pub fn run(&mut self, max_steps: u64) -> Result<u64, SimError> {
        let mut ran = 0;
        while ran < max_steps && !self.done() {
            self.advance();
            ran += 1;
        }
        self.flush_pending()?;
        Ok(ran)
    }

    /// One step: move, then log odometry, scans and detections due now.
    fn advance(&mut self) {
        let k = self.step;
        if k > 0 {
            for i in 0..self.agents.len() {
                self.move_robot(i);
            }
        }
        let stamp = k as f64 / self.config.sim.step_hz;
        let host = &self.config.sim.host;
        if k.checked_rem(self.odometry_every) == Some(0) {
            for (a, log) in self.agents.iter().zip(&mut self.logs) {
                lines::odom_line(log, &a.odom, a.odom_speed_mps, a.odom_turn_rps, stamp, host);
            }
        }
        if k.checked_rem(self.laser_every) == Some(0) {
            for i in 0..self.agents.len() {
                self.scan(i, stamp);
            }
            for i in 0..self.agents.len() {
                self.detect(i, stamp);
            }
        }
        self.step += 1;
    }

    fn move_robot(&mut self, i: usize) {
        let c = &self.config;
        let dt = 1.0 / c.sim.step_hz;
        let positions: Vec<(f64, f64)> = self.agents.iter().map(|a| (a.pose.x, a.pose.y)).collect();
        let goals: Vec<Option<(f64, f64)>> = self.agents.iter().map(|a| a.goal).collect();
        let ctx = Context {
            nav: &self.nav,
            robot: &c.robot,
            exploration: &c.exploration,
            step: self.step,
            step_hz: c.sim.step_hz,
            seed: c.sim.seed,
        };
        let team = Team { positions: &positions, goals: &goals, me: i };
        let a = &mut self.agents[i];
        let (speed_cmd, turn_cmd) = a.command(&ctx, &team, &mut self.planner, i);

        // The drive's limits.
        let r = &c.robot;
        let speed = speed_cmd
            .clamp(a.speed_mps - r.max_accel_mps2 * dt, a.speed_mps + r.max_accel_mps2 * dt)
            .clamp(-0.5 * r.max_speed_mps, r.max_speed_mps);
        let turn = turn_cmd
            .clamp(a.turn_rps - r.max_turn_accel_rps2 * dt, a.turn_rps + r.max_turn_accel_rps2 * dt)
            .clamp(-r.max_turn_rps, r.max_turn_rps);

        // True motion (unicycle, midpoint heading); a step into a wall or a robot
        // only turns.
        let dtheta = turn * dt;
        let mid = a.pose.theta + 0.5 * dtheta;
        let (nx, ny) = (a.pose.x + speed * dt * mid.cos(), a.pose.y + speed * dt * mid.sin());
        let min_gap = 2.0 * r.radius_m + ROBOT_GAP_M;
        let here = (a.pose.x, a.pose.y);
        let blocker = positions
            .iter()
            .enumerate()
            .position(|(j, &p)| j != i && dist((nx, ny), p) < min_gap && dist((nx, ny), p) <= dist(here, p));
        let moved = speed != 0.0 && blocker.is_none() && self.world.disc_is_free(nx, ny, r.radius_m);
        let d = if moved { speed * dt } else { 0.0 };
        if speed != 0.0 && !moved {
            a.blocked_steps += 1;
        }
        match blocker {
            Some(j) if speed != 0.0 => {
                if a.blocked_by != Some(j) {
                    a.blocked_since = self.step;
                }
                a.blocked_by = Some(j);
            }
            _ => a.blocked_by = None,
        }
        a.pose =
            if moved { Pose2::new(nx, ny, a.pose.theta + dtheta) } else { Pose2::new(a.pose.x, a.pose.y, a.pose.theta + dtheta) };
        a.speed_mps = if moved { speed } else { 0.0 };
        a.turn_rps = turn;
        a.distance_m += d.abs();
        a.integrate_odometry(&c.odometry, d, dtheta, dt);
    }

    /// One scan of robot i: cast, log, learn.
    fn scan(&mut self, i: usize, stamp: f64) {
        let c = &self.config;
        let l = &c.laser;
        let a = &self.agents[i];
        let world_from_laser = a.pose * self.robot_from_laser;
        let radius = c.robot.radius_m;
        let others: Vec<(f64, f64)> =
            self.agents.iter().enumerate().filter(|&(j, _)| j != i).map(|(_, o)| (o.pose.x, o.pose.y)).collect();
        self.ranges.clear();
        self.hits.clear();
        for &b in &self.beam_angles_rad {
            let angle = world_from_laser.theta + b;
            let (dy, dx) = angle.sin_cos();
            // The nearest other robot's disc along the beam, then the walls up to it.
            let mut range = l.max_range_m;
            let mut hit = Hit::Nothing;
            for &(ox, oy) in &others {
                if let Some(t) = ray_circle((world_from_laser.x, world_from_laser.y), (dx, dy), (ox, oy), radius) {
                    if t < range {
                        range = t;
                        hit = Hit::Robot;
                    }
                }
            }
            if let Some(t) = self.world.cast(world_from_laser.x, world_from_laser.y, angle, range) {
                if t < range || hit == Hit::Nothing {
                    range = t;
                    hit = Hit::Wall;
                }
            }
            self.ranges.push(range);
            self.hits.push(hit);
        }
        let a = &mut self.agents[i];
        // What the robot learns uses the beams' true ranges at its true pose.
        if let Some(k) = a.knowledge_mut() {
            let from = (world_from_laser.x, world_from_laser.y);
            for ((&b, &range), &hit) in self.beam_angles_rad.iter().zip(&self.ranges).zip(&self.hits) {
                if hit != Hit::Robot {
                    k.add_beam(
                        &self.nav,
                        from,
                        world_from_laser.theta + b,
                        range,
                        hit == Hit::Wall,
                        c.exploration.sensing_range_m,
                    );
                }
            }
        }
        // The measurement: noise, dropouts, no return as max range.
        for (range, &hit) in self.ranges.iter_mut().zip(&self.hits) {
            let dropout = l.dropout_rate > 0.0 && a.rng_laser.gen_bool(l.dropout_rate);
            let noise: f64 = a.rng_laser.sample(StandardNormal);
            *range = if hit == Hit::Nothing || dropout {
                l.max_range_m
            } else {
                (*range + l.range_sigma_m * noise).clamp(0.0, l.max_range_m)
            };
        }
        let odom_from_laser = a.odom * self.robot_from_laser;
        lines::robotlaser_line(
            &mut self.logs[i],
            &self.geometry,
            &self.ranges,
            &odom_from_laser,
            &a.odom,
            a.odom_speed_mps,
            a.odom_turn_rps,
            stamp,
            &c.sim.host,
        );
        self.truth[i].push((stamp, a.pose));
    }

    /// Robot i's detector: every robot within range and in line of sight, at most
    /// once per `min_interval_s` per pair.
    fn detect(&mut self, i: usize, stamp: f64) {
        let c = &self.config.detector;
        let n = self.agents.len();
        for j in 0..n {
            if j == i {
                continue;
            }
            let (p, q) = (self.agents[i].pose, self.agents[j].pose);
            if dist((p.x, p.y), (q.x, q.y)) > c.range_m || stamp - self.last_seen_secs[i * n + j] < c.min_interval_s - 1e-9 {
                continue;
            }
            if !self.world.line_of_sight((p.x, p.y), (q.x, q.y)) {
                continue;
            }
            self.last_seen_secs[i * n + j] = stamp;
            let rel = p.between(&q);
            let rng = &mut self.agents[i].rng_detector;
            let mut n3 = || -> f64 { rng.sample(StandardNormal) };
            let seen = Pose2::new(rel.x + c.sigma_xy_m * n3(), rel.y + c.sigma_xy_m * n3(), rel.theta + c.sigma_theta_rad * n3());
            let name = self.agents[j].name.clone();
            lines::robotseen_line(&mut self.logs[i], &name, &seen, stamp, &self.config.sim.host);
            self.encounters.push(Encounter { stamp_secs: stamp, observer: i, observed: j });
        }
    }
}

/// Distance along a ray (unit direction) to a circle, if it hits it ahead.
fn ray_circle(origin: (f64, f64), dir: (f64, f64), centre: (f64, f64), radius: f64) -> Option<f64> {
    let (mx, my) = (origin.0 - centre.0, origin.1 - centre.1);
    let b = mx * dir.0 + my * dir.1;
    let c = mx * mx + my * my - radius * radius;
    if c > 0.0 && b > 0.0 {
        return None;
    }
    let disc = b * b - c;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    Some(t.max(0.0))
}

fn round6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

#[cfg(test)]
mod tests;
