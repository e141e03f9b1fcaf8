//! The sensor model S: how well a scan fits a particle's own map.
//!
//! As in the paper, only the beam end points are scored, not the rays. Each scored end
//! point looks for the nearest occupied cell within `search_radius_m` and scores its
//! distance with a Gaussian, mixed with a floor for random readings. End points in
//! space the map has never observed get `unknown_likelihood`; max-range readings are
//! not scored at all (see `PreparedScan`).

use crate::config::{GridConfig, SensorConfig};
use crate::geometry::Pose2;
use crate::grid::{CellState, TiledGrid};
use crate::models::scan::PreparedScan;

#[derive(Clone, Debug)]
pub struct SensorModel {
    occupied_threshold: f32,
    inv_two_sigma2: f64,
    /// Cell offsets within the search radius, nearest first, with a lower bound on
    /// the distance (m) from an end point in the centre cell to any point of them.
    search_offsets: Vec<(i32, i32, f64)>,
    hit_weight: f64,
    log_random: f64,
    log_unknown: f64,
    scale: f64,
}

impl SensorModel {
    pub fn new(sensor: &SensorConfig, grid: &GridConfig) -> Self {
        SensorModel {
            occupied_threshold: grid.occupied_threshold_log_odds,
            inv_two_sigma2: 1.0 / (2.0 * sensor.hit_sigma_m * sensor.hit_sigma_m),
            search_offsets: search_offsets(sensor.search_radius_m, grid.resolution_m),
            hit_weight: 1.0 - sensor.random_likelihood,
            log_random: sensor.random_likelihood.ln(),
            log_unknown: sensor.unknown_likelihood.ln(),
            scale: sensor.likelihood_scale,
        }
    }

    /// Log-likelihood of one end point at world position (x, y).
    #[inline]
    pub fn point_log_likelihood(&self, grid: &TiledGrid, x_m: f64, y_m: f64) -> f64 {
        match self.point_term(grid, x_m, y_m, grid.cell_of(x_m, y_m)) {
            Term::Hit(likelihood) => likelihood.ln(),
            Term::Random => self.log_random,
            Term::Unknown => self.log_unknown,
        }
    }

    /// Whether an end point at world position (x, y) is one the map cannot explain:
    /// it has seen the space around it and holds no wall within the search radius.
    /// (An end point in unknown space may be a wall not mapped yet.)
    pub fn unexplained(&self, grid: &TiledGrid, x_m: f64, y_m: f64) -> bool {
        matches!(self.point_term(grid, x_m, y_m, grid.cell_of(x_m, y_m)), Term::Random)
    }

    /// What one end point at world position (x, y), in `cell`, scores.
    #[inline]
    fn point_term(&self, grid: &TiledGrid, x_m: f64, y_m: f64, (cx, cy): (i32, i32)) -> Term {
        let res = grid.resolution_m();
        // The tiles' occupied bits hold when the grid uses this model's threshold.
        let same_threshold = grid.occupied_above() == self.occupied_threshold;
        let mut best_d2 = f64::INFINITY;
        let mut any_known = false;
        // Nearest cells first; stop once no farther cell can beat the best found.
        for &(dx, dy, lower_bound_m) in &self.search_offsets {
            if lower_bound_m * lower_bound_m > best_d2 {
                break;
            }
            let state = if same_threshold {
                grid.state((cx + dx, cy + dy))
            } else {
                let l = grid.get((cx + dx, cy + dy));
                if l == 0.0 {
                    CellState::Unknown
                } else if l > self.occupied_threshold {
                    CellState::Occupied
                } else {
                    CellState::Free
                }
            };
            if state == CellState::Unknown {
                continue;
            }
            any_known = true;
            if state == CellState::Occupied {
                let ox = (cx + dx) as f64 * res + 0.5 * res - x_m;
                let oy = (cy + dy) as f64 * res + 0.5 * res - y_m;
                best_d2 = best_d2.min(ox * ox + oy * oy);
            }
        }
        if best_d2.is_finite() {
            Term::Hit(self.hit_weight * (-best_d2 * self.inv_two_sigma2).exp() + (1.0 - self.hit_weight))
        } else if any_known {
            Term::Random
        } else {
            Term::Unknown
        }
    }

    /// log S(z | x, m), tempered by `likelihood_scale`.
    pub fn log_likelihood(&self, grid: &TiledGrid, world_from_robot: &Pose2, scan: &PreparedScan) -> f64 {
        let to_world = world_from_robot.transform();
        // The hits' likelihoods are multiplied, a chunk at a time, and their
        // logarithm taken once a chunk: each is at least `random_likelihood`, so a
        // chunk's product stays far from underflow.
        const CHUNK: usize = 32;
        let (mut log_hits, mut randoms, mut unknowns) = (0.0, 0u32, 0u32);
        let mut world = [(0.0, 0.0, (0, 0)); CHUNK];
        for chunk in scan.scored_in_robot.chunks(CHUNK) {
            // Ask for the chunk's tiles first (see `TiledGrid::prefetch`).
            for (w, &(px, py)) in world.iter_mut().zip(chunk) {
                let (x, y) = to_world.apply(px, py);
                *w = (x, y, grid.cell_of(x, y));
                grid.prefetch(w.2, false);
            }
            let mut product = 1.0;
            for &(x, y, cell) in &world[..chunk.len()] {
                match self.point_term(grid, x, y, cell) {
                    Term::Hit(likelihood) => product *= likelihood,
                    Term::Random => randoms += 1,
                    Term::Unknown => unknowns += 1,
                }
            }
            log_hits += product.ln();
        }
        self.scale * (log_hits + f64::from(randoms) * self.log_random + f64::from(unknowns) * self.log_unknown)
    }
}

/// What one end point scores: the likelihood of a hit on an occupied cell within
/// the search radius, or a random reading (observed cells only), or unobserved space.
enum Term {
    Hit(f64),
    Random,
    Unknown,
}

/// Offsets of the cells whose centres lie within `radius_m` (plus half a cell) of the
/// centre cell, sorted by a lower bound on the distance from any point of the centre
/// cell to that cell's centre.
fn search_offsets(radius_m: f64, resolution_m: f64) -> Vec<(i32, i32, f64)> {
    let r = (radius_m / resolution_m).ceil() as i32;
    let half_diagonal = std::f64::consts::FRAC_1_SQRT_2;
    let mut out: Vec<(i32, i32, f64)> = Vec::new();
    for dy in -r..=r {
        for dx in -r..=r {
            let d_cells = ((dx * dx + dy * dy) as f64).sqrt();
            out.push((dx, dy, ((d_cells - half_diagonal).max(0.0)) * resolution_m));
        }
    }
    out.sort_by(|a, b| a.2.total_cmp(&b.2).then((a.1, a.0).cmp(&(b.1, b.0))));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wall_grid() -> TiledGrid {
        // A wall along x = 1.0 m.
        let mut g = TiledGrid::new(0.05);
        for cy in -40..40 {
            g.add(g.cell_of(1.0, cy as f64 * 0.05), 3.0, 6.0);
            for cx in 0..20 {
                g.add((cx, cy), -2.0, 6.0);
            }
        }
        g
    }

    #[test]
    fn end_points_on_the_wall_score_best() {
        let s = SensorModel::new(&SensorConfig::default(), &GridConfig::default());
        let g = wall_grid();
        let on = s.point_log_likelihood(&g, 1.02, 0.3);
        let near = s.point_log_likelihood(&g, 0.92, 0.3);
        let free = s.point_log_likelihood(&g, 0.5, 0.3);
        let unknown = s.point_log_likelihood(&g, 10.0, 10.0);
        assert!(on > near && near > free, "{on} {near} {free}");
        assert!((unknown - SensorConfig::default().unknown_likelihood.ln()).abs() < 1e-12);
        assert!((free - SensorConfig::default().random_likelihood.ln()).abs() < 1e-12);
    }

    #[test]
    fn nearest_first_search_equals_the_full_window() {
        // The early exit must not change the result: compare with a brute-force scan.
        let s = SensorModel::new(&SensorConfig::default(), &GridConfig::default());
        let mut g = TiledGrid::new(0.05);
        for i in 0..400 {
            let c = ((i * 37 % 61) - 30, (i * 53 % 47) - 23);
            g.add(c, if i % 3 == 0 { 2.0 } else { -1.0 }, 6.0);
        }
        for k in 0..500 {
            let (x, y) = ((k * 13 % 97) as f64 * 0.031 - 1.5, (k * 29 % 89) as f64 * 0.027 - 1.2);
            let (cx, cy) = g.cell_of(x, y);
            let mut best = f64::INFINITY;
            for dy in -3..=3 {
                for dx in -3..=3 {
                    if g.get((cx + dx, cy + dy)) > 0.5 {
                        let (ox, oy) = g.cell_center((cx + dx, cy + dy));
                        best = best.min((ox - x).powi(2) + (oy - y).powi(2));
                    }
                }
            }
            if best.is_finite() {
                let want = (0.95 * (-best / (2.0 * 0.05 * 0.05)).exp() + 0.05).ln();
                assert!((s.point_log_likelihood(&g, x, y) - want).abs() < 1e-12, "at ({x}, {y})");
            }
        }
    }

    #[test]
    fn a_scan_scores_the_sum_of_its_end_points() {
        // The scan's score multiplies the hits' likelihoods a chunk at a time; it must
        // equal the sum of the end points' own log-likelihoods, over hits, random
        // readings and unobserved space alike, across several chunks.
        let cfg = SensorConfig::default();
        let s = SensorModel::new(&cfg, &GridConfig::default());
        let g = wall_grid();
        let ranges: Vec<f32> = (0..181).map(|i| 0.3 + (i * 37 % 101) as f32 * 0.02).collect();
        let scan = PreparedScan::new(&ranges, -1.5, 0.0167, 80.0, &Pose2::IDENTITY, &cfg);
        assert!(scan.scored_in_robot.len() > 64);
        let pose = Pose2::new(0.1, -0.2, 0.05);
        let to_world = pose.transform();
        let terms: Vec<f64> = scan
            .scored_in_robot
            .iter()
            .map(|&(px, py)| {
                let (x, y) = to_world.apply(px, py);
                s.point_log_likelihood(&g, x, y)
            })
            .collect();
        let kinds = |want: f64| terms.iter().filter(|&&t| (t - want).abs() < 1e-12).count();
        assert!(kinds(cfg.random_likelihood.ln()) > 0 && kinds(cfg.unknown_likelihood.ln()) > 0);
        assert!(terms.len() > kinds(cfg.random_likelihood.ln()) + kinds(cfg.unknown_likelihood.ln()), "some hits");
        let want = cfg.likelihood_scale * terms.iter().sum::<f64>();
        let got = s.log_likelihood(&g, &pose, &scan);
        assert!((got - want).abs() < 1e-9 * want.abs().max(1.0), "{got} {want}");
    }

    #[test]
    fn a_shifted_pose_scores_worse() {
        let cfg = SensorConfig::default();
        let s = SensorModel::new(&cfg, &GridConfig::default());
        let g = wall_grid();
        let ranges: Vec<f32> = (0..21)
            .map(|i| {
                let a = -0.5 + i as f64 * 0.05;
                (1.0 / a.cos()) as f32
            })
            .collect();
        let scan = PreparedScan::new(&ranges, -0.5, 0.05, 80.0, &Pose2::IDENTITY, &cfg);
        let right = s.log_likelihood(&g, &Pose2::IDENTITY, &scan);
        let wrong = s.log_likelihood(&g, &Pose2::new(-0.1, 0.0, 0.0), &scan);
        assert!(right > wrong, "{right} {wrong}");
    }
}
