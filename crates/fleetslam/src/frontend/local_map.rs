//! The bounded local map: the last few scans that joined it ("keyscans"), each kept
//! as end points in lodometry's world frame, and the field built from them.
//!
//! Bounded in count (`max_keyscans`), space (`max_keyscan_distance_m` from the
//! current pose) and time (`max_keyscan_age_secs`), as the paper's local map is
//! "strictly local (both spatially and temporally)" (section IV-A). The field is
//! updated incrementally: a new keyscan is stamped into it (a cell keeps its nearest
//! element, so adding is a min), but removal is not incremental, so scans leave in
//! batches: when the map is full, the oldest leave until `rebuild_batch_keyscans`
//! places are free, and the field is rebuilt from the rest. A full rebuild thus
//! happens once per that many insertions, and every insertion costs at most one
//! keyscan's stamping plus a share of one rebuild, whatever the log's length.

use super::config::LodometryConfig;
use super::field::SurfaceField;
use crate::geometry::Pose2;
use std::collections::VecDeque;

/// A scan that joined the local map.
#[derive(Clone, Debug)]
pub struct Keyscan {
    pub stamp_secs: f64,
    /// The lodometric pose the scan was fitted at.
    pub world_from_robot: Pose2,
    /// End points in lodometry's world frame, in beam order.
    pub points_world: Vec<(f64, f64)>,
}

/// A new keyscan with more than this fraction of its end points outside the field
/// (but within `field_half_size_m` of the pose) makes the field be laid out anew.
const MAX_OUTSIDE_FRACTION: f64 = 0.05;

#[derive(Clone, Debug)]
pub struct LocalMap {
    config: LodometryConfig,
    keyscans: VecDeque<Keyscan>,
    field: SurfaceField,
    /// Latest stamp seen (stamps are not monotonic in every log).
    newest_stamp_secs: f64,
    rebuilds: usize,
}

impl LocalMap {
    pub fn new(config: &LodometryConfig) -> Self {
        LocalMap {
            config: config.clone(),
            keyscans: VecDeque::new(),
            field: SurfaceField::new(config.resolution_m, config.field_max_distance_m, config.score_sigma_m),
            newest_stamp_secs: f64::NEG_INFINITY,
            rebuilds: 0,
        }
    }

    pub fn field(&self) -> &SurfaceField {
        &self.field
    }

    /// Number of keyscans held.
    pub fn len(&self) -> usize {
        self.keyscans.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keyscans.is_empty()
    }

    /// End points held over all keyscans.
    pub fn point_count(&self) -> usize {
        self.keyscans.iter().map(|k| k.points_world.len()).sum()
    }

    pub fn keyscans(&self) -> impl Iterator<Item = &Keyscan> {
        self.keyscans.iter()
    }

    /// Pose of the newest keyscan.
    pub fn last_keyscan_pose(&self) -> Option<Pose2> {
        self.keyscans.back().map(|k| k.world_from_robot)
    }

    /// Full rebuilds of the field so far.
    pub fn rebuilds(&self) -> usize {
        self.rebuilds
    }

    /// Drops every keyscan (the robot is lost; the map starts afresh).
    pub fn clear(&mut self) {
        self.keyscans.clear();
        self.field.reset(0.0, 0.0, 0.0, 0.0);
    }

    /// Adds a scan fitted at `world_from_robot`; returns whether the field was
    /// rebuilt (rather than updated in place).
    pub fn insert(&mut self, stamp_secs: f64, world_from_robot: &Pose2, points_in_robot: &[(f64, f64)]) -> bool {
        let to_world = world_from_robot.transform();
        let points_world: Vec<(f64, f64)> = points_in_robot.iter().map(|&(x, y)| to_world.apply(x, y)).collect();
        if stamp_secs.is_finite() {
            self.newest_stamp_secs = self.newest_stamp_secs.max(stamp_secs);
        }
        let full = self.keyscans.len() >= self.config.max_keyscans;
        let outside = self.outside_fraction(world_from_robot, &points_world) > MAX_OUTSIDE_FRACTION;
        if full {
            let keep = self.config.max_keyscans.saturating_sub(self.config.rebuild_batch_keyscans);
            while self.keyscans.len() > keep {
                self.keyscans.pop_front();
            }
        }
        self.keyscans.push_back(Keyscan { stamp_secs, world_from_robot: *world_from_robot, points_world });
        if full || outside || self.field.cell_count() == 0 {
            self.rebuild(world_from_robot);
            true
        } else {
            if let Some(k) = self.keyscans.back() {
                self.field.stamp_polyline(&k.points_world, self.config.segment_max_gap_m);
            }
            false
        }
    }

    /// Fraction of the points that would land outside the field although a field
    /// laid out at this pose could hold them.
    fn outside_fraction(&self, world_from_robot: &Pose2, points_world: &[(f64, f64)]) -> f64 {
        if points_world.is_empty() {
            return 0.0;
        }
        let (x0, y0, x1, y1) = self.field.bounds_m();
        let half = self.config.field_half_size_m;
        let r = self.config.field_max_distance_m;
        let outside = points_world
            .iter()
            .filter(|&&(x, y)| {
                let reachable = (x - world_from_robot.x).abs() <= half && (y - world_from_robot.y).abs() <= half;
                let inside = x - r >= x0 && x + r <= x1 && y - r >= y0 && y + r <= y1;
                reachable && !inside
            })
            .count();
        outside as f64 / points_world.len() as f64
    }

    /// Evicts the scans that are too old or too far from `world_from_robot` (never
    /// the newest) and lays the field out anew over what is left.
    fn rebuild(&mut self, world_from_robot: &Pose2) {
        let (max_age, max_distance) = (self.config.max_keyscan_age_secs, self.config.max_keyscan_distance_m);
        let newest = self.newest_stamp_secs;
        let last = self.keyscans.len().saturating_sub(1);
        let mut index = 0;
        self.keyscans.retain(|k| {
            let keep = index == last
                || ((newest - k.stamp_secs) <= max_age
                    && (k.world_from_robot.x - world_from_robot.x).hypot(k.world_from_robot.y - world_from_robot.y)
                        <= max_distance);
            index += 1;
            keep
        });
        // Lay out over the points' bounding box, clipped to field_half_size_m around
        // the pose, plus a margin for the scans to come and the field's reach.
        let half = self.config.field_half_size_m;
        let (cx0, cy0, cx1, cy1) =
            (world_from_robot.x - half, world_from_robot.y - half, world_from_robot.x + half, world_from_robot.y + half);
        let (mut x0, mut y0, mut x1, mut y1) = (world_from_robot.x, world_from_robot.y, world_from_robot.x, world_from_robot.y);
        for &(x, y) in self.keyscans.iter().flat_map(|k| k.points_world.iter()) {
            if x >= cx0 && x <= cx1 && y >= cy0 && y <= cy1 {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
            }
        }
        let pad = self.config.field_margin_m + self.config.field_max_distance_m;
        self.field.reset(x0 - pad, y0 - pad, x1 + pad, y1 + pad);
        for k in &self.keyscans {
            self.field.stamp_polyline(&k.points_world, self.config.segment_max_gap_m);
        }
        self.rebuilds += 1;
    }
}
