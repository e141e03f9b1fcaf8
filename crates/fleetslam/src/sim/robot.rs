//! A simulated robot: unicycle drive, the behaviour that picks its commands
//! (frontier exploration or a scripted route), and its odometry errors.

use super::config::{ExplorationConfig, OdometryConfig, RobotConfig};
use super::nav::{Flow, Knowledge, NavGrid, Planner, FREE};
use crate::filter::rng::mix64;
use crate::geometry::{normalize_angle, Pose2};
use rand::Rng;
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

/// What the robot is doing for itself.
#[derive(Clone, Debug)]
pub enum Task {
    Explore(Knowledge),
    Route { waypoints: Vec<(f64, f64)>, next: usize },
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    /// Turning in place by this much more (the initial look around).
    Spin(f64),
    /// Following `path` to `goal`.
    Follow,
    /// Standing still until this step, then planning again.
    Wait(u64),
    /// Done (end of a route).
    Idle,
    /// Backing off slowly until this step (giving way to another robot).
    Back(u64),
}

/// The systematic odometry errors of one robot, drawn once.
#[derive(Clone, Copy, Debug)]
pub struct OdometryErrors {
    pub scale: f64,
    pub turn_scale: f64,
    pub turn_bias_rad_per_m: f64,
}

impl OdometryErrors {
    pub fn draw(c: &OdometryConfig, rng: &mut Pcg64Mcg) -> OdometryErrors {
        let sign = |rng: &mut Pcg64Mcg| if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        let uniform = |rng: &mut Pcg64Mcg, lo: f64, hi: f64| if hi > lo { rng.gen_range(lo..=hi) } else { lo };
        OdometryErrors {
            scale: sign(rng) * uniform(rng, c.scale_error_min, c.scale_error_max),
            turn_scale: sign(rng) * uniform(rng, 0.0, c.turn_scale_error_max),
            turn_bias_rad_per_m: sign(rng) * uniform(rng, 0.0, c.turn_bias_max_rad_per_m),
        }
    }
}

/// Where the other robots are and are heading, as one robot sees the team.
pub struct Team<'a> {
    pub positions: &'a [(f64, f64)],
    pub goals: &'a [Option<(f64, f64)>],
    pub me: usize,
}

/// Everything a robot needs to decide, shared by all robots.
pub struct Context<'a> {
    pub nav: &'a NavGrid,
    pub robot: &'a RobotConfig,
    pub exploration: &'a ExplorationConfig,
    pub step: u64,
    pub step_hz: f64,
    pub seed: u64,
}

pub struct Agent {
    pub name: String,
    /// The true pose (world frame) and the odometry pose (its own frame).
    pub pose: Pose2,
    pub odom: Pose2,
    /// Current true velocities and the odometry's measured ones.
    pub speed_mps: f64,
    pub turn_rps: f64,
    pub odom_speed_mps: f64,
    pub odom_turn_rps: f64,
    pub task: Task,
    pub errors: OdometryErrors,
    pub goal: Option<(f64, f64)>,
    mode: Mode,
    path: Vec<(f64, f64)>,
    path_index: usize,
    plans: u64,
    avoid_robots: bool,
    stuck_count: u32,
    anchor: ((f64, f64), u64),
    blacklist: Vec<(f64, f64)>,
    /// The goal is a wander goal (nothing left to explore), not a frontier.
    wander: bool,
    pub rng_motion: Pcg64Mcg,
    pub rng_odometry: Pcg64Mcg,
    pub rng_laser: Pcg64Mcg,
    pub rng_detector: Pcg64Mcg,
    /// Counters for the run's summary.
    pub blocked_steps: u64,
    /// The robot that blocked the last step, and since when it has blocked.
    pub blocked_by: Option<usize>,
    pub blocked_since: u64,
    pub distance_m: f64,
}

/// The robot is close enough to a goal (m).
const EXPLORE_GOAL_TOLERANCE_M: f64 = 0.3;
const ROUTE_GOAL_TOLERANCE_M: f64 = 0.1;
/// Giving way: after being blocked this long by a robot with a lower index, back
/// off at this speed.
const GIVE_WAY_AFTER_S: f64 = 1.5;
const BACK_OFF_SPEED_MPS: f64 = 0.2;
/// How far right of its path a robot aims when another one is close ahead.
const KEEP_RIGHT_M: f64 = 0.4;
/// A wander goal (when nothing is left to explore) is at least this far.
const WANDER_MIN_M: f64 = 4.0;

impl Agent {
    #[allow(clippy::too_many_arguments)]
    pub fn new(name: String, pose: Pose2, task: Task, errors: OdometryErrors, initial_spin: bool, rngs: [Pcg64Mcg; 4]) -> Agent {
        let [rng_motion, rng_odometry, rng_laser, rng_detector] = rngs;
        let mode = match (&task, initial_spin) {
            (Task::Explore(_), true) => Mode::Spin(2.0 * std::f64::consts::PI),
            _ => Mode::Wait(0),
        };
        Agent {
            name,
            pose,
            odom: Pose2::IDENTITY,
            speed_mps: 0.0,
            turn_rps: 0.0,
            odom_speed_mps: 0.0,
            odom_turn_rps: 0.0,
            task,
            errors,
            goal: None,
            mode,
            path: Vec::new(),
            path_index: 0,
            plans: 0,
            avoid_robots: false,
            stuck_count: 0,
            anchor: ((pose.x, pose.y), 0),
            blacklist: Vec::new(),
            wander: false,
            rng_motion,
            rng_odometry,
            rng_laser,
            rng_detector,
            blocked_steps: 0,
            blocked_by: None,
            blocked_since: 0,
            distance_m: 0.0,
        }
    }

    pub fn knowledge_mut(&mut self) -> Option<&mut Knowledge> {
        match &mut self.task {
            Task::Explore(k) => Some(k),
            Task::Route { .. } => None,
        }
    }

    /// The commanded (speed, turn rate) for the next step: plans when needed, then
    /// follows the path.
    pub fn command(&mut self, ctx: &Context, team: &Team, planner: &mut Planner, index: usize) -> (f64, f64) {
        let max_turn = ctx.robot.max_turn_rps;
        match self.mode {
            Mode::Idle => return (0.0, 0.0),
            Mode::Spin(left) => {
                let turn = max_turn.min(left * ctx.step_hz);
                let left = left - turn / ctx.step_hz;
                self.mode = if left <= 1e-9 { Mode::Wait(ctx.step) } else { Mode::Spin(left) };
                return (0.0, turn);
            }
            Mode::Wait(until) => {
                if ctx.step < until {
                    return (0.0, 0.0);
                }
                self.plan(ctx, team, planner, index);
                if self.mode != Mode::Follow {
                    return (0.0, 0.0);
                }
            }
            Mode::Back(until) => {
                if ctx.step < until {
                    return (-BACK_OFF_SPEED_MPS, 0.0);
                }
                self.avoid_robots = true;
                self.plan(ctx, team, planner, index);
                if self.mode != Mode::Follow {
                    return (0.0, 0.0);
                }
            }
            Mode::Follow => {}
        }
        let here = (self.pose.x, self.pose.y);
        let Some(goal) = self.goal else {
            self.mode = Mode::Wait(ctx.step);
            return (0.0, 0.0);
        };

        // Goal reached: the next waypoint, or a new frontier.
        let tolerance = if matches!(self.task, Task::Explore(_)) { EXPLORE_GOAL_TOLERANCE_M } else { ROUTE_GOAL_TOLERANCE_M };
        if dist(here, goal) < tolerance {
            if let Task::Route { next, .. } = &mut self.task {
                *next += 1;
            }
            self.plan(ctx, team, planner, index);
            return (0.0, 0.0);
        }
        // Every so often: is the goal still worth going to?
        let check_every = (ctx.exploration.goal_check_interval_s * ctx.step_hz).round().max(1.0) as u64;
        if ctx.step.checked_rem(check_every) == Some(0) {
            if let Task::Explore(k) = &self.task {
                let stale = !ctx.nav.index_of(goal.0, goal.1).is_some_and(|g| k.is_frontier(ctx.nav, g));
                if stale && !self.wandering() {
                    self.plan(ctx, team, planner, index);
                    return (0.0, 0.0);
                }
            }
        }
        // Blocked by a robot with a lower index for a while: give way (back off,
        // then plan around it); the lower index keeps going, which breaks the tie.
        if let Some(j) = self.blocked_by {
            if j < index && ctx.step >= self.blocked_since + (GIVE_WAY_AFTER_S * ctx.step_hz) as u64 {
                let t = self.rng_motion.gen_range(1.0..2.5);
                self.mode = Mode::Back(ctx.step + (t * ctx.step_hz) as u64);
                self.blocked_by = None;
                return (-BACK_OFF_SPEED_MPS, 0.0);
            }
        }
        // Stuck (blocked by a robot, or an unlucky corner): plan around the robots,
        // then give the goal up.
        let stuck_steps = (ctx.exploration.stuck_timeout_s * ctx.step_hz).round() as u64;
        if ctx.step >= self.anchor.1 + stuck_steps {
            if dist(here, self.anchor.0) < 0.2 {
                self.stuck_count += 1;
                self.avoid_robots = true;
                if self.stuck_count >= 2 {
                    if matches!(self.task, Task::Explore(_)) {
                        self.blacklist.push(goal);
                    }
                    let wait = self.rng_motion.gen_range(0.5..2.5);
                    self.mode = Mode::Wait(ctx.step + (wait * ctx.step_hz) as u64);
                    self.stuck_count = 0;
                    self.anchor = (here, ctx.step);
                    return (0.0, 0.0);
                }
                self.plan(ctx, team, planner, index);
                return (0.0, 0.0);
            }
            self.stuck_count = 0;
            self.avoid_robots = false;
            self.anchor = (here, ctx.step);
        }
        self.follow(ctx, team)
    }

    fn wandering(&self) -> bool {
        self.wander
    }

    /// Pure pursuit along the path: aim at the farthest path point within 1 m that
    /// can be driven to straight.
    fn follow(&mut self, ctx: &Context, team: &Team) -> (f64, f64) {
        let here = (self.pose.x, self.pose.y);
        let last = self.path.len().saturating_sub(1);
        while self.path_index < last && dist(here, self.path[self.path_index]) < 0.35 {
            self.path_index += 1;
        }
        let mut target = self.path[self.path_index.min(last)];
        for j in self.path_index..=(self.path_index + 15).min(last) {
            let p = self.path[j];
            if dist(here, p) <= 1.0 && ctx.nav.segment_free(here, p) {
                target = p;
            }
        }
        // Keep right of a robot close ahead, so two coming the other way pass.
        let (s, c) = self.pose.theta.sin_cos();
        let oncoming = team.positions.iter().enumerate().any(|(j, &p)| {
            let (dx, dy) = (p.0 - here.0, p.1 - here.1);
            let (ahead, side) = (dx * c + dy * s, -dx * s + dy * c);
            j != team.me && ahead > 0.0 && ahead < 2.0 && side.abs() < 0.8
        });
        if oncoming {
            let shifted = (target.0 + KEEP_RIGHT_M * s, target.1 - KEEP_RIGHT_M * c);
            if ctx.nav.segment_free(here, shifted) {
                target = shifted;
            }
        }
        let goal = self.path[last];
        let error = normalize_angle((target.1 - here.1).atan2(target.0 - here.0) - self.pose.theta);
        let turn = (2.0 * error).clamp(-ctx.robot.max_turn_rps, ctx.robot.max_turn_rps);
        let speed = if error.abs() > 0.7 {
            0.0
        } else {
            let slow_down = 0.6 * dist(here, goal) + 0.05;
            (ctx.robot.max_speed_mps * (1.0 - error.abs() / 0.7)).min(slow_down)
        };
        (speed, turn)
    }

    /// Chooses a goal and a path to it (or waits).
    fn plan(&mut self, ctx: &Context, team: &Team, planner: &mut Planner, index: usize) {
        self.plans += 1;
        self.path.clear();
        self.path_index = 0;
        self.goal = None;
        self.wander = false;
        self.anchor = ((self.pose.x, self.pose.y), ctx.step);
        let nav = ctx.nav;
        let Some(start) = nav.index_of(self.pose.x, self.pose.y) else {
            self.mode = Mode::Idle;
            return;
        };
        // Cells near another robot are closed while avoiding robots.
        let keep_off_m = 2.0 * ctx.robot.radius_m + ctx.robot.safety_margin_m + nav.resolution_m;
        let avoid = self.avoid_robots;
        let others: Vec<(f64, f64)> = team.positions.iter().enumerate().filter(|&(j, _)| j != team.me).map(|(_, &p)| p).collect();
        let near_robot = |i: usize| {
            let c = nav.centre(i);
            avoid && others.iter().any(|&p| dist(c, p) < keep_off_m)
        };
        let goal_cell = match &self.task {
            Task::Route { waypoints, next } => {
                let Some(&w) = waypoints.get(*next) else {
                    self.mode = Mode::Idle;
                    return;
                };
                let Some(g) = nav.index_of(w.0, w.1) else {
                    self.mode = Mode::Idle;
                    return;
                };
                let mut reached = false;
                planner.search(
                    nav,
                    start,
                    |i| nav.free[i] && !near_robot(i),
                    |i, _| {
                        if i == g {
                            reached = true;
                            Flow::Stop
                        } else {
                            Flow::Continue
                        }
                    },
                );
                reached.then_some((g, Some(w)))
            }
            Task::Explore(k) => {
                let e = ctx.exploration;
                let block_key = mix64(ctx.seed ^ mix64(index as u64 + 1) ^ mix64(self.plans / 4 + 0x51));
                let jitter = |c: (f64, f64)| {
                    let bx = c.0.floor() as i64 as u64;
                    let by = c.1.floor() as i64 as u64;
                    let h = mix64(block_key ^ bx.wrapping_mul(0x9E37_79B9) ^ by.wrapping_mul(0x85EB_CA6B).rotate_left(17));
                    (h >> 11) as f64 / (1u64 << 53) as f64 * e.goal_jitter_m
                };
                let spread = |c: (f64, f64)| {
                    let near_goal = team
                        .goals
                        .iter()
                        .enumerate()
                        .any(|(j, g)| j != team.me && g.is_some_and(|g| dist(c, g) < e.spread_radius_m));
                    if near_goal {
                        e.spread_penalty_m
                    } else {
                        0.0
                    }
                };
                let blacklist = &self.blacklist;
                let mut best: Option<(f64, usize)> = None;
                let mut reachable: Vec<(usize, f64)> = Vec::new();
                planner.search(
                    nav,
                    start,
                    |i| nav.free[i] && k.state(i) == FREE && !near_robot(i),
                    |i, cost_m| {
                        if best.is_some_and(|(b, _)| cost_m > b) {
                            return Flow::Stop;
                        }
                        reachable.push((i, cost_m));
                        if cost_m >= e.min_goal_distance_m && k.is_frontier(nav, i) {
                            let c = nav.centre(i);
                            if blacklist.iter().all(|&b| dist(b, c) > 1.0) {
                                let score = cost_m + jitter(c) + spread(c);
                                if !best.is_some_and(|(b, _)| score >= b) {
                                    best = Some((score, i));
                                }
                            }
                        }
                        Flow::Continue
                    },
                );
                match best {
                    Some((_, g)) => Some((g, None)),
                    None => {
                        // Nothing left to explore from here: wander to a random known place.
                        let far: Vec<usize> = reachable.iter().filter(|r| r.1 >= WANDER_MIN_M).map(|r| r.0).collect();
                        if far.is_empty() {
                            None
                        } else {
                            let g = far[self.rng_motion.gen_range(0..far.len())];
                            // Search again to set the parents for this goal.
                            planner.search(
                                nav,
                                start,
                                |i| nav.free[i] && k.state(i) == FREE && !near_robot(i),
                                |i, _| {
                                    if i == g {
                                        Flow::Stop
                                    } else {
                                        Flow::Continue
                                    }
                                },
                            );
                            self.wander = true;
                            Some((g, None))
                        }
                    }
                }
            }
        };
        match goal_cell {
            Some((g, exact)) => {
                self.path = planner.path_to(g).into_iter().map(|i| nav.centre(i)).collect();
                let goal = exact.unwrap_or_else(|| nav.centre(g));
                if let Some(last) = self.path.last_mut() {
                    *last = goal;
                }
                self.path[0] = (self.pose.x, self.pose.y);
                self.goal = Some(goal);
                self.mode = Mode::Follow;
            }
            None => {
                // No way now: wait a moment (others may move) and try again.
                let wait = self.rng_motion.gen_range(0.5..2.0);
                self.mode = Mode::Wait(ctx.step + (wait * ctx.step_hz).round() as u64);
                self.avoid_robots = false;
            }
        }
    }

    /// Draws the odometry's measurement of a true step (distance `d_m` forward,
    /// turn `dtheta_rad`) and integrates it.
    pub fn integrate_odometry(&mut self, c: &OdometryConfig, d_m: f64, dtheta_rad: f64, dt_s: f64) {
        let e = self.errors;
        let n = |rng: &mut Pcg64Mcg| -> f64 { rng.sample(StandardNormal) };
        let d = d_m * (1.0 + e.scale) + c.translation_noise_m_per_sqrt_m * d_m.abs().sqrt() * n(&mut self.rng_odometry);
        let rot_sigma = (c.rotation_noise_rad_per_sqrt_rad.powi(2) * dtheta_rad.abs()
            + c.rotation_noise_rad_per_sqrt_m.powi(2) * d_m.abs())
        .sqrt();
        let dth = dtheta_rad * (1.0 + e.turn_scale) + e.turn_bias_rad_per_m * d_m.abs() + rot_sigma * n(&mut self.rng_odometry);
        let mid = self.odom.theta + 0.5 * dth;
        self.odom = Pose2::new(self.odom.x + d * mid.cos(), self.odom.y + d * mid.sin(), self.odom.theta + dth);
        self.odom_speed_mps = d / dt_s;
        self.odom_turn_rps = dth / dt_s;
    }
}

#[inline]
pub fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}
