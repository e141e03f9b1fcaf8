//! The map update M: each beam's end point becomes more occupied, the cells it passes
//! through more free.
//!
//! Cost is bounded: a beam is traced (Bresenham) over at most
//! `usable_range_m / resolution_m + 1` cells, so one scan touches at most
//! beams × that many cells, whatever the readings.

use crate::config::GridConfig;
use crate::geometry::Pose2;
use crate::grid::{Cell, TiledGrid};
use crate::models::scan::PreparedScan;

/// Adds one scan, taken at `world_from_robot`, to the grid.
pub fn integrate_scan(grid: &mut TiledGrid, config: &GridConfig, world_from_robot: &Pose2, scan: &PreparedScan) {
    let (ox, oy) = world_from_robot.transform_point(scan.origin_in_robot.0, scan.origin_in_robot.1);
    let origin = grid.cell_of(ox, oy);
    let to_cell = |&(px, py): &(f64, f64)| {
        let (x, y) = world_from_robot.transform_point(px, py);
        grid.cell_of(x, y)
    };
    let hits: Vec<Cell> = scan.hits_in_robot.iter().map(to_cell).collect();
    let clears: Vec<Cell> = scan.clear_ends_in_robot.iter().map(to_cell).collect();
    // Grow once for the whole scan, not cell by cell.
    let (mut lo, mut hi) = (origin, origin);
    for c in hits.iter().chain(clears.iter()) {
        lo = (lo.0.min(c.0), lo.1.min(c.1));
        hi = (hi.0.max(c.0), hi.1.max(c.1));
    }
    grid.ensure_covers(lo, hi);
    let (free, occupied, clamp) = (config.free_log_odds, config.occupied_log_odds, config.clamp_log_odds);
    for &end in &hits {
        trace(origin, end, |c| grid.add(c, free, clamp));
        grid.add(end, occupied, clamp);
    }
    for &end in &clears {
        trace(origin, end, |c| grid.add(c, free, clamp));
        grid.add(end, free, clamp);
    }
}

/// Calls `visit` on every cell from `from` (included) to `to` (excluded), Bresenham.
#[inline]
pub fn trace(from: Cell, to: Cell, mut visit: impl FnMut(Cell)) {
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
