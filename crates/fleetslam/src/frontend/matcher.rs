//! Scan-to-local-map matching: a brute-force (correlative) search over (x, y, θ)
//! around the predicted pose on the field's scores, then Gauss-Newton refinement on
//! the field's nearest surface elements (point-to-line, sub-cell).
//!
//! The search (Olson's correlative scan matching, one resolution) is what makes the
//! match robust: it looks at every pose in the window, so a prediction that is off
//! by a few centimetres and degrees (odometry's time lag, wheel slip) still lands in
//! the right basin. The refinement then makes it accurate: the search's grid is one
//! cell and `search_angle_step_rad`, far coarser than the laser's noise.

use super::config::LodometryConfig;
use super::field::SurfaceField;
use crate::geometry::{normalize_angle, Pose2};
use rayon::prelude::*;
use std::ops::Range;

/// Half-widths of the search window around the predicted pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchWindow {
    /// Each translation axis, metres.
    pub linear_m: f64,
    /// Heading, radians.
    pub angular_rad: f64,
}

/// What a match found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchResult {
    /// The fitted pose, world_from_robot in the local map's (lodometry's) frame.
    pub world_from_robot: Pose2,
    /// Fraction of the end points within `inlier_distance_m` of the map's surface
    /// at the fitted pose, in [0, 1].
    pub quality: f64,
    /// Mean field score of the search's end points at the search's best pose, in
    /// [0, 1] (before the prior and the refinement).
    pub search_score: f64,
    /// End points that took part in the refinement.
    pub points_used: usize,
    /// Whether the search's best pose lay on the window's border, so the true pose
    /// may lie outside the window.
    pub at_window_edge: bool,
}

/// Matches end points (robot frame) against the field. `search_points` (a subset
/// of `points_in_robot`) drive the brute-force search, `points_in_robot` the
/// refinement and the quality.
pub fn match_scan(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    search_points_in_robot: &[(f64, f64)],
    predicted: &Pose2,
    window: SearchWindow,
    config: &LodometryConfig,
) -> MatchResult {
    let (searched, search_score, at_window_edge) = correlative_search(field, search_points_in_robot, predicted, window, config);
    let refined = refine(field, points_in_robot, &searched, predicted, config);
    let (quality_refined, _) = inlier_fraction(field, points_in_robot, &refined, config.inlier_distance_m);
    // Gauss-Newton can, rarely, slide off along a degenerate direction: keep the
    // search's pose if it fits better.
    let (quality_searched, _) = if quality_refined < 0.9 {
        inlier_fraction(field, points_in_robot, &searched, config.inlier_distance_m)
    } else {
        (0.0, 0)
    };
    let (pose, quality) =
        if quality_searched > quality_refined { (searched, quality_searched) } else { (refined, quality_refined) };
    MatchResult { world_from_robot: pose, quality, search_score, points_used: points_in_robot.len(), at_window_edge }
}

/// The best pose on the search grid, its mean score, and whether it lies on the
/// window's border. Candidates are every
/// whole-cell translation within the window at every heading step; each end point
/// costs one score read per candidate (read along rows, so a candidate row is a
/// contiguous slice). A weak Gaussian prior on the offset from the prediction
/// breaks ties along ridges of equal score (corridors).
pub fn correlative_search(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    predicted: &Pose2,
    window: SearchWindow,
    config: &LodometryConfig,
) -> (Pose2, f64, bool) {
    let res = field.resolution_m();
    let n = (window.linear_m / res).ceil().max(0.0) as i64;
    let side = (2 * n + 1) as usize;
    let step_rad = config.search_angle_step_rad;
    let na = (window.angular_rad / step_rad).ceil().max(0.0) as i64;
    let (w, h) = (field.width() as i64, field.height() as i64);
    let scores = field.scores();
    if points_in_robot.is_empty() || w == 0 || h == 0 {
        return (*predicted, 0.0, false);
    }
    let inv_points = 1.0 / points_in_robot.len() as f64;
    let half_inv_t2 = 0.5 / (config.prior_translation_sigma_m * config.prior_translation_sigma_m);
    let half_inv_r2 = 0.5 / (config.prior_rotation_sigma_rad * config.prior_rotation_sigma_rad);
    // The translation part of the prior, the same at every heading.
    let prior_t: Vec<f64> = (0..side * side)
        .map(|k| {
            let (dx, dy) = ((k % side) as f64 - n as f64, (k / side) as f64 - n as f64);
            (-(dx * dx + dy * dy) * res * res * half_inv_t2).exp()
        })
        .collect();
    let mut acc = vec![0.0f32; side * side];
    let mut corners: Vec<usize> = Vec::with_capacity(points_in_robot.len());
    let mut best = (f64::NEG_INFINITY, *predicted, 0.0, false);
    for k in -na..=na {
        let dtheta = k as f64 * step_rad;
        let theta = predicted.theta + dtheta;
        let (s, c) = theta.sin_cos();
        corners.clear();
        for &(px, py) in points_in_robot {
            let (ix, iy) = field.cell_of(predicted.x + c * px - s * py, predicted.y + s * px + c * py);
            // An end point whose whole neighbourhood is not inside the field lies
            // beyond the map's surface plus the search margin: it scores zero.
            if ix < n || iy < n || ix + n >= w || iy + n >= h {
                continue;
            }
            corners.push(((iy - n) * w + ix - n) as usize);
        }
        match side {
            // The default window (0.3 m at 0.05 m): a fixed size the compiler unrolls.
            13 => sum_windows::<13>(&mut acc, scores, &corners, w as usize),
            // `no_odometry_window_m` (0.4 m).
            17 => sum_windows::<17>(&mut acc, scores, &corners, w as usize),
            _ => sum_windows_any(&mut acc, scores, &corners, w as usize, side),
        }
        let prior_r = (-dtheta * dtheta * half_inv_r2).exp();
        for (idx, (&a, &pt)) in acc.iter().zip(&prior_t).enumerate() {
            let mean = f64::from(a) * inv_points;
            let value = mean * pt * prior_r;
            if value > best.0 {
                let (ix, iy) = ((idx % side) as i64 - n, (idx / side) as i64 - n);
                let edge = (n > 0 && (ix.abs() == n || iy.abs() == n)) || (na > 0 && k.abs() == na);
                let (dx, dy) = (ix as f64 * res, iy as f64 * res);
                best = (value, Pose2::new(predicted.x + dx, predicted.y + dy, theta), mean, edge);
            }
        }
    }
    (best.1, best.2, best.3)
}

/// What `branch_and_bound_search` found: the best pose on the search grid and its
/// mean score, and the score of a pose at least `exclusion_m` from it that reaches
/// `runner_up_fraction` of that score, if there is one (the place is ambiguous).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WideMatch {
    pub world_from_robot: Pose2,
    pub score: f64,
    pub runner_up: Option<f64>,
}

/// The field's scores with, at level h, the largest score of the 2ʰ × 2ʰ cells whose
/// corner is each cell: an upper bound of any candidate's score over a block of
/// translations (Cartographer's precomputation grids, Hess et al. 2016).
pub struct ScorePyramid {
    width: i64,
    height: i64,
    /// Level h is (width + 2ʰ − 1) × (height + 2ʰ − 1), cell (x, y) at
    /// (x + 2ʰ − 1, y + 2ʰ − 1), so corners left of and below the field are there.
    levels: Vec<Vec<f32>>,
}

impl ScorePyramid {
    /// The pyramid of `field` up to level `depth` (blocks of 2^depth cells).
    pub fn new(field: &SurfaceField, depth: u32) -> Self {
        let (width, height) = (field.width() as i64, field.height() as i64);
        let mut pyramid = ScorePyramid { width, height, levels: vec![field.scores().to_vec()] };
        for h in 1..=depth {
            let (size, half) = (1i64 << h, 1i64 << (h - 1));
            let (w, hh) = (width + size - 1, height + size - 1);
            let mut level = vec![0.0f32; (w * hh) as usize];
            for y in 0..hh {
                for x in 0..w {
                    let (cx, cy) = (x - (size - 1), y - (size - 1));
                    let v = pyramid
                        .at(h - 1, cx, cy)
                        .max(pyramid.at(h - 1, cx + half, cy))
                        .max(pyramid.at(h - 1, cx, cy + half))
                        .max(pyramid.at(h - 1, cx + half, cy + half));
                    level[(y * w + x) as usize] = v;
                }
            }
            pyramid.levels.push(level);
        }
        pyramid
    }

    /// The top level.
    pub fn depth(&self) -> u32 {
        self.levels.len() as u32 - 1
    }

    /// The depth that leaves a few blocks across a window of `cells` at the top.
    pub fn depth_for(cells: i64) -> u32 {
        ((cells as f64 / 4.0).log2().ceil().max(0.0) as u32).min(8)
    }

    /// The largest score over cells [x, x + 2ʰ) × [y, y + 2ʰ) (0 off the field).
    #[inline]
    fn at(&self, h: u32, x: i64, y: i64) -> f32 {
        let size = 1i64 << h;
        let (u, v) = (x + size - 1, y + size - 1);
        let w = self.width + size - 1;
        if u < 0 || v < 0 || u >= w || v >= self.height + size - 1 {
            return 0.0;
        }
        self.levels[h as usize][(v * w + u) as usize]
    }

    /// The sum of `at(h, x + dx, y + dy)` over the cells, in their order.
    #[inline]
    fn sum(&self, h: u32, cells: &[(i64, i64)], dx: i64, dy: i64) -> f64 {
        let size = 1i64 << h;
        let (w, hh) = ((self.width + size - 1) as u64, (self.height + size - 1) as u64);
        let level = &self.levels[h as usize];
        let (ox, oy) = (dx + size - 1, dy + size - 1);
        let mut sum = 0.0f64;
        for &(x, y) in cells {
            // One unsigned compare per axis: a negative coordinate wraps past the end.
            let (u, v) = ((x + ox) as u64, (y + oy) as u64);
            if u < w && v < hh {
                sum += f64::from(level[(v * w + u) as usize]);
            }
        }
        sum
    }
}

/// A block of candidates: headings `angle`, translations (dx, dy) + [0, 2ʰ)² cells.
#[derive(Clone, Copy, Debug)]
struct Block {
    angle: usize,
    dx: i64,
    dy: i64,
    bound: f64,
}

/// The best pose of a wide window (`window`, at one cell and `angle_step_rad`) by
/// the mean field score of the end points, found by branch and bound: blocks of
/// translations are scored by the pyramid's upper bound and only those that could
/// beat the best so far are split, best first. The same optimum as scoring every
/// candidate (no prior: the window is where the pose is in doubt). Poses scoring
/// below `min_score` are not looked at. Then a runner-up, a pose at least
/// `exclusion_m` away from the best (at any heading) that scores at least
/// `runner_up_fraction` of it, is looked for.
#[allow(clippy::too_many_arguments)]
pub fn branch_and_bound_search(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    predicted: &Pose2,
    window: SearchWindow,
    angle_step_rad: f64,
    min_score: f64,
    exclusion_m: f64,
    runner_up_fraction: f64,
) -> Option<WideMatch> {
    let n = (window.linear_m / field.resolution_m()).ceil().max(0.0) as i64;
    if points_in_robot.is_empty() || field.width() == 0 || field.height() == 0 {
        return None;
    }
    let pyramid = ScorePyramid::new(field, ScorePyramid::depth_for(2 * n + 1));
    let na = (window.angular_rad / angle_step_rad).ceil().max(0.0) as i64;
    let headings: Vec<f64> = (-na..=na).map(|k| predicted.theta + k as f64 * angle_step_rad).collect();
    branch_and_bound_on(
        &pyramid,
        field,
        points_in_robot,
        predicted,
        window.linear_m,
        &headings,
        min_score,
        exclusion_m,
        runner_up_fraction,
        Split::ONE,
    )
}

/// How `branch_and_bound_on` splits its headings: `parts` contiguous runs of them,
/// each searched for its best on its own (side by side with rayon when `parallel`),
/// the best of those bests taken (the first run's on a tie). The result depends on
/// `parts`, never on `parallel` or the threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Split {
    pub parts: usize,
    pub parallel: bool,
}

impl Split {
    /// One search over all headings.
    pub const ONE: Split = Split { parts: 1, parallel: false };
}

/// `branch_and_bound_search` on a pyramid of `field` built beforehand (one pyramid
/// for many searches of one map), from its level for the window or its top, over
/// translations within `linear_m` of `predicted` on either axis at each of
/// `headings` (absolute); the best looked for as `split` says, the runner-up over
/// all headings.
#[allow(clippy::too_many_arguments)]
pub fn branch_and_bound_on(
    pyramid: &ScorePyramid,
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    predicted: &Pose2,
    linear_m: f64,
    headings: &[f64],
    min_score: f64,
    exclusion_m: f64,
    runner_up_fraction: f64,
    split: Split,
) -> Option<WideMatch> {
    let res = field.resolution_m();
    let n = (linear_m / res).ceil().max(0.0) as i64;
    if points_in_robot.is_empty() || field.width() == 0 || field.height() == 0 {
        return None;
    }
    let depth = ScorePyramid::depth_for(2 * n + 1).min(pyramid.depth());
    let inv_points = 1.0 / points_in_robot.len() as f64;
    // Each heading's end points as cells at the predicted translation.
    let rotated: Vec<Vec<(i64, i64)>> = headings
        .iter()
        .map(|&theta| {
            let (s, c) = theta.sin_cos();
            points_in_robot
                .iter()
                .map(|&(px, py)| field.cell_of(predicted.x + c * px - s * py, predicted.y + s * px + c * py))
                .collect()
        })
        .collect();
    let score = |h: u32, angle: usize, dx: i64, dy: i64| -> f64 { pyramid.sum(h, &rotated[angle], dx, dy) * inv_points };
    let size = 1i64 << depth;
    let mut top: Vec<Block> = Vec::new();
    for angle in 0..rotated.len() {
        let mut dy = -n;
        while dy <= n {
            let mut dx = -n;
            while dx <= n {
                top.push(Block { angle, dx, dy, bound: score(depth, angle, dx, dy) });
                dx += size;
            }
            dy += size;
        }
    }
    top.sort_by(|a, b| b.bound.total_cmp(&a.bound));
    let pose_of = |b: &Block| Pose2::new(predicted.x + b.dx as f64 * res, predicted.y + b.dy as f64 * res, headings[b.angle]);
    // Depth first, best first, over the headings `angles`; `keep` says whether a leaf
    // may be taken.
    let search = |floor: f64, keep: &(dyn Fn(&Block) -> bool + Sync), stop_at_first: bool, angles: Range<usize>| {
        let mut best: Option<Block> = None;
        let mut floor = floor;
        let mut stack: Vec<(u32, Block)> = top.iter().rev().filter(|b| angles.contains(&b.angle)).map(|b| (depth, *b)).collect();
        while let Some((h, block)) = stack.pop() {
            if block.bound < floor || best.is_some_and(|b| block.bound <= b.bound) {
                continue;
            }
            if h == 0 {
                if keep(&block) {
                    floor = block.bound;
                    best = Some(block);
                    if stop_at_first {
                        break;
                    }
                }
                continue;
            }
            let half = 1i64 << (h - 1);
            let mut children: Vec<Block> = [(0, 0), (half, 0), (0, half), (half, half)]
                .into_iter()
                .filter(|&(ox, oy)| block.dx + ox <= n && block.dy + oy <= n)
                .map(|(ox, oy)| {
                    let (dx, dy) = (block.dx + ox, block.dy + oy);
                    Block { angle: block.angle, dx, dy, bound: score(h - 1, block.angle, dx, dy) }
                })
                .collect();
            // Best on top of the stack.
            children.sort_by(|a, b| a.bound.total_cmp(&b.bound));
            stack.extend(children.into_iter().map(|c| (h - 1, c)));
        }
        best
    };
    let all = 0..rotated.len();
    let parts = split.parts.clamp(1, rotated.len().max(1));
    let runs: Vec<Range<usize>> = (0..parts).map(|i| i * rotated.len() / parts..(i + 1) * rotated.len() / parts).collect();
    let best_of = |angles: &Range<usize>| search(min_score, &|_| true, false, angles.clone());
    let bests: Vec<Option<Block>> =
        if split.parallel { runs.par_iter().map(best_of).collect() } else { runs.iter().map(best_of).collect() };
    let best = bests.into_iter().flatten().reduce(|a, b| if b.bound > a.bound { b } else { a })?;
    let exclusion_cells = exclusion_m / res;
    let far = |b: &Block| ((b.dx - best.dx) as f64).hypot((b.dy - best.dy) as f64) >= exclusion_cells;
    let runner_up = search(runner_up_fraction * best.bound, &far, true, all).map(|b| b.bound);
    Some(WideMatch { world_from_robot: pose_of(&best), score: best.bound, runner_up })
}

/// Sets `acc` (side x side candidates) to the sum, over the end points, of the side x
/// side window of `scores` whose first cell is the end point's corner (rows `w`
/// apart). A candidate row at a time, over all end points: the row's sums stay in
/// registers instead of going back to memory once per end point. Each sum takes the
/// end points in order, from 0.0, as adding whole windows one end point at a time.
#[inline]
fn sum_windows<const SIDE: usize>(acc: &mut [f32], scores: &[f32], corners: &[usize], w: usize) {
    for (dy, acc_row) in acc.chunks_exact_mut(SIDE).enumerate() {
        let mut sums = [0.0f32; SIDE];
        for &corner in corners {
            let start = corner + dy * w;
            let Some(row) = scores.get(start..start + SIDE).and_then(|r| <&[f32; SIDE]>::try_from(r).ok()) else {
                continue;
            };
            for i in 0..SIDE {
                sums[i] += row[i];
            }
        }
        acc_row.copy_from_slice(&sums);
    }
}

fn sum_windows_any(acc: &mut [f32], scores: &[f32], corners: &[usize], w: usize, side: usize) {
    acc.fill(0.0);
    for (dy, acc_row) in acc.chunks_exact_mut(side).enumerate() {
        for &corner in corners {
            let start = corner + dy * w;
            let Some(row) = scores.get(start..start + side) else {
                continue;
            };
            for (a, &v) in acc_row.iter_mut().zip(row) {
                *a += v;
            }
        }
    }
}

/// Gauss-Newton (iteratively reweighted, Huber) on point-to-line residuals against
/// the field's nearest surface elements, looked up afresh each iteration, with the
/// same weak prior towards the prediction so that directions the scan cannot see
/// (along a corridor) stay where odometry put them.
pub fn refine(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    start: &Pose2,
    predicted: &Pose2,
    config: &LodometryConfig,
) -> Pose2 {
    let scale = config.refine_residual_scale_m;
    let prior_t = 1.0 / (config.prior_translation_sigma_m * config.prior_translation_sigma_m);
    let prior_r = 1.0 / (config.prior_rotation_sigma_rad * config.prior_rotation_sigma_rad);
    // A trust region: one step never moves more than a cell or a search step, so a
    // bad linearisation cannot throw the pose out of the basin the search found.
    let max_step_m = field.resolution_m();
    let max_step_rad = config.search_angle_step_rad;
    let mut pose = *start;
    for _ in 0..config.refine_iterations {
        let Some((mut hessian, mut gradient)) = normal_equations(field, points_in_robot, &pose, scale) else { break };
        let (ex, ey, et) = (pose.x - predicted.x, pose.y - predicted.y, normalize_angle(pose.theta - predicted.theta));
        hessian[0][0] += prior_t;
        hessian[1][1] += prior_t;
        hessian[2][2] += prior_r;
        gradient[0] += prior_t * ex;
        gradient[1] += prior_t * ey;
        gradient[2] += prior_r * et;
        let Some(step) = solve3(&hessian, &[-gradient[0], -gradient[1], -gradient[2]]) else { break };
        let t = step[0].hypot(step[1]);
        let shrink = if t > max_step_m { max_step_m / t } else { 1.0 };
        let dtheta = step[2].clamp(-max_step_rad, max_step_rad);
        pose = Pose2::new(pose.x + step[0] * shrink, pose.y + step[1] * shrink, pose.theta + dtheta);
        if t < 1e-5 && step[2].abs() < 1e-6 {
            break;
        }
    }
    pose
}

/// The Gauss-Newton normal equations (J^T W J, J^T W r) of the point-to-line
/// residuals of `points_in_robot` at `world_from_robot` against the field's nearest
/// surface elements (Huber weights at `scale`, over scale²); None if no point has
/// an element within reach. Its matrix is also the match's information: large
/// across walls, small along a corridor.
pub fn normal_equations(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    world_from_robot: &Pose2,
    scale: f64,
) -> Option<([[f64; 3]; 3], [f64; 3])> {
    let inv_scale2 = 1.0 / (scale * scale);
    let mut hessian = [[0.0f64; 3]; 3];
    let mut gradient = [0.0f64; 3];
    let pose = world_from_robot;
    let (s, c) = pose.theta.sin_cos();
    let mut add = |j: [f64; 3], r: f64, weight: f64| {
        for a in 0..3 {
            gradient[a] += weight * j[a] * r;
            for b in 0..3 {
                hessian[a][b] += weight * j[a] * j[b];
            }
        }
    };
    let mut used = 0usize;
    for &(px, py) in points_in_robot {
        let (lx, ly) = (c * px - s * py, s * px + c * py);
        let (wx, wy) = (pose.x + lx, pose.y + ly);
        let Some(e) = field.nearest_at(wx, wy) else { continue };
        used += 1;
        // d(world point)/dθ = (-ly, lx).
        if e.normal_x == 0.0 && e.normal_y == 0.0 {
            let (rx, ry) = (wx - e.x_m, wy - e.y_m);
            let weight = huber_weight(rx.hypot(ry), scale) * inv_scale2;
            add([1.0, 0.0, -ly], rx, weight);
            add([0.0, 1.0, lx], ry, weight);
        } else {
            let r = e.normal_x * (wx - e.x_m) + e.normal_y * (wy - e.y_m);
            let weight = huber_weight(r.abs(), scale) * inv_scale2;
            add([e.normal_x, e.normal_y, -e.normal_x * ly + e.normal_y * lx], r, weight);
        }
    }
    (used > 0).then_some((hessian, gradient))
}

/// Fraction of end points within `inlier_distance_m` of the map's surface, and
/// their count.
pub fn inlier_fraction(
    field: &SurfaceField,
    points_in_robot: &[(f64, f64)],
    world_from_robot: &Pose2,
    inlier_distance_m: f64,
) -> (f64, usize) {
    if points_in_robot.is_empty() {
        return (0.0, 0);
    }
    let to_world = world_from_robot.transform();
    let inliers = points_in_robot
        .iter()
        .filter(|&&(px, py)| {
            let (wx, wy) = to_world.apply(px, py);
            field.nearest_at(wx, wy).is_some_and(|e| e.distance_m(wx, wy) <= inlier_distance_m)
        })
        .count();
    (inliers as f64 / points_in_robot.len() as f64, inliers)
}

#[inline]
fn huber_weight(residual_abs: f64, threshold: f64) -> f64 {
    if residual_abs <= threshold {
        1.0
    } else {
        threshold / residual_abs
    }
}

/// Solves a 3x3 linear system (symmetric positive definite here) by Cramer's rule;
/// None if it is singular.
pub(crate) fn solve3(a: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let scale = a[0][0].abs() * a[1][1].abs() * a[2][2].abs();
    if !d.is_finite() || d.abs() <= 1e-15 * scale.max(f64::MIN_POSITIVE) {
        return None;
    }
    let mut out = [0.0; 3];
    for (col, o) in out.iter_mut().enumerate() {
        let mut m = *a;
        for row in 0..3 {
            m[row][col] = b[row];
        }
        *o = det(&m) / d;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_sums_add_each_end_points_window_in_order() {
        // A 40 x 30 field of varied scores; windows of 13 and 17 at a few corners,
        // against adding each end point's whole window onto the sums in turn.
        let (w, h) = (40usize, 30usize);
        assert!(10 * w + 20 + 16 * w + 16 < w * h);
        let scores: Vec<f32> = (0..w * h).map(|k| ((k * 7919 % 1000) as f32) * 1e-3).collect();
        let corners = [0, 3 * w + 5, 10 * w + 20, 3 * w + 6, 0];
        for side in [13usize, 17] {
            let mut want = vec![0.0f32; side * side];
            for &corner in &corners {
                for dy in 0..side {
                    for dx in 0..side {
                        want[dy * side + dx] += scores[corner + dy * w + dx];
                    }
                }
            }
            let mut any = vec![0.5f32; side * side];
            sum_windows_any(&mut any, &scores, &corners, w, side);
            assert_eq!(any, want, "side {side}");
            let mut fixed = vec![0.5f32; side * side];
            match side {
                13 => sum_windows::<13>(&mut fixed, &scores, &corners, w),
                _ => sum_windows::<17>(&mut fixed, &scores, &corners, w),
            }
            assert_eq!(fixed, want, "side {side}");
        }
    }

    /// A room with an alcove and a pillar, 0.05 m cells, and a scan of its walls
    /// from (0.4, -0.3, 0.2) in that pose's frame.
    fn room() -> (SurfaceField, Vec<(f64, f64)>, Pose2) {
        let walls: Vec<Vec<(f64, f64)>> = vec![
            vec![
                (-4.0, -3.0),
                (5.0, -3.0),
                (5.0, 1.0),
                (6.5, 1.0),
                (6.5, 3.0),
                (5.0, 3.0),
                (5.0, 4.0),
                (-4.0, 4.0),
                (-4.0, -3.0),
            ],
            vec![(1.0, 0.5), (1.6, 0.5), (1.6, 1.0), (1.0, 1.0), (1.0, 0.5)],
        ];
        let dense: Vec<Vec<(f64, f64)>> = walls
            .iter()
            .map(|w| {
                w.windows(2)
                    .flat_map(|s| {
                        let (a, b) = (s[0], s[1]);
                        let n = ((b.0 - a.0).hypot(b.1 - a.1) / 0.05).ceil() as usize;
                        (0..n).map(move |k| (a.0 + (b.0 - a.0) * k as f64 / n as f64, a.1 + (b.1 - a.1) * k as f64 / n as f64))
                    })
                    .collect()
            })
            .collect();
        let mut field = SurfaceField::new(0.05, 0.15, 0.05);
        field.reset(-9.0, -8.0, 11.0, 9.0);
        for w in &dense {
            field.stamp_polyline(w, 0.2);
        }
        let truth = Pose2::new(0.4, -0.3, 0.2);
        let to_robot = truth.inverse().transform();
        let points = dense.iter().flatten().step_by(7).map(|&(x, y)| to_robot.apply(x, y)).collect();
        (field, points, truth)
    }

    #[test]
    fn branch_and_bound_finds_the_best_pose_of_scoring_them_all() {
        let (field, points, truth) = room();
        let predicted = truth * Pose2::new(1.3, -0.9, 0.07);
        let window = SearchWindow { linear_m: 2.0, angular_rad: 0.1 };
        let step = 0.02;
        let found = branch_and_bound_search(&field, &points, &predicted, window, step, 0.0, 1.0, 0.98).unwrap();
        // Every candidate of the same grid, scored alike.
        let (n, na) = ((window.linear_m / 0.05).ceil() as i64, (window.angular_rad / step).ceil() as i64);
        let (w, h) = (field.width() as i64, field.height() as i64);
        let mut best = f64::NEG_INFINITY;
        for k in -na..=na {
            let (s, c) = (predicted.theta + k as f64 * step).sin_cos();
            let cells: Vec<(i64, i64)> = points
                .iter()
                .map(|&(px, py)| field.cell_of(predicted.x + c * px - s * py, predicted.y + s * px + c * py))
                .collect();
            for dy in -n..=n {
                for dx in -n..=n {
                    let sum: f64 = cells
                        .iter()
                        .map(|&(x, y)| {
                            let (x, y) = (x + dx, y + dy);
                            if x < 0 || y < 0 || x >= w || y >= h {
                                0.0
                            } else {
                                f64::from(field.scores()[(y * w + x) as usize])
                            }
                        })
                        .sum();
                    best = best.max(sum / points.len() as f64);
                }
            }
        }
        assert!((found.score - best).abs() < 1e-9, "branch and bound {} against {best}", found.score);
        let p = found.world_from_robot;
        assert!((p.x - truth.x).hypot(p.y - truth.y) < 0.06 && normalize_angle(p.theta - truth.theta).abs() < 0.015, "{p:?}");
        // The room has one place that fits: no runner-up within 2% of it, 1 m away.
        assert_eq!(found.runner_up, None, "{found:?}");
    }

    #[test]
    fn a_search_split_by_headings_finds_the_same_best_serial_or_parallel() {
        let (field, points, truth) = room();
        let predicted = truth * Pose2::new(1.3, -0.9, 0.07);
        let pyramid = ScorePyramid::new(&field, ScorePyramid::depth_for(2 * 40 + 1));
        let headings: Vec<f64> = (-6..=6).map(|k| predicted.theta + k as f64 * 0.02).collect();
        let search = |split| branch_and_bound_on(&pyramid, &field, &points, &predicted, 2.0, &headings, 0.0, 1.0, 0.98, split);
        let one = search(Split::ONE).unwrap();
        for parts in [2, 3, 13, 40] {
            let serial = search(Split { parts, parallel: false }).unwrap();
            assert_eq!(serial.score, one.score, "{parts} parts");
            assert_eq!(serial.world_from_robot, one.world_from_robot, "{parts} parts");
            assert_eq!(serial.runner_up, one.runner_up, "{parts} parts");
            let parallel = search(Split { parts, parallel: true }).unwrap();
            assert_eq!((parallel.world_from_robot, parallel.score), (serial.world_from_robot, serial.score));
        }
    }

    #[test]
    fn branch_and_bound_reports_a_second_place_that_fits_as_well() {
        // The room and its copy 6 m to the right, seen from the same pose: the scan
        // fits both.
        let (_, points, truth) = room();
        let copy: Vec<(f64, f64)> =
            points.iter().map(|&(x, y)| truth.transform().apply(x, y)).map(|(x, y)| (x + 6.0, y)).collect();
        let mut both = SurfaceField::new(0.05, 0.15, 0.05);
        both.reset(-9.0, -8.0, 17.0, 9.0);
        for scan in [points.iter().map(|&(x, y)| truth.transform().apply(x, y)).collect::<Vec<_>>(), copy] {
            both.stamp_polyline(&scan, 0.4);
        }
        let field = both;
        let predicted = truth * Pose2::new(3.0, 0.2, 0.0);
        let window = SearchWindow { linear_m: 4.0, angular_rad: 0.04 };
        let found = branch_and_bound_search(&field, &points, &predicted, window, 0.02, 0.0, 1.0, 0.9).unwrap();
        let second = found.runner_up.expect("the copy scores as well");
        assert!(second >= 0.9 * found.score, "{found:?}");
    }

    #[test]
    fn solve3_solves() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]];
        let x = [1.0, -2.0, 0.5];
        let b = [0, 1, 2].map(|r| a[r][0] * x[0] + a[r][1] * x[1] + a[r][2] * x[2]);
        let got = solve3(&a, &b).unwrap_or_default();
        assert!(got.iter().zip(&x).all(|(g, w)| (g - w).abs() < 1e-12), "{got:?}");
        assert!(solve3(&[[0.0; 3]; 3], &b).is_none());
    }
}
