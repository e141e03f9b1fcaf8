//! Helpers shared by the integration tests: the datasets folder, and a ray caster
//! over wall segments (and robots' discs) that stands in for a laser.
#![allow(dead_code)] // each test crate uses a part

use fleetslam::Pose2;
use std::path::PathBuf;

pub type Segment = ((f64, f64), (f64, f64));

/// A corridor 2.4 m wide from x = -2 (closed there) to `length_m`, with pillars at
/// irregular places on both sides, so a match is constrained along it too.
pub fn corridor(length_m: f64) -> Vec<Segment> {
    let mut walls = vec![((-2.0, -1.2), (length_m, -1.2)), ((-2.0, 1.2), (length_m, 1.2)), ((-2.0, -1.2), (-2.0, 1.2))];
    let mut x = 0.0;
    let mut k = 0u32;
    while x < length_m {
        let side: f64 = if k & 1 == 0 { -1.2 } else { 1.2 };
        let depth = 0.2 + 0.1 * f64::from(k % 3);
        let inner = side - depth * side.signum();
        let width = 0.3 + 0.1 * f64::from(k % 4);
        walls.push(((x, side), (x, inner)));
        walls.push(((x, inner), (x + width, inner)));
        walls.push(((x + width, inner), (x + width, side)));
        x += 1.3 + 0.7 * f64::from((k * 7) % 5) / 4.0;
        k += 1;
    }
    walls
}

/// A laser at the robot's centre: `beams` ranges from `angle_min_rad` (robot frame)
/// in steps of `increment_rad`, against the walls and other robots (discs of
/// `robot_radius_m` at `robots`); beams that hit nothing read `max_range_m`.
#[allow(clippy::too_many_arguments)]
pub fn cast(
    walls: &[Segment],
    robots: &[(f64, f64)],
    robot_radius_m: f64,
    world_from_robot: &Pose2,
    angle_min_rad: f64,
    increment_rad: f64,
    beams: usize,
    max_range_m: f64,
) -> Vec<f32> {
    (0..beams)
        .map(|i| {
            let a = world_from_robot.theta + angle_min_rad + i as f64 * increment_rad;
            let (dx, dy) = (a.cos(), a.sin());
            let (ox, oy) = (world_from_robot.x, world_from_robot.y);
            let mut best = max_range_m;
            for &((px, py), (qx, qy)) in walls {
                let (ex, ey) = (qx - px, qy - py);
                let denom = dx * ey - dy * ex;
                if denom.abs() < 1e-12 {
                    continue;
                }
                let t = ((px - ox) * ey - (py - oy) * ex) / denom;
                let u = ((px - ox) * dy - (py - oy) * dx) / denom;
                if t > 1e-6 && (0.0..=1.0).contains(&u) && t < best {
                    best = t;
                }
            }
            for &(cx, cy) in robots {
                // Ray-circle: |o + t d - c| = r.
                let (fx, fy) = (ox - cx, oy - cy);
                let b = fx * dx + fy * dy;
                let disc = b * b - (fx * fx + fy * fy - robot_radius_m * robot_radius_m);
                if disc >= 0.0 {
                    let t = -b - disc.sqrt();
                    if t > 1e-6 && t < best {
                        best = t;
                    }
                }
            }
            best as f32
        })
        .collect()
}

/// The shared datasets folder beside the checkout, or None (saying so) where it is
/// absent, so the real-log tests skip instead of failing on a user's machine.
pub fn datasets() -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: {} is absent; the real-log tests need the shared datasets", dir.display());
        None
    }
}
