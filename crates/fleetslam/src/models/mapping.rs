//! The map update M: each beam's end point becomes more occupied, the cells it passes
//! through more free.
//!
//! Cost is bounded: a beam is traced (Bresenham) over at most
//! `usable_range_m / resolution_m + 1` cells, so one scan touches at most
//! beams × that many cells, whatever the readings.

use crate::config::GridConfig;
use crate::geometry::{floor_i32, Pose2};
use crate::grid::TiledGrid;
use crate::models::scan::PreparedScan;

/// Adds one scan, taken at `world_from_robot`, to the grid, tracing every beam back
/// to the laser.
pub fn integrate_scan(grid: &mut TiledGrid, config: &GridConfig, world_from_robot: &Pose2, scan: &PreparedScan) {
    integrate_scan_within(grid, config, world_from_robot, scan, f64::INFINITY)
}

/// Adds one scan, marking free only the cells within `free_m` before each end point
/// (0: the end points alone, the paper's approximation for its particles' maps;
/// infinity: whole beams, as `integrate_scan`).
pub fn integrate_scan_within(
    grid: &mut TiledGrid,
    config: &GridConfig,
    world_from_robot: &Pose2,
    scan: &PreparedScan,
    free_m: f64,
) {
    let to_world = world_from_robot.transform();
    let (ox, oy) = to_world.apply(scan.origin_in_robot.0, scan.origin_in_robot.1);
    let res = grid.resolution_m();
    let cell_of = |x: f64, y: f64| (floor_i32(x / res), floor_i32(y / res));
    let origin = cell_of(ox, oy);
    // Each beam as (first cell traced, end cell).
    let beam = |&(px, py): &(f64, f64)| {
        let (x, y) = to_world.apply(px, py);
        let end = cell_of(x, y);
        if free_m == 0.0 {
            return (end, end);
        }
        if free_m == f64::INFINITY {
            return (origin, end);
        }
        let (vx, vy) = (x - ox, y - oy);
        let length = vx.hypot(vy);
        let start = if length > free_m {
            let k = free_m / length;
            cell_of(x - vx * k, y - vy * k)
        } else {
            origin
        };
        (start, end)
    };
    // Grow once for the whole scan, not cell by cell. Every beam lies within the
    // scan's reach of the robot's centre: when the grid covers that square, as it
    // mostly does, there is nothing to grow; else the beams are computed twice
    // rather than stored (cheaper than an allocation per particle).
    let reach = scan.reach_m.max(scan.origin_in_robot.0.hypot(scan.origin_in_robot.1)) + res;
    let (rx, ry) = (world_from_robot.x, world_from_robot.y);
    if !grid.covers(cell_of(rx - reach, ry - reach), cell_of(rx + reach, ry + reach)) {
        let (mut lo, mut hi) = (origin, origin);
        for (a, b) in scan.hits_in_robot.iter().chain(&scan.clear_ends_in_robot).map(beam) {
            lo = (lo.0.min(a.0).min(b.0), lo.1.min(a.1).min(b.1));
            hi = (hi.0.max(a.0).max(b.0), hi.1.max(a.1).max(b.1));
        }
        grid.ensure_covers(lo, hi);
    }
    let (free, occupied, clamp) = (config.free_log_odds, config.occupied_log_odds, config.clamp_log_odds);
    if free_m == 0.0 {
        // End points alone: the same adds in the same order, a tile looked up per run.
        grid.add_points(scan.hits_in_robot.iter().map(|p| beam(p).1), occupied, clamp);
        grid.add_points(scan.clear_ends_in_robot.iter().map(|p| beam(p).1), free, clamp);
        return;
    }
    for (start, end) in scan.hits_in_robot.iter().map(beam) {
        grid.add_beam(start, end, free, occupied, clamp);
    }
    for (start, end) in scan.clear_ends_in_robot.iter().map(beam) {
        grid.add_beam(start, end, free, free, clamp);
    }
}

/// Calls `visit` on every cell from `from` (included) to `to` (excluded), Bresenham:
/// the plain walk that `TiledGrid::add_beam` does a tile at a time, kept as the
/// tests' reference for it.
#[cfg(test)]
pub fn trace(from: crate::grid::Cell, to: crate::grid::Cell, mut visit: impl FnMut(crate::grid::Cell)) {
    let (mut x, mut y) = from;
    let dx = (to.0 - x).abs();
    let dy = -(to.1 - y).abs();
    let sx = if x < to.0 { 1 } else { -1 };
    let sy = if y < to.1 { 1 } else { -1 };
    let mut err = dx + dy;
    while (x, y) != to {
        visit((x, y));
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SensorConfig;

    #[test]
    fn trace_visits_a_connected_line_without_the_end() {
        let mut cells = Vec::new();
        trace((0, 0), (5, -3), |c| cells.push(c));
        assert_eq!(cells.first(), Some(&(0, 0)));
        assert!(!cells.contains(&(5, -3)));
        assert_eq!(cells.len(), 5);
        for w in cells.windows(2) {
            assert!((w[0].0 - w[1].0).abs() <= 1 && (w[0].1 - w[1].1).abs() <= 1);
        }
    }

    #[test]
    fn a_beam_marks_its_end_occupied_and_its_path_free() {
        let mut g = TiledGrid::new(0.1);
        let cfg = GridConfig { resolution_m: 0.1, ..GridConfig::default() };
        let sensor = SensorConfig { clear_on_no_return: true, ..SensorConfig::default() };
        let scan = PreparedScan::new(&[2.0, 81.9], 0.0, std::f64::consts::FRAC_PI_2, 81.9, &Pose2::IDENTITY, &sensor);
        integrate_scan(&mut g, &cfg, &Pose2::new(0.05, 0.05, 0.0), &scan);
        assert!(g.get(g.cell_of(2.06, 0.05)) > 0.0, "end point occupied");
        assert!(g.get(g.cell_of(1.0, 0.05)) < 0.0, "path free");
        assert!(g.get(g.cell_of(2.5, 0.05)) == 0.0, "beyond the end unknown");
        // The no-return beam clears straight up to the usable range, and no further.
        assert!(g.get(g.cell_of(0.05, 29.0)) < 0.0);
        assert!(g.get(g.cell_of(0.05, 31.0)) == 0.0);
    }
}
