//! Scan-matching refinement of a sampled pose against the particle's own map: the
//! "improved proposal" of Grisetti et al. (the paper's ref. [20]).
//!
//! The paper feeds A with laser-stabilized odometry (section IV-A) and samples from A
//! alone. That left Intel's early loops bent at some seeds; with raw odometry a pose
//! drawn from A is far too coarse. So each particle climbs from its drawn pose:
//! moves of ±step in x, y and heading while any improves, then half the steps, on
//! log S + `prior_scale` · log A(pose | drawn pose). The prior term keeps the climb
//! near the drawn pose where the map does not pin it (along a corridor), which keeps
//! the particles apart for loop closures: without it, ACES's loops closed worse.
//! The particle's weight is S at the pose found. The climb is bounded
//! (`max_evaluations`), so an update's cost is too.

use crate::config::RefineConfig;
use crate::geometry::{normalize_angle, Pose2};
use crate::grid::TiledGrid;
use crate::models::scan::PreparedScan;
use crate::models::sensor::SensorModel;

/// The action model's spread around the drawn pose, for the climb's prior term.
#[derive(Clone, Copy, Debug)]
pub struct Prior {
    pub translation_std_m: f64,
    pub rotation_std_rad: f64,
}

/// Climbs from `start`; returns the best pose found and its (tempered) log-likelihood.
pub fn refine_pose(
    config: &RefineConfig,
    sensor: &SensorModel,
    grid: &TiledGrid,
    start: Pose2,
    scan: &PreparedScan,
    prior: Prior,
) -> (Pose2, f64) {
    let mut best = start;
    let mut best_likelihood = sensor.log_likelihood(grid, &best, scan);
    if !config.enabled || scan.scored_in_robot.is_empty() {
        return (best, best_likelihood);
    }
    // -prior_scale · log A, up to a constant: a Gaussian around the drawn pose. A
    // zero spread pins that coordinate (an infinite weight times a zero offset is 0).
    let weight = |std: f64| 0.5 * config.prior_scale / (std * std);
    let (kt, kr) = (weight(prior.translation_std_m), weight(prior.rotation_std_rad));
    let term = |k: f64, d2: f64| if d2 > 0.0 && k > 0.0 { k * d2 } else { 0.0 };
    let penalty = |p: &Pose2| {
        let (dx, dy, dt) = (p.x - start.x, p.y - start.y, normalize_angle(p.theta - start.theta));
        term(kt, dx * dx + dy * dy) + term(kr, dt * dt)
    };
    let mut best_score = best_likelihood;
    let (mut linear_m, mut angular_rad) = (config.linear_step_m, config.angular_step_rad);
    let mut evaluations = 1;
    'halving: for _ in 0..=config.halvings {
        loop {
            let mut improved = false;
            for (dx, dy, dt) in [
                (linear_m, 0.0, 0.0),
                (-linear_m, 0.0, 0.0),
                (0.0, linear_m, 0.0),
                (0.0, -linear_m, 0.0),
                (0.0, 0.0, angular_rad),
                (0.0, 0.0, -angular_rad),
            ] {
                if dx == 0.0 && dy == 0.0 && dt == 0.0 {
                    continue; // a step of 0 leaves that coordinate alone
                }
                if evaluations >= config.max_evaluations {
                    break 'halving;
                }
                let candidate = Pose2::new(best.x + dx, best.y + dy, best.theta + dt);
                let likelihood = sensor.log_likelihood(grid, &candidate, scan);
                let score = likelihood - penalty(&candidate);
                evaluations += 1;
                if score > best_score {
                    best = candidate;
                    best_score = score;
                    best_likelihood = likelihood;
                    improved = true;
                }
            }
            if !improved {
                break;
            }
        }
        linear_m *= 0.5;
        angular_rad *= 0.5;
    }
    (best, best_likelihood)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{GridConfig, SensorConfig};
    use crate::models::integrate_scan;

    const PRIOR: Prior = Prior { translation_std_m: 0.05, rotation_std_rad: 0.02 };

    /// A room scan from the origin: beams to the walls of a 6 m x 4 m box.
    fn room_scan(cfg: &SensorConfig) -> PreparedScan {
        let n = 361;
        let ranges: Vec<f32> = (0..n)
            .map(|i| {
                let a = -std::f64::consts::PI + i as f64 * 2.0 * std::f64::consts::PI / n as f64;
                let (s, c) = a.sin_cos();
                let tx = if c.abs() > 1e-9 { (if c > 0.0 { 4.0 } else { 2.0 }) / c.abs() } else { f64::INFINITY };
                let ty = if s.abs() > 1e-9 { (if s > 0.0 { 1.5 } else { 2.5 }) / s.abs() } else { f64::INFINITY };
                tx.min(ty) as f32
            })
            .collect();
        PreparedScan::new(&ranges, -std::f64::consts::PI, 2.0 * std::f64::consts::PI / n as f64, 81.9, &Pose2::IDENTITY, cfg)
    }

    /// The sensor model, the room scan and a map made of it three times, at the origin.
    fn mapped_room() -> (SensorModel, PreparedScan, TiledGrid) {
        let sensor_cfg = SensorConfig::default();
        let grid_cfg = GridConfig::default();
        let scan = room_scan(&sensor_cfg);
        let mut grid = TiledGrid::new(grid_cfg.resolution_m);
        for _ in 0..3 {
            integrate_scan(&mut grid, &grid_cfg, &Pose2::IDENTITY, &scan);
        }
        (SensorModel::new(&sensor_cfg, &grid_cfg), scan, grid)
    }

    #[test]
    fn climbs_back_to_a_known_offset() {
        let (sensor, scan, grid) = mapped_room();
        let start = Pose2::new(0.08, -0.06, 0.04);
        let on = RefineConfig { enabled: true, ..RefineConfig::default() };
        let (pose, score) = refine_pose(&on, &sensor, &grid, start, &scan, PRIOR);
        assert!(pose.x.abs() < 0.02 && pose.y.abs() < 0.02 && pose.theta.abs() < 0.01, "{pose:?}");
        assert!(score > sensor.log_likelihood(&grid, &start, &scan));
    }

    #[test]
    fn the_prior_holds_the_climb_near_the_drawn_pose() {
        let (sensor, scan, grid) = mapped_room();
        let start = Pose2::new(0.08, -0.06, 0.04);
        let climb = |prior_scale: f64, prior: Prior| {
            let config = RefineConfig { enabled: true, prior_scale, ..RefineConfig::default() };
            refine_pose(&config, &sensor, &grid, start, &scan, prior).0
        };
        let free = climb(0.0, PRIOR);
        let held = climb(1.0, Prior { translation_std_m: 0.01, rotation_std_rad: 0.005 });
        let offset = |p: Pose2| (p.x - start.x).hypot(p.y - start.y);
        assert!(offset(free) > 0.05, "{free:?}");
        assert!(offset(held) < offset(free), "held {held:?} free {free:?}");
        // A stiff prior keeps the drawn pose; a zero spread pins only its coordinate.
        assert_eq!(climb(1e9, PRIOR), start);
        let pinned = climb(1.0, Prior { translation_std_m: 0.0, rotation_std_rad: 0.02 });
        assert!(pinned.x == start.x && pinned.y == start.y && pinned.theta != start.theta, "{pinned:?}");
    }

    #[test]
    fn disabled_refinement_keeps_the_pose() {
        let sensor_cfg = SensorConfig::default();
        let sensor = SensorModel::new(&sensor_cfg, &GridConfig::default());
        let grid = TiledGrid::new(0.05);
        let start = Pose2::new(1.0, 2.0, 0.3);
        let off = RefineConfig { enabled: false, ..RefineConfig::default() };
        assert_eq!(refine_pose(&off, &sensor, &grid, start, &room_scan(&sensor_cfg), PRIOR).0, start);
    }
}
