//! The best particle's map drawn with whole beams along its path, kept between
//! calls.
//!
//! The particles' own maps may hold only the beams' end points (`[grid]
//! particle_free_m`, the paper's approximation); the map a user looks at is drawn
//! anew along the best particle's path. Drawing the whole history every time costs
//! O(run length), so the drawing is kept: when the best particle of the next call
//! descends from the one drawn (its path passes through the nodes drawn last), only
//! the updates since are drawn; otherwise it starts over.

use crate::filter::{Particle, PathNode};
use crate::geometry::Pose2;
use crate::grid::TiledGrid;
use std::sync::Arc;

#[derive(Debug)]
pub struct DrawnMap {
    grid: TiledGrid,
    /// Updates drawn so far (a prefix of the filter's updates).
    drawn: usize,
    /// Each instance's path node drawn last.
    tips: Vec<Option<Arc<PathNode>>>,
    /// Each instance's pose after the updates drawn (None before its first).
    now: Vec<Option<Pose2>>,
}

impl DrawnMap {
    pub fn new(empty: TiledGrid) -> Self {
        DrawnMap { grid: empty, drawn: 0, tips: Vec::new(), now: Vec::new() }
    }

    /// Brings the drawing up to the filter's `updates` updates along `best`'s paths
    /// and returns it. `instance(u)` is the instance that update u moved; `draw(grid,
    /// u, tag, pose, now)` adds update u's scan (its path node's tag) at `pose`, with
    /// every instance's pose at that moment in `now`. `empty` is a fresh grid.
    pub fn catch_up(
        &mut self,
        empty: impl Fn() -> TiledGrid,
        updates: usize,
        instance: impl Fn(usize) -> usize,
        best: &Particle,
        mut draw: impl FnMut(&mut TiledGrid, usize, u32, &Pose2, &[Option<Pose2>]),
    ) -> &TiledGrid {
        let n = best.instances.len();
        let new_nodes = |from: usize, tips: &[Option<Arc<PathNode>>]| -> Option<Vec<Vec<(u32, Pose2)>>> {
            let mut counts = vec![0usize; n];
            for u in from..updates {
                *counts.get_mut(instance(u))? += 1;
            }
            let mut out = Vec::with_capacity(n);
            for (k, robot) in best.instances.iter().enumerate() {
                let mut node = robot.path.clone();
                let mut list = Vec::with_capacity(counts[k]);
                for _ in 0..counts[k] {
                    let nd = node?;
                    list.push((nd.tag, nd.pose));
                    node = nd.parent.clone();
                }
                let then = tips.get(k).cloned().flatten();
                let same = match (&node, &then) {
                    (Some(a), Some(b)) => Arc::ptr_eq(a, b),
                    (None, None) => true,
                    _ => false,
                };
                if !same {
                    return None;
                }
                list.reverse();
                out.push(list);
            }
            Some(out)
        };
        let fresh = match (self.drawn <= updates).then(|| new_nodes(self.drawn, &self.tips)).flatten() {
            Some(nodes) => nodes,
            None => {
                *self = DrawnMap::new(empty());
                new_nodes(0, &[]).unwrap_or_default()
            }
        };
        self.now.resize(n, None);
        let mut taken = vec![0usize; n];
        for u in self.drawn..updates {
            let k = instance(u);
            let Some(&(tag, pose)) = fresh.get(k).and_then(|list| list.get(taken[k])) else { continue };
            taken[k] += 1;
            self.now[k] = Some(pose);
            draw(&mut self.grid, u, tag, &pose, &self.now);
        }
        self.drawn = updates;
        self.tips = best.instances.iter().map(|i| i.path.clone()).collect();
        &self.grid
    }
}
