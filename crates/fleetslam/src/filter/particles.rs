//! Particles and one filter update (the paper's `update_filter`, eq. 2 and 4).
//!
//! Each particle holds one pose per robot instance and one occupancy grid shared by
//! all of them. A single robot is the case of one instance; the team filter adds
//! causal and acausal instances as robots join.

use crate::config::{Config, GridConfig, RefineConfig};
use crate::filter::ancestry::PathNode;
use crate::filter::resample::{effective_sample_size, normalized_weights, systematic};
use crate::filter::rng::{stream, RESAMPLE_LANE};
use crate::geometry::Pose2;
use crate::grid::{GridMemory, TiledGrid};
use crate::models::{integrate_scan_within, refine_pose, MotionModel, PreparedScan, Prior, SensorModel};
use rayon::prelude::*;
use std::sync::Arc;

/// One robot instance inside one particle: its pose and the path that led there.
#[derive(Clone, Debug)]
pub struct RobotInstance {
    pub pose: Pose2,
    pub path: Option<Arc<PathNode>>,
}

#[derive(Clone, Debug)]
pub struct Particle {
    pub instances: Vec<RobotInstance>,
    pub map: TiledGrid,
    pub log_weight: f64,
}

/// A particle sees a teammate in a scan when at least this many end points lie on
/// it where its map has none (`ParticleFilter::sighting_weight`). A robot of 0.2 m
/// radius 4 m away spans about 6 beams of a scan at 1 degree.
const MIN_SIGHTED_POINTS: usize = 5;

/// From this many particles on, a resampling copies and drops particles in parallel
/// (with `[filter] parallel`). Measured: a 500-particle team 17% faster; Intel at 30
/// particles 3% slower, so small filters stay serial.
const PARALLEL_RESAMPLING_MIN: usize = 100;

/// How an instance moved since its last update.
#[derive(Clone, Copy, Debug)]
pub enum Motion {
    /// No motion model step (the first record of an instance).
    Stay,
    /// A causal instance: A applied to this odometry increment.
    Forward(Pose2),
    /// An acausal instance driving back in time: Ā applied to the increment that led
    /// *to* its current record.
    Reverse(Pose2),
}

#[derive(Clone, Debug, Default)]
pub struct FilterStats {
    pub updates: u64,
    pub resamples: u64,
    pub last_effective_sample_size: f64,
    /// Updates whose particles climbed (`[refine]`).
    pub refined_updates: u64,
}

pub struct ParticleFilter {
    pub particles: Vec<Particle>,
    motion: MotionModel,
    sensor: SensorModel,
    grid: GridConfig,
    refine: RefineConfig,
    seed: u64,
    step: u64,
    resample_threshold: f64,
    parallel: bool,
    pub stats: FilterStats,
}

impl ParticleFilter {
    /// A filter of `config.filter.particles` particles with empty maps and no robot
    /// instances yet.
    pub fn new(config: &Config) -> Self {
        let empty = Particle {
            instances: Vec::new(),
            map: TiledGrid::with_threshold(config.grid.resolution_m, config.grid.occupied_threshold_log_odds),
            log_weight: 0.0,
        };
        ParticleFilter {
            particles: vec![empty; config.filter.particles],
            motion: MotionModel::new(config.motion.clone()),
            sensor: SensorModel::new(&config.sensor, &config.grid),
            grid: config.grid.clone(),
            refine: config.refine.clone(),
            seed: config.filter.seed,
            step: 0,
            resample_threshold: config.filter.resample_threshold,
            parallel: config.filter.parallel,
            stats: FilterStats::default(),
        }
    }

    /// Adds a robot instance to every particle, at a pose computed per particle from
    /// its index and contents (eq. 6 and 8: the observer's pose in that particle
    /// composed with the measured relative pose). Returns the instance's index.
    pub fn add_instance(&mut self, pose_in: impl Fn(usize, &Particle) -> Pose2) -> usize {
        for (i, p) in self.particles.iter_mut().enumerate() {
            let pose = pose_in(i, p);
            p.instances.push(RobotInstance { pose, path: None });
        }
        self.particles.first().map(|p| p.instances.len() - 1).unwrap_or(0)
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Number of updates so far (keys the random streams).
    pub fn step(&self) -> u64 {
        self.step
    }

    /// One update of one instance with one record: predict with the action model,
    /// weigh with the sensor model, add the scan to the map, extend the instance's
    /// path with `tag`, and resample if the effective sample size is low.
    pub fn update(&mut self, instance: usize, motion: Motion, scan: &PreparedScan, tag: u32) {
        self.update_among(instance, motion, scan, tag, &Teammates::NONE)
    }

    /// `update`, with the beams that strike a teammate dropped before S and M: the
    /// end points within `teammates.radius_m` of another instance's pose in the same
    /// particle (paper, section III-B: observations induced by other robots are
    /// excluded).
    pub fn update_among(&mut self, instance: usize, motion: Motion, scan: &PreparedScan, tag: u32, teammates: &Teammates) {
        let step = self.step;
        self.step += 1;
        self.stats.updates += 1;
        let (seed, motion_model, sensor, refine) = (self.seed, &self.motion, &self.sensor, &self.refine);

        // The action model's spread for this update, the refinement's prior (the same
        // for every particle).
        let increment = match motion {
            Motion::Stay => Pose2::IDENTITY,
            Motion::Forward(u) | Motion::Reverse(u) => u,
        };
        let (translation_std_m, rotation_std_rad) = motion_model.noise_std(&increment);
        let prior = Prior { translation_std_m, rotation_std_rad };

        // Acausal instances climb only with `[refine] acausal`: see `RefineConfig::acausal`.
        let climbs = refine.enabled && (refine.acausal || !matches!(motion, Motion::Reverse(_)));
        let no_climb = RefineConfig { enabled: false, ..refine.clone() };
        let refine = if climbs { refine } else { &no_climb };
        if climbs {
            self.stats.refined_updates += 1;
        }
        // The paper's update in order: A, S, M, the path. With end points only, M is
        // cheap and comes in the same pass as S, while the particle's tiles are still
        // in cache (the resampling afterwards copies the updated maps and paths: each
        // child gets what updating it after the copy would give). With whole beams M
        // is most of the update, so it waits for the resampling's draw and goes only
        // to the particles drawn, once each: the same maps, without the work on those
        // the resampling drops.
        let grid = &self.grid;
        let m_after_resampling = grid.particle_free_m.is_infinite();
        let pending: Vec<Option<(Pose2, Option<PreparedScan>)>> = map_particles(&mut self.particles, self.parallel, |i, p| {
            let before = p.instances.get(instance)?.pose;
            let mut rng = stream(seed, step, i as u64);
            // A (a causal instance) or Ā (an acausal one, back in time): the drawn pose.
            let drawn = match motion {
                Motion::Stay => before,
                Motion::Forward(u) => motion_model.sample_forward(&before, &u, &mut rng),
                Motion::Reverse(u) => motion_model.sample_reverse(&before, &u, &mut rng),
            };
            // The teammate mask: beams ending on another instance of this particle dropped.
            let masked = teammates.mask(&p.instances, instance, &drawn, scan);
            // The optional climb (`[refine]`), then S against the particle's own map: the weight.
            let (pose, log_likelihood) = refine_pose(refine, sensor, &p.map, drawn, masked.as_ref().unwrap_or(scan), prior);
            p.log_weight += log_likelihood;
            // M's scan, masked anew if the climb moved the pose; M itself now or later.
            let masked = if pose == drawn { masked } else { teammates.mask(&p.instances, instance, &pose, scan) };
            if !m_after_resampling {
                integrate_scan_within(&mut p.map, grid, &pose, masked.as_ref().unwrap_or(scan), grid.particle_free_m);
            }
            // The path: the instance's pose and a node on its ancestry chain.
            let robot = p.instances.get_mut(instance)?;
            robot.pose = pose;
            robot.path = Some(PathNode::push(robot.path.take(), tag, pose));
            m_after_resampling.then_some((pose, masked))
        });

        // The resampling's draw, when the weights have degenerated (effective sample
        // size low); M for the particles it keeps; then the copies.
        let parents = self.resampling_parents(step);
        if m_after_resampling {
            let mut kept = vec![parents.is_none(); self.particles.len()];
            for &k in parents.iter().flatten() {
                kept[k] = true;
            }
            let grid = &self.grid;
            map_particles(&mut self.particles, self.parallel, |i, p| {
                if let (true, Some((pose, masked))) = (kept[i], &pending[i]) {
                    integrate_scan_within(&mut p.map, grid, pose, masked.as_ref().unwrap_or(scan), grid.particle_free_m);
                }
            });
        }
        if let Some(parents) = parents {
            self.resample_from(&parents);
        }
    }

    /// The weight of the particles that see a teammate in `scan`, taken from
    /// `instance`'s current pose moved on by `increment`, in [0, 1]: at least
    /// `MIN_SIGHTED_POINTS` of its end points lie on one of `teammates` (within its
    /// disc) where the particle's map cannot explain them (`SensorModel::unexplained`:
    /// seen space, no wall near). A teammate's disc that only holds walls the map has
    /// is no sighting: with robots cut from one log, another robot may stand where
    /// this one sees only walls.
    pub fn sighting_weight(&self, instance: usize, teammates: &Teammates, scan: &PreparedScan, increment: &Pose2) -> f64 {
        if teammates.instances.is_empty() {
            return 0.0;
        }
        let sees = |p: &Particle| {
            let Some(me) = p.instances.get(instance) else { return false };
            let pose = me.pose * *increment;
            let discs = teammates.discs(&p.instances, instance, &pose, scan);
            if discs.is_empty() {
                return false;
            }
            let to_world = pose.transform();
            let on_teammate = |&&(x, y): &&(f64, f64)| in_any(&discs, x, y);
            let unexplained = |&(x, y): &(f64, f64)| {
                let (wx, wy) = to_world.apply(x, y);
                self.sensor.unexplained(&p.map, wx, wy)
            };
            scan.hits_in_robot.iter().filter(on_teammate).copied().filter(unexplained).nth(MIN_SIGHTED_POINTS - 1).is_some()
        };
        let log_weights: Vec<f64> = self.particles.iter().map(|p| p.log_weight).collect();
        self.particles.iter().zip(normalized_weights(&log_weights)).filter(|(p, _)| sees(p)).map(|(_, w)| w).sum()
    }

    /// Adds `log_likelihood(particle)` to every particle's log weight (a measurement
    /// that is not a scan, such as a later encounter between two robots in the map),
    /// then resamples if the weights have degenerated.
    pub fn weigh(&mut self, log_likelihood: impl Fn(&Particle) -> f64) {
        let step = self.step;
        self.step += 1;
        for p in &mut self.particles {
            p.log_weight += log_likelihood(p);
        }
        self.resample_if_degenerate(step);
    }

    /// Resamples (systematic) when the effective sample size is below the threshold,
    /// else normalises the weights.
    fn resample_if_degenerate(&mut self, step: u64) {
        if let Some(parents) = self.resampling_parents(step) {
            self.resample_from(&parents);
        }
    }

    /// The resampling's draw (systematic: each new particle's parent) when the
    /// effective sample size is below the threshold; else None, the weights normalised.
    fn resampling_parents(&mut self, step: u64) -> Option<Vec<usize>> {
        let log_weights: Vec<f64> = self.particles.iter().map(|p| p.log_weight).collect();
        let weights = normalized_weights(&log_weights);
        let ess = effective_sample_size(&weights);
        self.stats.last_effective_sample_size = ess;
        if ess < self.resample_threshold * self.particles.len() as f64 {
            return Some(systematic(&weights, &mut stream(self.seed, step, RESAMPLE_LANE)));
        }
        for (p, w) in self.particles.iter_mut().zip(&weights) {
            p.log_weight = w.ln();
        }
        None
    }

    /// The particles replaced by copies of `parents`, weights reset.
    fn resample_from(&mut self, parents: &[usize]) {
        // A parent's last child takes the parent itself; the others get copies
        // (which share its tiles and path).
        let mut children_left = vec![0usize; self.particles.len()];
        for &k in parents {
            children_left[k] += 1;
        }
        let takes: Vec<bool> = parents
            .iter()
            .map(|&k| {
                children_left[k] -= 1;
                children_left[k] == 0
            })
            .collect();
        let mut old: Vec<Option<Particle>> = std::mem::take(&mut self.particles).into_iter().map(Some).collect();
        // The copies first (in parallel: each is a slot table and its tile counts),
        // then the takes; the unchosen particles are dropped in parallel too.
        let parallel = self.parallel && old.len() >= PARALLEL_RESAMPLING_MIN;
        let copy = |(&k, &take): (&usize, &bool)| if take { None } else { old[k].clone() };
        let mut copies: Vec<Option<Particle>> = if parallel {
            parents.par_iter().zip(&takes).map(copy).collect()
        } else {
            parents.iter().zip(&takes).map(copy).collect()
        };
        self.particles = parents
            .iter()
            .zip(&takes)
            .zip(copies.iter_mut())
            .filter_map(|((&k, &take), copy)| if take { old[k].take() } else { copy.take() })
            .map(|c| Particle { log_weight: 0.0, ..c })
            .collect();
        if parallel {
            old.into_par_iter().for_each(drop);
        }
        self.stats.resamples += 1;
    }

    /// Index of the particle with the highest weight (the first, on ties).
    pub fn best_index(&self) -> usize {
        let mut best = 0;
        for (i, p) in self.particles.iter().enumerate() {
            if p.log_weight > self.particles[best].log_weight {
                best = i;
            }
        }
        best
    }

    pub fn best(&self) -> &Particle {
        &self.particles[self.best_index()]
    }

    /// Drops every particle but the best, and its grid with them: for a run that is
    /// over, whose outputs need only the best particle (its map and paths). Stepped
    /// again, the filter would go on with that one particle.
    pub fn keep_best(&mut self) {
        let best = self.best_index();
        self.particles.swap(0, best);
        self.particles.truncate(1);
    }

    pub fn grid_memory(&self) -> GridMemory {
        TiledGrid::memory(self.particles.iter().map(|p| &p.map))
    }
}

/// The other robot instances whose beams-on-teammates mask applies to an update.
#[derive(Clone, Debug, Default)]
pub struct Teammates {
    /// Instance indices (never the updated one).
    pub instances: Vec<usize>,
    /// End points this close to a teammate's centre are dropped (its radius plus a
    /// margin).
    pub radius_m: f64,
}

impl Teammates {
    pub const NONE: Teammates = Teammates { instances: Vec::new(), radius_m: 0.0 };

    /// The teammates within reach of the scan, as discs in the robot's frame.
    fn discs(
        &self,
        instances: &[RobotInstance],
        updated: usize,
        world_from_robot: &Pose2,
        scan: &PreparedScan,
    ) -> Vec<(f64, f64, f64)> {
        let poses = self.instances.iter().filter(|&&j| j != updated).filter_map(|&j| instances.get(j)).map(|i| i.pose);
        discs_within_reach(poses, self.radius_m, world_from_robot, scan)
    }

    /// The scan without the end points near a teammate, or None when no teammate is
    /// near enough to matter (the common case: no copy is made).
    fn mask(
        &self,
        instances: &[RobotInstance],
        updated: usize,
        world_from_robot: &Pose2,
        scan: &PreparedScan,
    ) -> Option<PreparedScan> {
        let discs = self.discs(instances, updated, world_from_robot, scan);
        without_struck(&discs, scan)
    }
}

/// The scan taken at `world_from_robot` without the end points within `radius_m` of
/// any of `others` (world poses), or None when none is within reach (no copy made).
pub fn mask_near(
    others: impl Iterator<Item = Pose2>,
    radius_m: f64,
    world_from_robot: &Pose2,
    scan: &PreparedScan,
) -> Option<PreparedScan> {
    without_struck(&discs_within_reach(others, radius_m, world_from_robot, scan), scan)
}

/// `others` (world poses) within the scan's reach, as discs of `radius_m` in the
/// frame of the robot at `world_from_robot`.
fn discs_within_reach(
    others: impl Iterator<Item = Pose2>,
    radius_m: f64,
    world_from_robot: &Pose2,
    scan: &PreparedScan,
) -> Vec<(f64, f64, f64)> {
    let robot_from_world = world_from_robot.inverse().transform();
    others
        .map(|other| robot_from_world.apply(other.x, other.y))
        .filter(|&(x, y)| x.hypot(y) <= scan.reach_m + radius_m)
        .map(|(x, y)| (x, y, radius_m))
        .collect()
}

fn in_any(discs: &[(f64, f64, f64)], x: f64, y: f64) -> bool {
    discs.iter().any(|&(cx, cy, r)| (x - cx).powi(2) + (y - cy).powi(2) <= r * r)
}

/// The scan without the end points in the discs, or None when none is struck.
fn without_struck(discs: &[(f64, f64, f64)], scan: &PreparedScan) -> Option<PreparedScan> {
    // Copy the scan only when a teammate is struck: a teammate within reach is
    // common, one in the way of an end point is not (the scored points are a subset
    // of the hits).
    let struck = !discs.is_empty() && scan.hits_in_robot.iter().any(|&(x, y)| in_any(discs, x, y));
    struck.then(|| scan.without_points_near(discs))
}

/// Runs `f` on every particle, in parallel or not, and returns its results in particle
/// order; `f` draws only from streams keyed by the particle's index, so both give the
/// same result. In parallel, at most four particles a task: with rayon's own split,
/// one thread sat idle at the end of some updates (a 600 s team at 500 particles kept
/// 1.86 of 2 cores busy, 1.90 so).
fn map_particles<T: Send>(
    particles: &mut [Particle],
    parallel: bool,
    f: impl Fn(usize, &mut Particle) -> T + Sync + Send,
) -> Vec<T> {
    if parallel {
        particles.par_iter_mut().enumerate().with_max_len(4).map(|(i, p)| f(i, p)).collect()
    } else {
        particles.iter_mut().enumerate().map(|(i, p)| f(i, p)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corridor_scan(cfg: &Config) -> PreparedScan {
        // A robot in a corridor 2 m wide: beams to both walls.
        half_circle_scan(cfg, corridor_range)
    }

    /// The range at bearing `a` to the walls of a corridor 2 m wide (at most 8 m).
    fn corridor_range(a: f64) -> f64 {
        (1.0 / a.sin().abs().max(1e-3)).min(8.0)
    }

    /// A scan of 181 beams over the half circle ahead, ranges `range(bearing)`.
    fn half_circle_scan(cfg: &Config, range: impl Fn(f64) -> f64) -> PreparedScan {
        let step = std::f64::consts::PI / 180.0;
        let ranges: Vec<f32> = (0..181).map(|i| range(-std::f64::consts::FRAC_PI_2 + i as f64 * step) as f32).collect();
        PreparedScan::new(&ranges, -std::f64::consts::FRAC_PI_2, step, 81.9, &Pose2::IDENTITY, &cfg.sensor)
    }

    /// A filter of one instance after `updates` updates with the corridor scan: the
    /// first standing still, the others moving by `increment`.
    fn corridor_run(cfg: &Config, updates: u32, increment: Pose2) -> ParticleFilter {
        let mut f = ParticleFilter::new(cfg);
        f.add_instance(|_, _| Pose2::IDENTITY);
        let scan = corridor_scan(cfg);
        f.update(0, Motion::Stay, &scan, 0);
        for t in 1..updates {
            f.update(0, Motion::Forward(increment), &scan, t);
        }
        f
    }

    /// Every particle's pose, weight, path and map after 30 updates, as text.
    fn run(parallel: bool, particles: usize) -> Vec<String> {
        let mut cfg = Config::default();
        cfg.filter.particles = particles;
        cfg.filter.parallel = parallel;
        cfg.filter.seed = 11;
        let f = corridor_run(&cfg, 30, Pose2::new(0.05, 0.0, 0.0));
        assert!(f.stats.resamples > 0, "the run must resample to test it");
        f.particles
            .iter()
            .map(|p| {
                format!(
                    "{:?} {} {:?} {:?}",
                    p.instances[0].pose,
                    p.log_weight,
                    PathNode::path(&p.instances[0].path),
                    p.map.to_dense()
                )
            })
            .collect()
    }

    #[test]
    fn parallel_and_serial_runs_are_identical() {
        // Below and above PARALLEL_RESAMPLING_MIN: serial and parallel resampling.
        for particles in [40, PARALLEL_RESAMPLING_MIN + 20] {
            assert!(run(true, particles) == run(false, particles), "{particles} particles");
        }
    }

    #[test]
    fn every_particles_map_is_its_own_paths_scans_whichever_the_order_of_m() {
        // Whole beams (M after the resampling's draw, for the particles drawn) and end
        // points (M in the pass of S): each particle's map, after resamplings, is its
        // path's scans added at its path's poses, each once, in order.
        for free_m in [f64::INFINITY, 0.0] {
            let mut cfg = Config::default();
            cfg.filter.particles = 40;
            cfg.filter.seed = 5;
            cfg.grid.particle_free_m = free_m;
            let f = corridor_run(&cfg, 25, Pose2::new(0.05, 0.0, 0.02));
            let scan = corridor_scan(&cfg);
            assert!(f.stats.resamples > 2, "the run must resample to test it");
            for (i, p) in f.particles.iter().enumerate() {
                let mut own = TiledGrid::with_threshold(cfg.grid.resolution_m, cfg.grid.occupied_threshold_log_odds);
                let path = PathNode::path(&p.instances[0].path);
                assert_eq!(path.len(), 25);
                for (_, pose) in &path {
                    integrate_scan_within(&mut own, &cfg.grid, pose, &scan, free_m);
                }
                assert!(own.to_dense() == p.map.to_dense(), "particle {i}, free_m {free_m}");
            }
        }
    }

    #[test]
    fn keeping_the_best_keeps_its_pose_path_and_map() {
        let mut cfg = Config::default();
        cfg.filter.particles = 20;
        let mut f = ParticleFilter::new(&cfg);
        f.add_instance(|_, _| Pose2::IDENTITY);
        let scan = corridor_scan(&cfg);
        f.update(0, Motion::Stay, &scan, 0);
        for t in 1..10 {
            f.update(0, Motion::Forward(Pose2::new(0.05, 0.0, 0.01)), &scan, t);
        }
        let describe =
            |p: &Particle| format!("{:?} {:?} {:?}", p.instances[0].pose, PathNode::path(&p.instances[0].path), p.map.to_dense());
        let best = describe(f.best());
        f.keep_best();
        assert_eq!(f.particles.len(), 1);
        assert_eq!(describe(f.best()), best);
    }

    #[test]
    fn resampling_shares_maps_and_paths() {
        let mut cfg = Config::default();
        cfg.filter.particles = 50;
        cfg.filter.resample_threshold = 1.0; // resample every step
        let mut f = ParticleFilter::new(&cfg);
        f.add_instance(|_, _| Pose2::IDENTITY);
        let scan = corridor_scan(&cfg);
        // Drive 30 m down the corridor: the tiles left behind are no longer written,
        // so after resampling the particles share them.
        for t in 0..30 {
            let m = if t == 0 { Motion::Stay } else { Motion::Forward(Pose2::new(1.0, 0.0, 0.0)) };
            f.update(0, m, &scan, t);
        }
        assert!(f.stats.resamples >= 29);
        let mem = f.grid_memory();
        assert!(mem.shared_tiles > 0 && mem.unique_tiles * 2 < mem.tile_refs, "{mem:?}");
        let path = PathNode::path(&f.best().instances[0].path);
        assert_eq!(path.len(), 30);
        assert_eq!(path.iter().map(|x| x.0).collect::<Vec<_>>(), (0..30).collect::<Vec<_>>());
    }

    #[test]
    fn beams_ending_on_a_teammate_are_dropped() {
        let cfg = Config::default();
        let scan = corridor_scan(&cfg);
        let at = |x: f64, y: f64| RobotInstance { pose: Pose2::new(x, y, 0.0), path: None };
        // Instance 0 scans; instance 1 stands 1 m to its left, against the wall at y = 1.
        let instances = vec![at(0.0, 0.0), at(0.0, 0.9)];
        let mates = Teammates { instances: vec![1], radius_m: 0.35 };
        let masked = mates.mask(&instances, 0, &instances[0].pose, &scan).expect("a teammate is in reach");
        let near = |p: &(f64, f64)| (p.0 - 0.0).hypot(p.1 - 0.9) <= 0.35;
        let dropped = scan.hits_in_robot.iter().filter(|p| near(p)).count();
        assert!(dropped > 5, "the wall behind the teammate has {dropped} end points");
        assert_eq!(masked.hits_in_robot.len(), scan.hits_in_robot.len() - dropped);
        assert!(!masked.hits_in_robot.iter().any(near) && !masked.scored_in_robot.iter().any(near));
        // Far away, or the updated instance itself: no copy, nothing dropped.
        let far = vec![at(0.0, 0.0), at(100.0, 0.0)];
        assert!(mates.mask(&far, 0, &far[0].pose, &scan).is_none());
        // In reach but in the middle of the corridor, where no beam ends: no copy.
        let clear = vec![at(0.0, 0.0), at(3.0, 0.0)];
        assert!(mates.mask(&clear, 0, &clear[0].pose, &scan).is_none());
        assert!(Teammates { instances: vec![0], radius_m: 0.35 }.mask(&instances, 0, &instances[0].pose, &scan).is_none());
    }

    #[test]
    fn the_sighting_weight_is_the_weight_of_the_particles_whose_map_cannot_explain_the_teammate() {
        let mut cfg = Config::default();
        cfg.filter.particles = 4;
        let mut f = ParticleFilter::new(&cfg);
        // Every particle's map holds the empty corridor (walls at y = -1 and 1).
        let corridor = corridor_scan(&cfg);
        f.add_instance(|_, _| Pose2::IDENTITY);
        f.update(0, Motion::Stay, &corridor, 0);
        // The same place with a robot of 0.2 m radius 1.5 m ahead in the corridor.
        let (cx, r) = (1.5f64, 0.2f64);
        let ahead = half_circle_scan(&cfg, |a| {
            // The beam (cos a, sin a) t meets the circle where t² - 2 t cx cos a + cx² - r² = 0.
            let b = cx * a.cos();
            let disc = b * b - (cx * cx - r * r);
            let body = if disc >= 0.0 { b - disc.sqrt() } else { f64::INFINITY };
            corridor_range(a).min(body)
        });
        assert!(ahead.hits_in_robot.iter().filter(|p| (p.0 - cx).hypot(p.1) < r + 0.01).count() >= 10);
        // The teammate where the scan shows it (particles 0 and 2), against the wall,
        // whose end points the map explains (1), and far away (3).
        f.add_instance(|i, _| match i {
            0 => Pose2::new(1.5, 0.0, 0.0),
            1 => Pose2::new(0.0, 0.9, 0.0),
            2 => Pose2::new(1.55, 0.05, 0.0),
            _ => Pose2::new(100.0, 0.0, 0.0),
        });
        for (p, w) in f.particles.iter_mut().zip([0.1f64, 0.2, 0.3, 0.4]) {
            p.log_weight = w.ln() + 7.0;
        }
        let mates = Teammates { instances: vec![1], radius_m: 0.35 };
        let weight = f.sighting_weight(0, &mates, &ahead, &Pose2::IDENTITY);
        assert!((weight - 0.4).abs() < 1e-12, "{weight}");
        // The empty corridor shows no teammate.
        assert_eq!(f.sighting_weight(0, &mates, &corridor, &Pose2::IDENTITY), 0.0);
        // Its own instance is no teammate; no teammates, no weight.
        assert_eq!(f.sighting_weight(1, &mates, &ahead, &Pose2::IDENTITY), 0.0);
        assert_eq!(f.sighting_weight(0, &Teammates::NONE, &ahead, &Pose2::IDENTITY), 0.0);
        // The scan taken 1 m further on (the pose moved by `increment`) puts the body
        // 2.5 m down the corridor, where no particle has the teammate.
        assert_eq!(f.sighting_weight(0, &mates, &ahead, &Pose2::new(1.0, 0.0, 0.0)), 0.0);
    }

    #[test]
    fn acausal_instances_climb_only_when_asked() {
        // A map of the corridor, then one update of a second instance driving back
        // (Motion::Reverse), with the refinement on: its poses are the drawn ones
        // unless `[refine] acausal`; the causal instance climbs either way.
        let poses_after = |refine: bool, acausal: bool, motion: Motion| {
            let mut cfg = Config::default();
            cfg.filter.particles = 8;
            cfg.refine.enabled = refine;
            cfg.refine.acausal = acausal;
            let mut f = ParticleFilter::new(&cfg);
            let scan = corridor_scan(&cfg);
            f.add_instance(|_, _| Pose2::IDENTITY);
            f.update(0, Motion::Stay, &scan, 0);
            f.add_instance(|_, _| Pose2::new(0.03, 0.04, 0.02));
            f.update(1, motion, &scan, 1);
            (f.particles.iter().map(|p| p.instances[1].pose).collect::<Vec<_>>(), f.stats.refined_updates)
        };
        let back = Motion::Reverse(Pose2::new(0.1, 0.0, 0.0));
        let (drawn, refined) = poses_after(false, false, back);
        assert_eq!(refined, 0);
        assert_eq!(poses_after(true, false, back), (drawn.clone(), 1), "only the first instance's update climbs");
        let (climbed, refined) = poses_after(true, true, back);
        assert_eq!(refined, 2, "both updates climb");
        assert!(climbed != drawn);
        let ahead = Motion::Forward(Pose2::new(0.1, 0.0, 0.0));
        assert!(poses_after(true, false, ahead).0 != poses_after(false, false, ahead).0);
    }

    #[test]
    fn the_filter_holds_a_pose_against_noisy_odometry() {
        // Odometry says the robot turns 0.05 rad per step; the scan says it stays put.
        // The filter should follow the scan.
        let mut cfg = Config::default();
        cfg.filter.particles = 100;
        cfg.motion.rotation_noise_per_rad = 1.0;
        let mut f = ParticleFilter::new(&cfg);
        f.add_instance(|_, _| Pose2::IDENTITY);
        let scan = corridor_scan(&cfg);
        f.update(0, Motion::Stay, &scan, 0);
        for t in 1..20 {
            f.update(0, Motion::Forward(Pose2::new(0.0, 0.0, 0.05)), &scan, t);
        }
        let theta = f.best().instances[0].pose.theta;
        assert!(theta.abs() < 0.25, "heading {theta} should stay near 0, odometry alone gives 0.95");
    }
}
