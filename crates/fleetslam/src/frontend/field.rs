//! The local map's field: for every cell near the map's surface, the score used by
//! the brute-force search and the nearest surface element used by the refinement.
//!
//! The surface is the map scans' end points joined into wall segments where
//! neighbours are close (see `segment_max_gap_m`); a distance to segments, unlike a
//! distance to samples, does not pull a new scan's points onto the old scan's
//! beams. Each cell keeps the element nearest to its centre, so a beam costs one
//! lookup in either stage: the score exp(-d²/2σ²) for the search, and the element's
//! line for an exact point-to-line residual in the refinement (as in PL-ICP, but
//! with the correspondence precomputed per cell).

/// The map surface element nearest to a cell, in world coordinates.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SurfaceElement {
    /// A point on the element (a segment's end, or a lone end point).
    pub x_m: f64,
    pub y_m: f64,
    /// The segment's unit normal; (0, 0) for a lone end point, which is matched
    /// point to point.
    pub normal_x: f64,
    pub normal_y: f64,
}

impl SurfaceElement {
    /// Signed point-to-line distance for a segment, or the distance for a point.
    #[inline]
    pub fn distance_m(&self, x_m: f64, y_m: f64) -> f64 {
        let (dx, dy) = (x_m - self.x_m, y_m - self.y_m);
        if self.normal_x == 0.0 && self.normal_y == 0.0 {
            dx.hypot(dy)
        } else {
            (self.normal_x * dx + self.normal_y * dy).abs()
        }
    }
}

/// Stored per cell, relative to the field's origin (f32 keeps the cell small; a
/// field spans tens of metres, so its error is a few micrometres).
#[derive(Clone, Copy, Debug, Default)]
struct Element {
    x: f32,
    y: f32,
    nx: f32,
    ny: f32,
}

/// Entries of the score table over d² in [0, max_distance²].
const SCORE_TABLE_SIZE: usize = 1024;

#[derive(Clone, Debug)]
pub struct SurfaceField {
    resolution_m: f64,
    inv_resolution: f64,
    max_distance_m: f64,
    max_distance2: f32,
    /// World position of cell (0, 0)'s lower-left corner.
    origin_x_m: f64,
    origin_y_m: f64,
    width: usize,
    height: usize,
    /// exp(-d²/2σ²) of the nearest element, 0 where none is within reach.
    score: Vec<f32>,
    /// Squared distance (m²) from the cell centre to its nearest element.
    distance2: Vec<f32>,
    nearest: Vec<Element>,
    /// exp(-d²/2σ²) tabulated over d², so stamping costs no exp().
    score_table: Vec<f32>,
    table_scale: f32,
}

impl SurfaceField {
    pub fn new(resolution_m: f64, max_distance_m: f64, score_sigma_m: f64) -> Self {
        let max_distance2 = (max_distance_m * max_distance_m) as f32;
        let table_scale = (SCORE_TABLE_SIZE - 1) as f32 / max_distance2.max(f32::MIN_POSITIVE);
        let score_table = (0..SCORE_TABLE_SIZE)
            .map(|i| {
                let d2 = i as f64 / f64::from(table_scale);
                (-d2 / (2.0 * score_sigma_m * score_sigma_m)).exp() as f32
            })
            .collect();
        SurfaceField {
            resolution_m,
            inv_resolution: 1.0 / resolution_m,
            max_distance_m,
            max_distance2,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            width: 0,
            height: 0,
            score: Vec::new(),
            distance2: Vec::new(),
            nearest: Vec::new(),
            score_table,
            table_scale,
        }
    }

    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn cell_count(&self) -> usize {
        self.width * self.height
    }

    /// World position of cell (0, 0)'s lower-left corner.
    pub fn origin_m(&self) -> (f64, f64) {
        (self.origin_x_m, self.origin_y_m)
    }

    /// The world rectangle covered: (x_min, y_min, x_max, y_max).
    pub fn bounds_m(&self) -> (f64, f64, f64, f64) {
        (
            self.origin_x_m,
            self.origin_y_m,
            self.origin_x_m + self.width as f64 * self.resolution_m,
            self.origin_y_m + self.height as f64 * self.resolution_m,
        )
    }

    /// Empties the field and lays it out over the given world rectangle (kept
    /// allocations are reused, so a rebuild allocates only when the field grows).
    pub fn reset(&mut self, x_min_m: f64, y_min_m: f64, x_max_m: f64, y_max_m: f64) {
        let ix0 = (x_min_m * self.inv_resolution).floor();
        let iy0 = (y_min_m * self.inv_resolution).floor();
        let ix1 = (x_max_m * self.inv_resolution).ceil();
        let iy1 = (y_max_m * self.inv_resolution).ceil();
        // Cell boundaries sit on multiples of the resolution, so fields built at
        // different times agree cell for cell.
        self.origin_x_m = ix0 * self.resolution_m;
        self.origin_y_m = iy0 * self.resolution_m;
        self.width = if ix1 > ix0 && ix1.is_finite() && ix0.is_finite() { (ix1 - ix0) as usize } else { 0 };
        self.height = if iy1 > iy0 && iy1.is_finite() && iy0.is_finite() { (iy1 - iy0) as usize } else { 0 };
        let n = self.width * self.height;
        self.score.clear();
        self.score.resize(n, 0.0);
        self.distance2.clear();
        self.distance2.resize(n, f32::INFINITY);
        self.nearest.clear();
        self.nearest.resize(n, Element::default());
    }

    /// Continuous cell coordinates of a world point.
    #[inline]
    fn to_cell_coords(&self, x_m: f64, y_m: f64) -> (f64, f64) {
        ((x_m - self.origin_x_m) * self.inv_resolution, (y_m - self.origin_y_m) * self.inv_resolution)
    }

    /// Index of the cell holding a world point, None outside the field.
    #[inline]
    pub fn cell_index(&self, x_m: f64, y_m: f64) -> Option<usize> {
        let (u, v) = self.to_cell_coords(x_m, y_m);
        if u >= 0.0 && v >= 0.0 {
            let (i, j) = (u as usize, v as usize);
            if i < self.width && j < self.height {
                return Some(j * self.width + i);
            }
        }
        None
    }

    /// Integer cell coordinates (may lie outside the field).
    #[inline]
    pub fn cell_of(&self, x_m: f64, y_m: f64) -> (i64, i64) {
        let (u, v) = self.to_cell_coords(x_m, y_m);
        (fast_floor(u), fast_floor(v))
    }

    /// The score array, row-major (row 0 = lowest y), for the brute-force search.
    #[inline]
    pub fn scores(&self) -> &[f32] {
        &self.score
    }

    /// Score of the cell holding a world point (0 outside the field).
    #[inline]
    pub fn score_at(&self, x_m: f64, y_m: f64) -> f32 {
        self.cell_index(x_m, y_m).map_or(0.0, |i| self.score[i])
    }

    /// The surface element nearest to the centre of the cell holding a world point.
    #[inline]
    pub fn nearest_at(&self, x_m: f64, y_m: f64) -> Option<SurfaceElement> {
        let i = self.cell_index(x_m, y_m)?;
        if !self.distance2[i].is_finite() {
            return None;
        }
        let e = self.nearest[i];
        Some(SurfaceElement {
            x_m: self.origin_x_m + f64::from(e.x),
            y_m: self.origin_y_m + f64::from(e.y),
            normal_x: f64::from(e.nx),
            normal_y: f64::from(e.ny),
        })
    }

    /// Cells (inclusive index ranges) within reach of a world rectangle, clipped.
    #[inline]
    fn reach(&self, x_lo: f64, y_lo: f64, x_hi: f64, y_hi: f64) -> Option<(usize, usize, usize, usize)> {
        let r = self.max_distance_m;
        let (u0, v0) = self.to_cell_coords(x_lo - r, y_lo - r);
        let (u1, v1) = self.to_cell_coords(x_hi + r, y_hi + r);
        if self.width == 0 || self.height == 0 || u1 < 0.0 || v1 < 0.0 {
            return None;
        }
        let (w, h) = (self.width as f64, self.height as f64);
        if u0 >= w || v0 >= h {
            return None;
        }
        Some((u0.max(0.0) as usize, v0.max(0.0) as usize, (u1.min(w - 1.0)) as usize, (v1.min(h - 1.0)) as usize))
    }

    #[inline]
    fn offer(&mut self, index: usize, d2: f32, element: Element) {
        if d2 < self.distance2[index] && d2 <= self.max_distance2 {
            self.distance2[index] = d2;
            self.nearest[index] = element;
            let k = ((d2 * self.table_scale) as usize).min(SCORE_TABLE_SIZE - 1);
            self.score[index] = self.score_table[k];
        }
    }

    /// Adds a wall segment from a to b (world coordinates).
    pub fn stamp_segment(&mut self, a: (f64, f64), b: (f64, f64)) {
        let (ax, ay) = (a.0 - self.origin_x_m, a.1 - self.origin_y_m);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let length2 = dx * dx + dy * dy;
        if length2 < 1e-12 {
            self.stamp_point(a);
            return;
        }
        let Some((i0, j0, i1, j1)) = self.reach(a.0.min(b.0), a.1.min(b.1), a.0.max(b.0), a.1.max(b.1)) else {
            return;
        };
        let length = length2.sqrt();
        let element = Element { x: ax as f32, y: ay as f32, nx: (-dy / length) as f32, ny: (dx / length) as f32 };
        let (ax, ay, dx, dy) = (ax as f32, ay as f32, dx as f32, dy as f32);
        let inv_length2 = 1.0 / length2 as f32;
        let res = self.resolution_m as f32;
        for j in j0..=j1 {
            let cy = (j as f32 + 0.5) * res - ay;
            let row = j * self.width;
            for i in i0..=i1 {
                let cx = (i as f32 + 0.5) * res - ax;
                let t = ((cx * dx + cy * dy) * inv_length2).clamp(0.0, 1.0);
                let (ex, ey) = (cx - t * dx, cy - t * dy);
                self.offer(row + i, ex * ex + ey * ey, element);
            }
        }
    }

    /// Adds a lone end point (no neighbour close enough to make a segment).
    pub fn stamp_point(&mut self, a: (f64, f64)) {
        let Some((i0, j0, i1, j1)) = self.reach(a.0, a.1, a.0, a.1) else {
            return;
        };
        let (ax, ay) = ((a.0 - self.origin_x_m) as f32, (a.1 - self.origin_y_m) as f32);
        let element = Element { x: ax, y: ay, nx: 0.0, ny: 0.0 };
        let res = self.resolution_m as f32;
        for j in j0..=j1 {
            let cy = (j as f32 + 0.5) * res - ay;
            let row = j * self.width;
            for i in i0..=i1 {
                let cx = (i as f32 + 0.5) * res - ax;
                self.offer(row + i, cx * cx + cy * cy, element);
            }
        }
    }

    /// Stamps a scan's end points (world frame, in beam order); neighbours closer
    /// than `max_gap_m` become segments, the rest lone points.
    pub fn stamp_polyline(&mut self, points_world: &[(f64, f64)], max_gap_m: f64) {
        let max_gap2 = max_gap_m * max_gap_m;
        let mut joined_to_previous = false;
        for (k, &p) in points_world.iter().enumerate() {
            let joined_to_next = points_world.get(k + 1).is_some_and(|q| {
                let (dx, dy) = (q.0 - p.0, q.1 - p.1);
                dx * dx + dy * dy <= max_gap2
            });
            if joined_to_next {
                if let Some(&q) = points_world.get(k + 1) {
                    self.stamp_segment(p, q);
                }
            } else if !joined_to_previous {
                self.stamp_point(p);
            }
            joined_to_previous = joined_to_next;
        }
    }
}

/// `floor` without the libm call that `f64::floor` becomes on baseline x86-64 (it
/// is a tenth of the search's time there); saturates like `as` for huge values.
#[inline]
fn fast_floor(u: f64) -> i64 {
    let i = u as i64;
    if (i as f64) > u {
        i - 1
    } else {
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_floor_is_floor() {
        for u in [-2.5, -2.0, -1.0000001, -0.5, -0.0, 0.0, 0.3, 1.0, 1.9999, 1e12, -1e12] {
            assert_eq!(fast_floor(u), u.floor() as i64, "{u}");
        }
    }

    #[test]
    fn a_segment_gives_exact_line_distances() {
        let mut f = SurfaceField::new(0.05, 0.25, 0.05);
        f.reset(-1.0, -1.0, 1.0, 1.0);
        f.stamp_segment((0.3, -0.5), (0.3, 0.5));
        // Points off the wall by a sub-cell amount: the element gives the exact distance.
        for &(x, y) in &[(0.31, 0.0), (0.27, 0.2), (0.4, -0.3)] {
            let e = f.nearest_at(x, y);
            assert!(e.is_some_and(|e| (e.distance_m(x, y) - (x - 0.3f64).abs()).abs() < 1e-5), "{x} {y}");
        }
        assert!(f.score_at(0.31, 0.0) > 0.8, "a cell centre 0.025 m off the wall");
        assert!(f.score_at(0.45, 0.0) < f.score_at(0.35, 0.0));
        assert_eq!(f.score_at(0.9, 0.0), 0.0, "beyond reach");
        assert!(f.nearest_at(0.9, 0.0).is_none());
        assert!(f.nearest_at(5.0, 0.0).is_none(), "outside the field");
    }

    #[test]
    fn polyline_joins_close_neighbours_only() {
        let mut f = SurfaceField::new(0.05, 0.25, 0.05);
        f.reset(-2.0, -2.0, 2.0, 2.0);
        // Two points 0.1 m apart (joined) and a third 1 m away (lone).
        f.stamp_polyline(&[(0.0, 0.0), (0.1, 0.0), (1.1, 0.0)], 0.25);
        let mid = f.nearest_at(0.05, 0.02);
        assert!(mid.is_some_and(|e| e.normal_x.abs() + e.normal_y.abs() > 0.5), "segment");
        let lone = f.nearest_at(1.1, 0.02);
        assert!(lone.is_some_and(|e| e.normal_x == 0.0 && e.normal_y == 0.0), "lone point");
        // Nothing between the pair and the lone point.
        assert!(f.nearest_at(0.6, 0.0).is_none());
    }
}
