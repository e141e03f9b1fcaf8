//! Planning: a coarse grid where a robot's centre may stand, each robot's knowledge
//! of the world (from its own scans), Dijkstra to a frontier or a point, and the
//! default start poses.

use super::world::{walk_cells, World};
use crate::geometry::Pose2;
use rand::Rng;
use rand_pcg::Pcg64Mcg;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

/// Cost of a straight and a diagonal step (Dijkstra on integers is deterministic).
const STRAIGHT: u32 = 10;
const DIAGONAL: u32 = 14;

/// The coarse grid: `free` where a robot's disc (plus the safety margin) fits in the
/// true world. Acting on it stands in for a robot's local obstacle avoidance.
#[derive(Clone, Debug)]
pub struct NavGrid {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    pub origin_m: (f64, f64),
    pub free: Vec<bool>,
    /// Clearance from walls at each cell centre (m), for choosing start poses.
    pub clearance_m: Vec<f32>,
}

impl NavGrid {
    pub fn new(world: &World, resolution_m: f64, robot_radius_m: f64, margin_m: f64) -> NavGrid {
        let (ox, oy) = world.origin_m();
        let w_m = world.width() as f64 * world.resolution_m();
        let h_m = world.height() as f64 * world.resolution_m();
        let width = (w_m / resolution_m).floor().max(1.0) as usize;
        let height = (h_m / resolution_m).floor().max(1.0) as usize;
        let mut free = vec![false; width * height];
        let mut clearance_m = vec![0.0f32; width * height];
        for iy in 0..height {
            for ix in 0..width {
                let (x, y) = (ox + (ix as f64 + 0.5) * resolution_m, oy + (iy as f64 + 0.5) * resolution_m);
                // Any point of the cell is within half a diagonal of its centre.
                let c = world.clearance_at(x, y) - resolution_m * std::f64::consts::FRAC_1_SQRT_2;
                // The grid's edge counts as a wall.
                let edge = (x - ox).min(y - oy).min(ox + w_m - x).min(oy + h_m - y) - 0.5 * resolution_m;
                let c = c.min(edge);
                clearance_m[iy * width + ix] = c.max(0.0) as f32;
                free[iy * width + ix] = c >= robot_radius_m + margin_m;
            }
        }
        NavGrid { width, height, resolution_m, origin_m: (ox, oy), free, clearance_m }
    }

    #[inline]
    pub fn index_of(&self, x: f64, y: f64) -> Option<usize> {
        let gx = ((x - self.origin_m.0) / self.resolution_m).floor();
        let gy = ((y - self.origin_m.1) / self.resolution_m).floor();
        if gx >= 0.0 && gy >= 0.0 && (gx as usize) < self.width && (gy as usize) < self.height {
            Some(gy as usize * self.width + gx as usize)
        } else {
            None
        }
    }

    #[inline]
    pub fn centre(&self, i: usize) -> (f64, f64) {
        let (ix, iy) = (i % self.width, i / self.width);
        (self.origin_m.0 + (ix as f64 + 0.5) * self.resolution_m, self.origin_m.1 + (iy as f64 + 0.5) * self.resolution_m)
    }

    /// Whether a robot can drive the straight segment (samples every half cell).
    pub fn segment_free(&self, a: (f64, f64), b: (f64, f64)) -> bool {
        let d = (b.0 - a.0).hypot(b.1 - a.1);
        let n = (d / (0.5 * self.resolution_m)).ceil().max(1.0) as usize;
        (1..=n).all(|k| {
            let f = k as f64 / n as f64;
            self.index_of(a.0 + f * (b.0 - a.0), a.1 + f * (b.1 - a.1)).is_some_and(|i| self.free[i])
        })
    }

    /// The 8 neighbours of a cell that exist, with their step costs; diagonals only
    /// where both orthogonal cells pass (no cutting corners).
    fn neighbours(&self, i: usize, passable: &impl Fn(usize) -> bool, out: &mut Vec<(usize, u32)>) {
        out.clear();
        let (ix, iy) = ((i % self.width) as i64, (i / self.width) as i64);
        let (w, h) = (self.width as i64, self.height as i64);
        let at = |dx: i64, dy: i64| -> Option<usize> {
            let (x, y) = (ix + dx, iy + dy);
            (x >= 0 && y >= 0 && x < w && y < h).then(|| (y * w + x) as usize)
        };
        let mut ok = [false; 4];
        for (k, (dx, dy)) in [(1, 0), (-1, 0), (0, 1), (0, -1)].into_iter().enumerate() {
            if let Some(j) = at(dx, dy) {
                if passable(j) {
                    ok[k] = true;
                    out.push((j, STRAIGHT));
                }
            }
        }
        for (dx, dy, a, b) in [(1, 1, 0, 2), (1, -1, 0, 3), (-1, 1, 1, 2), (-1, -1, 1, 3)] {
            if ok[a] && ok[b] {
                if let Some(j) = at(dx, dy) {
                    if passable(j) {
                        out.push((j, DIAGONAL));
                    }
                }
            }
        }
    }
}

/// What a robot knows of the world, from its own scans at its true pose.
#[derive(Clone, Debug)]
pub struct Knowledge {
    state: Vec<u8>,
}

pub const UNKNOWN: u8 = 0;
pub const FREE: u8 = 1;
pub const OCCUPIED: u8 = 2;

impl Knowledge {
    pub fn new(nav: &NavGrid) -> Knowledge {
        Knowledge { state: vec![UNKNOWN; nav.width * nav.height] }
    }

    #[inline]
    pub fn state(&self, i: usize) -> u8 {
        self.state[i]
    }

    /// Marks the cells one beam crossed free and, for a wall return within
    /// `sensing_range_m`, its end cell occupied. Occupied stays occupied.
    pub fn add_beam(
        &mut self,
        nav: &NavGrid,
        from: (f64, f64),
        angle_rad: f64,
        range_m: f64,
        wall_hit: bool,
        sensing_range_m: f64,
    ) {
        let reach_m = range_m.min(sensing_range_m);
        let hit = wall_hit && range_m <= sensing_range_m;
        let gx = (from.0 - nav.origin_m.0) / nav.resolution_m;
        let gy = (from.1 - nav.origin_m.1) / nav.resolution_m;
        let end_t = reach_m / nav.resolution_m;
        let (w, h) = (nav.width as i64, nav.height as i64);
        let state = &mut self.state;
        walk_cells(gx, gy, angle_rad, end_t, |ix, iy, t| {
            if ix < 0 || iy < 0 || ix >= w || iy >= h {
                return false;
            }
            let i = (iy * w + ix) as usize;
            if hit && t + 1e-9 >= end_t - 1e-6 {
                return false;
            }
            if state[i] == UNKNOWN {
                state[i] = FREE;
            }
            true
        });
        if hit {
            let (s, c) = angle_rad.sin_cos();
            if let Some(i) = nav.index_of(from.0 + c * (range_m + 1e-6), from.1 + s * (range_m + 1e-6)) {
                state[i] = OCCUPIED;
            }
        }
    }

    /// Known free, drivable, with at least two unknown cells among its 8 neighbours
    /// (one alone is a gap between far beams, not a frontier).
    pub fn is_frontier(&self, nav: &NavGrid, i: usize) -> bool {
        if self.state[i] != FREE || !nav.free[i] {
            return false;
        }
        let (ix, iy) = ((i % nav.width) as i64, (i / nav.width) as i64);
        let mut unknown = 0;
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                let (x, y) = (ix + dx, iy + dy);
                let inside = x >= 0 && y >= 0 && x < nav.width as i64 && y < nav.height as i64;
                if (dx, dy) != (0, 0) && inside && self.state[(y * nav.width as i64 + x) as usize] == UNKNOWN {
                    unknown += 1;
                }
            }
        }
        unknown >= 2
    }

    pub fn known_cells(&self) -> usize {
        self.state.iter().filter(|&&s| s != UNKNOWN).count()
    }
}

/// What a search does after settling a cell.
pub enum Flow {
    Continue,
    Stop,
}

/// Dijkstra over the coarse grid, with its buffers kept between searches.
#[derive(Debug, Default)]
pub struct Planner {
    cost: Vec<u32>,
    parent: Vec<u32>,
    seen: Vec<u32>,
    generation: u32,
    heap: BinaryHeap<Reverse<(u32, u32)>>,
    neighbours: Vec<(usize, u32)>,
}

impl Planner {
    /// Settles cells in order of path cost from `start` (which need not pass),
    /// calling `settle(cell, cost_m)` for each.
    pub fn search(
        &mut self,
        nav: &NavGrid,
        start: usize,
        passable: impl Fn(usize) -> bool,
        mut settle: impl FnMut(usize, f64) -> Flow,
    ) {
        let n = nav.width * nav.height;
        if self.seen.len() != n {
            self.cost = vec![u32::MAX; n];
            self.parent = vec![u32::MAX; n];
            self.seen = vec![0; n];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.seen.iter_mut().for_each(|s| *s = 0);
            self.generation = 1;
        }
        let g = self.generation;
        self.heap.clear();
        self.seen[start] = g;
        self.cost[start] = 0;
        self.parent[start] = start as u32;
        self.heap.push(Reverse((0, start as u32)));
        let mut neighbours = std::mem::take(&mut self.neighbours);
        let to_m = nav.resolution_m / STRAIGHT as f64;
        while let Some(Reverse((c, i))) = self.heap.pop() {
            let i = i as usize;
            if c > self.cost[i] {
                continue;
            }
            if let Flow::Stop = settle(i, c as f64 * to_m) {
                break;
            }
            nav.neighbours(i, &passable, &mut neighbours);
            for &(j, step) in &neighbours {
                let cj = c + step;
                if self.seen[j] != g || cj < self.cost[j] {
                    self.seen[j] = g;
                    self.cost[j] = cj;
                    self.parent[j] = i as u32;
                    self.heap.push(Reverse((cj, j as u32)));
                }
            }
        }
        self.neighbours = neighbours;
    }

    /// The cells from the last search's start to `goal` (which it must have reached).
    pub fn path_to(&self, goal: usize) -> Vec<usize> {
        let mut path = vec![goal];
        let mut i = goal;
        while self.parent[i] as usize != i && path.len() <= self.parent.len() {
            i = self.parent[i] as usize;
            path.push(i);
        }
        path.reverse();
        path
    }
}

/// Breadth-first step distances over `free` cells from `sources` (u32::MAX unreached).
fn bfs(nav: &NavGrid, sources: &[usize]) -> Vec<u32> {
    let mut d = vec![u32::MAX; nav.free.len()];
    let mut q = VecDeque::new();
    for &s in sources {
        d[s] = 0;
        q.push_back(s);
    }
    while let Some(i) = q.pop_front() {
        let (ix, iy) = (i % nav.width, i / nav.width);
        let next = [
            (ix + 1 < nav.width).then(|| i + 1),
            (ix > 0).then(|| i - 1),
            (iy + 1 < nav.height).then(|| i + nav.width),
            (iy > 0).then(|| i - nav.width),
        ];
        for j in next.into_iter().flatten() {
            if nav.free[j] && d[j] == u32::MAX {
                d[j] = d[i] + 1;
                q.push_back(j);
            }
        }
    }
    d
}

/// The free cells of the largest 4-connected region of the grid.
pub fn largest_region(nav: &NavGrid) -> Vec<bool> {
    let mut label = vec![u32::MAX; nav.free.len()];
    let mut best: Option<(usize, usize)> = None; // (size, seed)
    for s in 0..nav.free.len() {
        if !nav.free[s] || label[s] != u32::MAX {
            continue;
        }
        let d = bfs(nav, &[s]);
        let mut size = 0;
        for (l, &v) in label.iter_mut().zip(&d) {
            if v != u32::MAX {
                *l = s as u32;
                size += 1;
            }
        }
        if best.is_none() || best.is_some_and(|(b, _)| size > b) {
            best = Some((size, s));
        }
    }
    match best {
        Some((_, s)) => label.iter().map(|&l| l == s as u32).collect(),
        None => vec![false; nav.free.len()],
    }
}

/// A robot's start pose and the site (pair) it belongs to.
#[derive(Clone, Copy, Debug)]
pub struct Start {
    pub pose: Pose2,
    pub group: usize,
}

/// Default starts: two pairs at far-apart places (then singles), pair members
/// 1-1.5 m apart in sight of each other, headings at random. Sites are chosen by
/// farthest-point sampling of path distance over the largest drivable region,
/// among cells at least `open_m` from walls.
pub fn default_starts(
    world: &World,
    nav: &NavGrid,
    robots: usize,
    open_m: f64,
    radius_m: f64,
    rng: &mut Pcg64Mcg,
) -> Result<Vec<Start>, String> {
    let region = largest_region(nav);
    let open: Vec<usize> = (0..nav.free.len()).filter(|&i| region[i] && nav.clearance_m[i] as f64 >= open_m).collect();
    if open.is_empty() {
        return Err(format!("no place in the world with {open_m:.2} m clearance for a robot to start"));
    }
    let pairs = if robots >= 4 { 2 } else { robots / 2 };
    let sites = pairs + (robots - 2 * pairs);
    // Farthest-point sampling; the first site is the end of a double sweep.
    let from_first = bfs(nav, &[open[0]]);
    let farthest = |d: &[u32]| open.iter().copied().filter(|&i| d[i] != u32::MAX).max_by_key(|&i| (d[i], Reverse(i)));
    let mut chosen = vec![farthest(&from_first).unwrap_or(open[0])];
    let mut min_d = bfs(nav, &chosen);
    while chosen.len() < sites {
        let Some(next) = farthest(&min_d) else { break };
        if min_d[next] == 0 {
            break; // every open cell is taken
        }
        chosen.push(next);
        let d = bfs(nav, &[next]);
        for (m, v) in min_d.iter_mut().zip(d) {
            *m = (*m).min(v);
        }
    }
    let mut starts = Vec::with_capacity(robots);
    for (site, &cell) in chosen.iter().enumerate() {
        let a = nav.centre(cell);
        let mut place = |p: (f64, f64), starts: &mut Vec<Start>| {
            starts.push(Start {
                pose: Pose2::new(p.0, p.1, rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI)),
                group: site,
            });
        };
        place(a, &mut starts);
        if site < pairs {
            // The partner: an open cell 1-1.5 m away in sight, nearest to 1.2 m.
            let partner = open
                .iter()
                .copied()
                .map(|i| (i, nav.centre(i)))
                .filter(|&(_, p)| {
                    let d = (p.0 - a.0).hypot(p.1 - a.1);
                    (1.0..=1.5).contains(&d) && world.line_of_sight(a, p) && nav.segment_free(a, p)
                })
                .min_by(|x, y| {
                    let dx = ((x.1 .0 - a.0).hypot(x.1 .1 - a.1) - 1.2).abs();
                    let dy = ((y.1 .0 - a.0).hypot(y.1 .1 - a.1) - 1.2).abs();
                    dx.total_cmp(&dy).then(x.0.cmp(&y.0))
                });
            match partner {
                Some((_, p)) => place(p, &mut starts),
                None => return Err("no room for a robot's partner 1-1.5 m away in sight".into()),
            }
        }
    }
    // Fill up (tiny worlds): any open cell clear of the others.
    let mut k = 0;
    while starts.len() < robots && k < open.len() {
        let p = nav.centre(open[k]);
        if starts.iter().all(|s| (s.pose.x - p.0).hypot(s.pose.y - p.1) > 2.0 * radius_m + 0.3) {
            starts.push(Start { pose: Pose2::new(p.0, p.1, 0.0), group: chosen.len() + starts.len() });
        }
        k += 1;
    }
    if starts.len() < robots {
        return Err(format!("the world has room for only {} of {robots} robots", starts.len()));
    }
    Ok(starts)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::sim::config::WorldConfig;

    #[test]
    fn every_room_of_a_generated_world_is_reachable_by_a_robot() {
        let p = WorldConfig::default();
        let world = World::generate(3, &p).unwrap();
        let nav = NavGrid::new(&world, 0.1, 0.2, 0.1);
        let region = largest_region(&nav);
        let free = nav.free.iter().filter(|&&f| f).count();
        let reached = region.iter().filter(|&&r| r).count();
        // Everything drivable is one region (no room is cut off by a narrow door).
        assert_eq!(free, reached);
        assert!(reached as f64 * 0.01 > 350.0, "{}", reached as f64 * 0.01);
    }

    #[test]
    fn planner_finds_shortest_paths_around_walls() {
        let p = WorldConfig::default();
        let world = World::generate(1, &p).unwrap();
        let nav = NavGrid::new(&world, 0.1, 0.2, 0.1);
        let mut planner = Planner::default();
        let a = nav.index_of(5.5, 5.5).unwrap();
        let b = nav.index_of(30.5, 16.5).unwrap();
        assert!(nav.free[a] && nav.free[b]);
        let mut found = None;
        planner.search(
            &nav,
            a,
            |i| nav.free[i],
            |i, c| {
                if i == b {
                    found = Some(c);
                    Flow::Stop
                } else {
                    Flow::Continue
                }
            },
        );
        let c = found.unwrap();
        let path = planner.path_to(b);
        assert_eq!((path[0], *path.last().unwrap()), (a, b));
        assert!(path.iter().all(|&i| nav.free[i]));
        // At least the straight distance, and not absurdly longer along the ring.
        assert!(c >= 25.0f64.hypot(11.0) && c < 25.0 + 11.0 + 3.0, "{c}");
    }

    #[test]
    fn knowledge_marks_free_and_occupied_and_frontiers() {
        let p = WorldConfig::default();
        let world = World::generate(1, &p).unwrap();
        let nav = NavGrid::new(&world, 0.1, 0.2, 0.1);
        let mut k = Knowledge::new(&nav);
        let from = (10.0, 5.5);
        let r = world.cast(from.0, from.1, 0.0, 50.0).unwrap();
        k.add_beam(&nav, from, 0.0, r, true, 30.0);
        let hit = nav.index_of(from.0 + r + 0.01, from.1).unwrap();
        assert_eq!(k.state(hit), OCCUPIED);
        assert_eq!(k.state(nav.index_of(from.0 + r - 0.15, from.1).unwrap()), FREE);
        assert_eq!(k.state(nav.index_of(from.0 + 0.5, from.1 + 0.5).unwrap()), UNKNOWN);
        // A single beam's cells border unknown on both sides: frontiers (where drivable).
        let mid = nav.index_of(from.0 + 1.0, from.1).unwrap();
        assert!(k.is_frontier(&nav, mid));
    }
}
