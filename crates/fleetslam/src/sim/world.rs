//! Worlds: a boolean occupancy grid, generated floor plans, ray casting and clearance.

use super::config::WorldConfig;
use crate::filter::rng::stream;
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use std::f64::consts::FRAC_1_SQRT_2;

/// Lane of the world generator's random stream.
const WORLD_LANE: u64 = 0x5749_4f52_4c44; // "WORLD"

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("world: {0}")]
    Invalid(String),
}

/// An occupancy grid of booleans: cell (ix, iy) covers
/// `[origin + ix*res, origin + (ix+1)*res) x [...]`, row 0 the lowest y.
#[derive(Clone, Debug)]
pub struct World {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: (f64, f64),
    occupied: Vec<bool>,
    /// A lower bound of the distance from each cell's centre to the nearest
    /// occupied area (metres); 0 in occupied cells.
    clearance_m: Vec<f32>,
}

impl World {
    /// A world from cells (row 0 = lowest y, `cells[iy * width + ix]`).
    pub fn from_occupancy(
        width: usize,
        height: usize,
        cells: Vec<bool>,
        resolution_m: f64,
        origin_m: (f64, f64),
    ) -> Result<World, WorldError> {
        if width == 0 || height == 0 {
            return Err(WorldError::Invalid(format!("empty grid ({width} x {height})")));
        }
        if width.checked_mul(height) != Some(cells.len()) {
            return Err(WorldError::Invalid(format!("{} cells for a {width} x {height} grid", cells.len())));
        }
        if width * height > 100_000_000 {
            return Err(WorldError::Invalid(format!("{width} x {height} cells is too large (at most 1e8)")));
        }
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(WorldError::Invalid(format!("resolution must be a positive number, got {resolution_m}")));
        }
        if !(origin_m.0.is_finite() && origin_m.1.is_finite()) {
            return Err(WorldError::Invalid("origin must be finite".into()));
        }
        if !cells.iter().any(|&c| !c) {
            return Err(WorldError::Invalid("the map has no free cell".into()));
        }
        let clearance_m = clearance(width, height, &cells, resolution_m);
        Ok(World { width, height, resolution_m, origin_m, occupied: cells, clearance_m })
    }

    /// A floor plan from a seed: rooms between the outer wall and a corridor ring,
    /// an inner block of rooms (split by a cross corridor), doors onto the corridors,
    /// some furniture. The building spans [0, width] x [0, height].
    pub fn generate(seed: u64, params: &WorldConfig) -> Result<World, WorldError> {
        let mut rng = stream(seed, 0, WORLD_LANE);
        let mut plan = Plan::new(params);
        plan.lay_out(params, &mut rng);
        plan.into_world()
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    pub fn origin_m(&self) -> (f64, f64) {
        self.origin_m
    }
    pub fn cells(&self) -> &[bool] {
        &self.occupied
    }

    /// The cell holding a point, if inside the grid.
    #[inline]
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let gx = ((x - self.origin_m.0) / self.resolution_m).floor();
        let gy = ((y - self.origin_m.1) / self.resolution_m).floor();
        if gx >= 0.0 && gy >= 0.0 && (gx as usize) < self.width && (gy as usize) < self.height {
            Some((gx as usize, gy as usize))
        } else {
            None
        }
    }

    pub fn cell_centre(&self, ix: usize, iy: usize) -> (f64, f64) {
        (self.origin_m.0 + (ix as f64 + 0.5) * self.resolution_m, self.origin_m.1 + (iy as f64 + 0.5) * self.resolution_m)
    }

    /// Occupied, or outside the grid.
    pub fn is_occupied(&self, x: f64, y: f64) -> bool {
        match self.cell_of(x, y) {
            Some((ix, iy)) => self.occupied[iy * self.width + ix],
            None => true,
        }
    }

    /// A lower bound of the distance from (x, y) to the nearest occupied area; 0
    /// outside the grid.
    #[inline]
    pub fn clearance_at(&self, x: f64, y: f64) -> f64 {
        match self.cell_of(x, y) {
            Some((ix, iy)) => (self.clearance_m[iy * self.width + ix] as f64 - self.resolution_m * FRAC_1_SQRT_2).max(0.0),
            None => 0.0,
        }
    }

    /// Whether a disc of `radius_m` at (x, y) overlaps no occupied cell (conservative).
    #[inline]
    pub fn disc_is_free(&self, x: f64, y: f64, radius_m: f64) -> bool {
        let (ox, oy) = self.origin_m;
        let (w, h) = (self.width as f64 * self.resolution_m, self.height as f64 * self.resolution_m);
        let inside = x - radius_m >= ox && y - radius_m >= oy && x + radius_m <= ox + w && y + radius_m <= oy + h;
        inside && self.clearance_at(x, y) >= radius_m
    }

    /// Distance along the ray from (x, y) at `angle_rad` to the first occupied cell,
    /// if one lies within `max_range_m` (Amanatides-Woo grid traversal). A ray that
    /// leaves the grid hits nothing.
    pub fn cast(&self, x: f64, y: f64, angle_rad: f64, max_range_m: f64) -> Option<f64> {
        let mut hit = None;
        walk_cells(
            (x - self.origin_m.0) / self.resolution_m,
            (y - self.origin_m.1) / self.resolution_m,
            angle_rad,
            max_range_m / self.resolution_m,
            |ix, iy, t| {
                if ix < 0 || iy < 0 || ix as usize >= self.width || iy as usize >= self.height {
                    return false;
                }
                if self.occupied[iy as usize * self.width + ix as usize] {
                    hit = Some(t * self.resolution_m);
                    return false;
                }
                true
            },
        );
        hit.filter(|&r| r <= max_range_m)
    }

    /// Whether the straight segment between two points crosses no occupied cell.
    pub fn line_of_sight(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        let d = (b.0 - a.0).hypot(b.1 - a.1);
        if d < 1e-9 {
            return !self.is_occupied(a.0, a.1);
        }
        self.cast(a.0, a.1, (b.1 - a.1).atan2(b.0 - a.0), d).is_none()
    }

    /// Free cells 4-connected to a free cell holding one of `seeds` (the floor the
    /// robots can see); true for those.
    pub fn reachable_free(&self, seeds: &[(f64, f64)]) -> Vec<bool> {
        let mut seen = vec![false; self.occupied.len()];
        let mut queue = std::collections::VecDeque::new();
        for &(x, y) in seeds {
            if let Some((ix, iy)) = self.cell_of(x, y) {
                let i = iy * self.width + ix;
                if !self.occupied[i] && !seen[i] {
                    seen[i] = true;
                    queue.push_back(i);
                }
            }
        }
        while let Some(i) = queue.pop_front() {
            let (ix, iy) = (i % self.width, i / self.width);
            let mut push = |j: usize| {
                if !self.occupied[j] && !seen[j] {
                    seen[j] = true;
                    queue.push_back(j);
                }
            };
            if ix > 0 {
                push(i - 1);
            }
            if ix + 1 < self.width {
                push(i + 1);
            }
            if iy > 0 {
                push(i - self.width);
            }
            if iy + 1 < self.height {
                push(i + self.width);
            }
        }
        seen
    }

    /// The truth map as occupancy probabilities (row 0 lowest y): occupied 1, free
    /// floor reachable from `seeds` 0, free cells nobody can reach (outside the
    /// building, closed rooms) NaN; occupied cells with no reachable neighbour
    /// (inside thick walls) stay 1.
    pub fn truth_probability(&self, seeds: &[(f64, f64)]) -> Vec<f32> {
        let reach = self.reachable_free(seeds);
        self.occupied
            .iter()
            .zip(&reach)
            .map(|(&occ, &r)| {
                if occ {
                    1.0
                } else if r {
                    0.0
                } else {
                    f32::NAN
                }
            })
            .collect()
    }

    /// Area of the free floor reachable from `seeds` (m²).
    pub fn free_area_m2(&self, seeds: &[(f64, f64)]) -> f64 {
        let n = self.reachable_free(seeds).iter().filter(|&&r| r).count();
        n as f64 * self.resolution_m * self.resolution_m
    }
}

/// Walks the cells a ray crosses, in grid units: from (gx, gy) at `angle_rad`, up to
/// `max_t` cells; `visit(ix, iy, t)` gets each cell and the distance t at which the
/// ray enters it, and returns false to stop.
pub(crate) fn walk_cells(gx: f64, gy: f64, angle_rad: f64, max_t: f64, mut visit: impl FnMut(i64, i64, f64) -> bool) {
    let (dy, dx) = angle_rad.sin_cos();
    let mut ix = gx.floor() as i64;
    let mut iy = gy.floor() as i64;
    let step_x: i64 = if dx > 0.0 { 1 } else { -1 };
    let step_y: i64 = if dy > 0.0 { 1 } else { -1 };
    let delta_x = if dx != 0.0 { 1.0 / dx.abs() } else { f64::INFINITY };
    let delta_y = if dy != 0.0 { 1.0 / dy.abs() } else { f64::INFINITY };
    let mut next_x = if dx > 0.0 {
        (ix as f64 + 1.0 - gx) * delta_x
    } else if dx < 0.0 {
        (gx - ix as f64) * delta_x
    } else {
        f64::INFINITY
    };
    let mut next_y = if dy > 0.0 {
        (iy as f64 + 1.0 - gy) * delta_y
    } else if dy < 0.0 {
        (gy - iy as f64) * delta_y
    } else {
        f64::INFINITY
    };
    let mut t = 0.0;
    loop {
        if !visit(ix, iy, t) {
            return;
        }
        if next_x < next_y {
            t = next_x;
            next_x += delta_x;
            ix += step_x;
        } else {
            t = next_y;
            next_y += delta_y;
            iy += step_y;
        }
        if t > max_t {
            return;
        }
    }
}

/// Distance from each cell centre to the nearest occupied cell centre, minus half a
/// cell diagonal (so: to the occupied area), in metres (Felzenszwalb-Huttenlocher
/// exact Euclidean distance transform, capped at 100 m).
fn clearance(width: usize, height: usize, occupied: &[bool], resolution_m: f64) -> Vec<f32> {
    const FAR: f64 = 1e12;
    let mut d2 = vec![FAR; width * height];
    for (v, &o) in d2.iter_mut().zip(occupied) {
        if o {
            *v = 0.0;
        }
    }
    let mut f = Vec::new();
    let mut out = Vec::new();
    // Columns, then rows.
    for ix in 0..width {
        f.clear();
        f.extend((0..height).map(|iy| d2[iy * width + ix]));
        edt_1d(&f, &mut out);
        for iy in 0..height {
            d2[iy * width + ix] = out[iy];
        }
    }
    for iy in 0..height {
        let row = &mut d2[iy * width..(iy + 1) * width];
        f.clear();
        f.extend_from_slice(row);
        edt_1d(&f, &mut out);
        row.copy_from_slice(&out);
    }
    d2.iter()
        .map(|&v| {
            if v == 0.0 {
                0.0
            } else {
                ((v.sqrt() * resolution_m - 0.5 * resolution_m * std::f64::consts::SQRT_2).clamp(0.0, 100.0)) as f32
            }
        })
        .collect()
}

/// 1D squared distance transform of a sampled function (lower envelope of parabolas).
fn edt_1d(f: &[f64], out: &mut Vec<f64>) {
    let n = f.len();
    out.clear();
    out.resize(n, 0.0);
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n + 1];
    let mut k = 0usize;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64)) / (2.0 * q as f64 - 2.0 * p as f64);
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0: replace the first parabola.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        let d = q as f64 - p as f64;
        *o = d * d + f[p];
    }
}

/// A floor plan being drawn into a grid.
struct Plan {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: (f64, f64),
    cells: Vec<bool>,
    half_wall_m: f64,
}

/// Margin of free cells around the building (outside the outer wall).
const MARGIN_M: f64 = 0.5;

impl Plan {
    fn new(p: &WorldConfig) -> Plan {
        let res = p.resolution_m;
        let width = ((p.width_m + 2.0 * MARGIN_M) / res).ceil() as usize;
        let height = ((p.height_m + 2.0 * MARGIN_M) / res).ceil() as usize;
        Plan {
            width,
            height,
            resolution_m: res,
            origin_m: (-MARGIN_M, -MARGIN_M),
            cells: vec![false; width * height],
            half_wall_m: 0.5 * p.wall_thickness_m,
        }
    }

    /// Sets the cells whose centres lie in the rectangle.
    fn fill(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, occupied: bool) {
        let to_ix = |x: f64, n: usize| ((x / self.resolution_m).round().max(0.0) as usize).min(n);
        let ix0 = to_ix(x0.min(x1) - self.origin_m.0, self.width);
        let ix1 = to_ix(x0.max(x1) - self.origin_m.0, self.width);
        let iy0 = to_ix(y0.min(y1) - self.origin_m.1, self.height);
        let iy1 = to_ix(y0.max(y1) - self.origin_m.1, self.height);
        for iy in iy0..iy1 {
            for ix in ix0..ix1 {
                self.cells[iy * self.width + ix] = occupied;
            }
        }
    }

    /// An axis-aligned wall along a segment.
    fn wall(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        let h = self.half_wall_m;
        self.fill(x0.min(x1) - h, y0.min(y1) - h, x0.max(x1) + h, y0.max(y1) + h, true);
    }

    /// A door: the gap [a, a + w] along a horizontal (y = c) or vertical (x = c) wall.
    fn door(&mut self, horizontal: bool, c: f64, a: f64, w: f64) {
        let h = self.half_wall_m + self.resolution_m;
        if horizontal {
            self.fill(a, c - h, a + w, c + h, false);
        } else {
            self.fill(c - h, a, c + h, a + w, false);
        }
    }

    fn box_at(&mut self, x: f64, y: f64, sx: f64, sy: f64) {
        self.fill(x - sx / 2.0, y - sy / 2.0, x + sx / 2.0, y + sy / 2.0, true);
    }

    fn lay_out(&mut self, p: &WorldConfig, rng: &mut Pcg64Mcg) {
        let (w, h) = (p.width_m, p.height_m);
        let (d, c) = (p.outer_room_depth_m, p.corridor_width_m);
        let door = p.door_width_m;
        // Outer wall and the corridor ring's outer wall.
        for (x0, y0, x1, y1) in [(0.0, 0.0, w, 0.0), (w, 0.0, w, h), (0.0, h, w, h), (0.0, 0.0, 0.0, h)] {
            self.wall(x0, y0, x1, y1);
        }
        self.wall(0.0, d, w, d);
        self.wall(0.0, h - d, w, h - d);
        self.wall(d, d, d, h - d);
        self.wall(w - d, d, w - d, h - d);
        // The inner block, inside the ring.
        let (ix0, iy0, ix1, iy1) = (d + c, d + c, w - d - c, h - d - c);
        self.wall(ix0, iy0, ix1, iy0);
        self.wall(ix0, iy1, ix1, iy1);
        self.wall(ix0, iy0, ix0, iy1);
        self.wall(ix1, iy0, ix1, iy1);

        let mut rooms: Vec<(f64, f64, f64, f64)> = Vec::new();
        // Bottom and top bands span the full width; their corner rooms must reach the
        // corridor (x in [d, w - d]) far enough for a door.
        for (y0, y1, door_y) in [(0.0, d, d), (h - d, h, h - d)] {
            let cuts = partition(rng, 0.0, w, p.room_width_min_m.max(d + door + 0.8), p);
            for pair in cuts.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                if a > 0.0 {
                    self.wall(a, y0, a, y1);
                }
                let lo = a.max(d) + 0.3;
                let hi = b.min(w - d) - 0.3 - door;
                self.door(true, door_y, place(rng, lo, hi), door);
                rooms.push((a, y0, b, y1));
            }
        }
        // Left and right bands, between the top and bottom bands.
        for (x0, x1, door_x) in [(0.0, d, d), (w - d, w, w - d)] {
            let cuts = partition(rng, d, h - d, p.room_width_min_m, p);
            for pair in cuts.windows(2) {
                let (a, b) = (pair[0], pair[1]);
                if a > d {
                    self.wall(x0, a, x1, a);
                }
                self.door(false, door_x, place(rng, a + 0.3, b - 0.3 - door), door);
                rooms.push((x0, a, x1, b));
            }
        }
        // Inner block: a cross corridor (optional), and two rows of rooms opening
        // onto the ring's long legs.
        let mid_y = 0.5 * (iy0 + iy1);
        let spans: Vec<(f64, f64)> = if p.cross_corridor {
            let xc = 0.5 * (ix0 + ix1);
            let (a, b) = (xc - c / 2.0, xc + c / 2.0);
            self.wall(a, iy0, a, iy1);
            self.wall(b, iy0, b, iy1);
            self.fill(
                a + self.half_wall_m,
                iy0 - self.half_wall_m - self.resolution_m,
                b - self.half_wall_m,
                iy1 + self.half_wall_m + self.resolution_m,
                false,
            );
            vec![(ix0, a), (b, ix1)]
        } else {
            vec![(ix0, ix1)]
        };
        for &(a0, a1) in &spans {
            self.wall(a0, mid_y, a1, mid_y);
            for (y0, y1, door_y) in [(iy0, mid_y, iy0), (mid_y, iy1, iy1)] {
                let cuts = partition(rng, a0, a1, p.room_width_min_m, p);
                for pair in cuts.windows(2) {
                    let (a, b) = (pair[0], pair[1]);
                    if a > a0 {
                        self.wall(a, y0, a, y1);
                    }
                    self.door(true, door_y, place(rng, a + 0.3, b - 0.3 - door), door);
                    rooms.push((a, y0, b, y1));
                }
            }
        }
        // Furniture: one box per room at most, 0.9 m clear of its walls so it never
        // closes a way through.
        for &(x0, y0, x1, y1) in &rooms {
            if !rng.gen_bool(p.furniture_probability) {
                continue;
            }
            let (sx, sy) = (rng.gen_range(0.4..1.0), rng.gen_range(0.4..1.0));
            let m = 0.9 + self.half_wall_m;
            let (lx, hx) = (x0 + m + sx / 2.0, x1 - m - sx / 2.0);
            let (ly, hy) = (y0 + m + sy / 2.0, y1 - m - sy / 2.0);
            if lx < hx && ly < hy {
                let (bx, by) = (rng.gen_range(lx..hx), rng.gen_range(ly..hy));
                self.box_at(bx, by, sx, sy);
            }
        }
    }

    fn into_world(self) -> Result<World, WorldError> {
        World::from_occupancy(self.width, self.height, self.cells, self.resolution_m, self.origin_m)
    }
}

/// Cut points a = c0 < c1 < ... < cn = b, pieces of room_width_min..max (the first
/// and last at least `end_min`; the last takes what is left), random.
fn partition(rng: &mut Pcg64Mcg, a: f64, b: f64, end_min: f64, p: &WorldConfig) -> Vec<f64> {
    let (lo, hi) = (p.room_width_min_m, p.room_width_max_m);
    let last_min = end_min.max(lo);
    let mut cuts = vec![a];
    let mut x = a;
    loop {
        let rest = b - x;
        if rest <= hi.max(last_min) {
            break;
        }
        let min_here = if cuts.len() == 1 { last_min } else { lo };
        let max_here = hi.max(min_here).min(rest - last_min);
        if max_here < min_here {
            break;
        }
        x += rng.gen_range(min_here..=max_here);
        cuts.push(x);
    }
    cuts.push(b);
    cuts
}

/// A uniform draw in [lo, hi], or the middle when the range is empty.
fn place(rng: &mut Pcg64Mcg, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.gen_range(lo..=hi)
    } else {
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn room(n: usize) -> World {
        // A closed n x n room of 0.1 m cells, walls one cell thick.
        let mut cells = vec![false; n * n];
        for i in 0..n {
            for j in [0, n - 1] {
                cells[i * n + j] = true;
                cells[j * n + i] = true;
            }
        }
        World::from_occupancy(n, n, cells, 0.1, (0.0, 0.0)).unwrap()
    }

    #[test]
    fn cast_hits_the_wall_at_the_right_range() {
        let w = room(100); // walls occupy [0, 0.1] and [9.9, 10]
        let r = w.cast(5.0, 5.0, 0.0, 20.0).unwrap();
        assert!((r - 4.9).abs() < 1e-9, "{r}");
        let r = w.cast(5.0, 5.0, std::f64::consts::PI, 20.0).unwrap();
        assert!((r - 4.9).abs() < 1e-9, "{r}");
        let r = w.cast(5.0, 5.0, std::f64::consts::FRAC_PI_2, 20.0).unwrap();
        assert!((r - 4.9).abs() < 1e-9, "{r}");
        // Diagonal to the corner region: x = 9.9 reached at 4.9 * sqrt 2.
        let r = w.cast(5.0, 5.0, std::f64::consts::FRAC_PI_4, 20.0).unwrap();
        assert!((r - 4.9 * std::f64::consts::SQRT_2).abs() < 1e-6, "{r}");
        // An oblique ray: exact intersection with x = 9.9.
        let a = 0.3f64;
        let r = w.cast(5.0, 5.0, a, 20.0).unwrap();
        assert!((r - 4.9 / a.cos()).abs() < 1e-9, "{r}");
        // Out of range.
        assert!(w.cast(5.0, 5.0, 0.0, 4.0).is_none());
        assert!(w.line_of_sight((1.0, 1.0), (8.0, 9.0)));
    }

    #[test]
    fn clearance_is_exact_in_a_room() {
        let w = room(100);
        // Distance from (5, 5) to the wall area (x <= 0.1) is 4.9, minus the cell's half diagonal.
        // The nearest wall area is y >= 9.9: 4.85 m; the bound is at most 0.15 m short.
        let c = w.clearance_at(5.05, 5.05);
        assert!(c <= 4.85 && c > 4.85 - 0.15, "{c}");
        assert!(w.disc_is_free(0.5, 5.0, 0.2));
        assert!(!w.disc_is_free(0.25, 5.0, 0.2));
        assert!(!w.disc_is_free(-1.0, 5.0, 0.2));
    }

    #[test]
    fn generated_world_is_large_connected_and_deterministic() {
        let p = WorldConfig::default();
        for seed in [1, 2, 3, 7] {
            let w = World::generate(seed, &p).unwrap();
            let corridor = (p.outer_room_depth_m + 1.0, p.outer_room_depth_m + 1.0);
            let area = w.free_area_m2(&[corridor]);
            assert!(area >= 600.0, "seed {seed}: {area} m²");
            // Every free cell inside the building is reachable from the corridor:
            // every room has a door.
            let reach = w.reachable_free(&[corridor]);
            let mut unreachable = 0;
            for iy in 0..w.height() {
                for ix in 0..w.width() {
                    let (x, y) = w.cell_centre(ix, iy);
                    let inside = x > 0.0 && y > 0.0 && x < p.width_m && y < p.height_m;
                    if inside && !w.cells()[iy * w.width() + ix] && !reach[iy * w.width() + ix] {
                        unreachable += 1;
                    }
                }
            }
            assert_eq!(unreachable, 0, "seed {seed}");
            // Reachable for a robot too: the planner grid connects every room (see nav tests).
        }
        let a = World::generate(5, &p).unwrap();
        let b = World::generate(5, &p).unwrap();
        let c = World::generate(6, &p).unwrap();
        assert_eq!(a.cells(), b.cells());
        assert_ne!(a.cells(), c.cells());
    }
}
