//! The map update M: each beam's end point becomes more occupied, the cells it passes
//! through more free.
//!
//! Cost is bounded: a beam is traced (Bresenham) over at most
//! `usable_range_m / resolution_m + 1` cells, so one scan touches at most
//! beams × that many cells, whatever the readings.

use crate::config::GridConfig;
use crate::geometry::{floor_i32, Pose2};
use crate::grid::{Cell, GridBand, TiledGrid, CHUNK_CELLS};
use crate::models::scan::PreparedScan;
use rayon::prelude::*;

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

/// A new map of `count` scans with whole beams: `scan(k)` gives the k-th scan and
/// its pose (None: left out). The same map, bit for bit, as `integrate_scan` on each
/// in turn; with `parallel`, drawn side by side in bands of whole chunk rows, cut so
/// that the busiest holds as few scans as it can (every cell gets the same adds in
/// the same order, from the one band that holds it). A scan is prepared once to find its rows, and again
/// in each band it reaches: `scan` should be cheap next to drawing it.
pub fn draw_scans(
    config: &GridConfig,
    count: usize,
    scan: impl Fn(usize) -> Option<(Pose2, PreparedScan)> + Sync,
    parallel: bool,
) -> TiledGrid {
    let mut grid = TiledGrid::with_threshold(config.resolution_m, config.occupied_threshold_log_odds);
    let res = config.resolution_m;
    // 1. Each scan's beams as cells: the laser's, its hits' and its clear beams' ends.
    let beams = |k: usize| {
        let (pose, scan) = scan(k)?;
        let to_world = pose.transform();
        let cell = |&(x, y): &(f64, f64)| {
            let (x, y) = to_world.apply(x, y);
            (floor_i32(x / res), floor_i32(y / res))
        };
        let (hits, clear): (Vec<Cell>, Vec<Cell>) =
            (scan.hits_in_robot.iter().map(cell).collect(), scan.clear_ends_in_robot.iter().map(cell).collect());
        Some((cell(&scan.origin_in_robot), hits, clear))
    };
    // 2. Each scan's box of cells, and the grid grown once to hold them all.
    let span = |k: usize| {
        let (origin, hits, clear) = beams(k)?;
        let cells = || std::iter::once(origin).chain(hits.iter().copied()).chain(clear.iter().copied());
        let lo = cells().fold(origin, |a, c| (a.0.min(c.0), a.1.min(c.1)));
        let hi = cells().fold(origin, |a, c| (a.0.max(c.0), a.1.max(c.1)));
        Some((lo, hi))
    };
    let spans: Vec<Option<(Cell, Cell)>> =
        if parallel { (0..count).into_par_iter().map(span).collect() } else { (0..count).map(span).collect() };
    let Some((lo, hi)) = spans
        .iter()
        .flatten()
        .copied()
        .reduce(|a, b| ((a.0 .0.min(b.0 .0), a.0 .1.min(b.0 .1)), (a.1 .0.max(b.1 .0), a.1 .1.max(b.1 .1))))
    else {
        return grid;
    };
    grid.ensure_covers(lo, hi);
    // 3. Bands of chunk rows: the fewest scans reaching into the busiest band.
    let (rows, first_row) = grid.chunk_rows();
    let row_of = |y: i32| ((y - first_row) / CHUNK_CELLS) as usize;
    let parts = if parallel { rayon::current_num_threads().clamp(1, rows) } else { 1 };
    let rows_per_band = balanced_bands(spans.iter().flatten().map(|(lo, hi)| (row_of(lo.1), row_of(hi.1))), rows, parts);
    // 4. Each band draws, in order, every scan that reaches into it.
    let (free, occupied, clamp) = (config.free_log_odds, config.occupied_log_odds, config.clamp_log_odds);
    let draw = |band: &mut GridBand| {
        let rows = band.cell_rows();
        for (k, span) in spans.iter().enumerate() {
            let Some((lo, hi)) = span else { continue };
            if hi.1 < rows.start || lo.1 >= rows.end {
                continue;
            }
            let Some((origin, hits, clear)) = beams(k) else { continue };
            for &end in &hits {
                band.add_beam(origin, end, free, occupied, clamp);
            }
            for &end in &clear {
                band.add_beam(origin, end, free, free, clamp);
            }
        }
    };
    let mut bands = grid.bands_mut(&rows_per_band);
    if parallel {
        bands.par_iter_mut().for_each(draw);
    } else {
        bands.iter_mut().for_each(draw);
    }
    drop(bands);
    grid
}

/// Rows per band, for at most `parts` bands of `rows` rows, that make the most scans
/// reaching into one band (a scan over rows `lo..=hi` reaches every band it
/// touches) as few as it can be.
fn balanced_bands(spans: impl Iterator<Item = (usize, usize)>, rows: usize, parts: usize) -> Vec<usize> {
    // starts_before[b]: scans whose first row is below b; ends_before[a]: scans whose
    // last row is below a. The scans reaching into rows a..b: starts_before[b] - ends_before[a].
    let (mut starts_before, mut ends_before) = (vec![0usize; rows + 1], vec![0usize; rows + 1]);
    for (lo, hi) in spans {
        starts_before[lo + 1] += 1;
        ends_before[hi + 1] += 1;
    }
    for r in 0..rows {
        starts_before[r + 1] += starts_before[r];
        ends_before[r + 1] += ends_before[r];
    }
    // The bands, greedily as long as each holds at most `most` scans; None if that
    // takes more than `parts` bands.
    let cut = |most: usize| {
        let (mut bands, mut a) = (Vec::new(), 0);
        while a < rows {
            let mut b = a + 1;
            while b < rows && starts_before[b + 1] - ends_before[a] <= most {
                b += 1;
            }
            bands.push(b - a);
            a = b;
        }
        (bands.len() <= parts).then_some(bands)
    };
    let (mut low, mut high) = (0, starts_before[rows]);
    while low < high {
        let mid = (low + high) / 2;
        if cut(mid).is_some() {
            high = mid;
        } else {
            low = mid + 1;
        }
    }
    cut(high).unwrap_or_else(|| vec![rows])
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

    #[test]
    fn scans_drawn_in_bands_side_by_side_are_the_map_drawn_one_by_one() {
        // A walk over 60 m with long beams (and no-return beams cleared to 30 m), so
        // that beams cross many chunk rows and scans revisit cells, clamping them.
        let cfg = GridConfig { resolution_m: 0.05, ..GridConfig::default() };
        let sensor = SensorConfig { clear_on_no_return: true, ..SensorConfig::default() };
        let scans: Vec<(Pose2, PreparedScan)> = (0..240)
            .map(|k| {
                let t = k as f64 * 0.25;
                let pose = Pose2::new(t * 0.9 - 20.0, 12.0 * (t * 0.2).sin(), t * 0.37);
                let ranges: Vec<f32> =
                    (0..181).map(|b| if (b + k) % 23 == 0 { 81.9 } else { 2.0 + ((b * 7 + k * 3) % 50) as f32 * 0.4 }).collect();
                (pose, PreparedScan::new(&ranges, -1.57, 0.0174, 81.9, &Pose2::IDENTITY, &sensor))
            })
            .collect();
        let mut one_by_one = TiledGrid::with_threshold(cfg.resolution_m, cfg.occupied_threshold_log_odds);
        for (pose, scan) in &scans {
            integrate_scan(&mut one_by_one, &cfg, pose, scan);
        }
        let want = one_by_one.to_dense();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        for parallel in [false, true] {
            let drawn = pool.install(|| draw_scans(&cfg, scans.len(), |k| (k % 17 != 5).then(|| scans[k].clone()), parallel));
            let mut skipping = TiledGrid::with_threshold(cfg.resolution_m, cfg.occupied_threshold_log_odds);
            for (_, (pose, scan)) in scans.iter().enumerate().filter(|(k, _)| k % 17 != 5) {
                integrate_scan(&mut skipping, &cfg, pose, scan);
            }
            assert_eq!(drawn.to_dense(), skipping.to_dense(), "parallel {parallel}");
            assert_ne!(drawn.to_dense(), want, "the scans left out are left out");
        }
        assert!(one_by_one.chunk_rows().0 >= 3, "the bands are more than one chunk row");
    }
}
