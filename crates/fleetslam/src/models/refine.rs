//! Scan-matching refinement of a sampled pose against the particle's own map: the
//! "improved proposal" of Grisetti et al. (the paper's ref. [20]).
//!
//! The paper instead feeds A with laser-stabilized odometry (section IV-A); with raw
//! odometry, a pose drawn from A is too coarse for 30 particles to keep a map
//! consistent, so each particle climbs the sensor model's log-likelihood from its
//! drawn pose: moves of ±step in x, y and heading while any improves, then half the
//! steps. The climb is bounded (`max_evaluations`), so an update's cost is too.

use crate::config::RefineConfig;
use crate::geometry::Pose2;
use crate::grid::TiledGrid;
use crate::models::scan::PreparedScan;
use crate::models::sensor::SensorModel;

/// Climbs from `start`; returns the best pose found and its (tempered) log-likelihood.
pub fn refine_pose(
    config: &RefineConfig,
    sensor: &SensorModel,
    grid: &TiledGrid,
    start: Pose2,
    scan: &PreparedScan,
) -> (Pose2, f64) {
    let mut best = start;
    let mut best_score = sensor.log_likelihood(grid, &best, scan);
    if !config.enabled || scan.scored_in_robot.is_empty() {
        return (best, best_score);
    }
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
                if evaluations >= config.max_evaluations {
                    break 'halving;
                }
                let candidate = Pose2::new(best.x + dx, best.y + dy, best.theta + dt);
                let score = sensor.log_likelihood(grid, &candidate, scan);
                evaluations += 1;
                if score > best_score {
                    best = candidate;
                    best_score = score;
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
    (best, best_score)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{GridConfig, SensorConfig};
    use crate::models::integrate_scan;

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

    #[test]
    fn climbs_back_to_a_known_offset() {
        let sensor_cfg = SensorConfig::default();
        let grid_cfg = GridConfig::default();
        let sensor = SensorModel::new(&sensor_cfg, &grid_cfg);
        let scan = room_scan(&sensor_cfg);
        let mut grid = TiledGrid::new(grid_cfg.resolution_m);
        for _ in 0..3 {
            integrate_scan(&mut grid, &grid_cfg, &Pose2::IDENTITY, &scan);
        }
        let start = Pose2::new(0.08, -0.06, 0.04);
        let on = RefineConfig { enabled: true, ..RefineConfig::default() };
        let (pose, score) = refine_pose(&on, &sensor, &grid, start, &scan);
        assert!(pose.x.abs() < 0.02 && pose.y.abs() < 0.02 && pose.theta.abs() < 0.01, "{pose:?}");
        assert!(score > sensor.log_likelihood(&grid, &start, &scan));
    }

    #[test]
    fn disabled_refinement_keeps_the_pose() {
        let sensor_cfg = SensorConfig::default();
        let sensor = SensorModel::new(&sensor_cfg, &GridConfig::default());
        let grid = TiledGrid::new(0.05);
        let start = Pose2::new(1.0, 2.0, 0.3);
        let off = RefineConfig { enabled: false, ..RefineConfig::default() };
        assert_eq!(refine_pose(&off, &sensor, &grid, start, &room_scan(&sensor_cfg)).0, start);
    }
}
