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
