//! SE(2) poses: the math written once, on the type.
//!
//! Frames are named in variables (`world_from_robot`) and compose right to left:
//! `world_from_laser = world_from_robot * robot_from_laser`.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::ops::Mul;

/// Wraps an angle to (-pi, pi].
pub fn normalize_angle(theta_rad: f64) -> f64 {
    let mut a = theta_rad % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// A rigid transform in the plane: a rotation by `theta` followed by a translation (x, y).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    pub const IDENTITY: Pose2 = Pose2 { x: 0.0, y: 0.0, theta: 0.0 };

    /// A pose with its angle wrapped to (-pi, pi].
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 { x, y, theta: normalize_angle(theta) }
    }

    /// `a.compose(b)` is `a * b`: b expressed in a's parent frame.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y, self.theta + other.theta)
    }

    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2::new(-c * self.x - s * self.y, s * self.x - c * self.y, -self.theta)
    }

    /// The pose of `other` in the frame of `self`: `self⁻¹ * other`.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }

    /// Maps a point from this pose's frame into its parent frame.
    #[inline]
    pub fn transform_point(&self, px: f64, py: f64) -> (f64, f64) {
        let (s, c) = self.theta.sin_cos();
        (self.x + c * px - s * py, self.y + s * px + c * py)
    }

    /// The pose as a point transform with its sine and cosine computed once, for
    /// mapping many points (same results as `transform_point`).
    #[inline]
    pub fn transform(&self) -> Transform2 {
        let (s, c) = self.theta.sin_cos();
        Transform2 { x: self.x, y: self.y, s, c }
    }

    pub fn translation_norm(&self) -> f64 {
        self.x.hypot(self.y)
    }
}

impl Mul for Pose2 {
    type Output = Pose2;
    fn mul(self, rhs: Pose2) -> Pose2 {
        self.compose(&rhs)
    }
}

/// A pose's point transform, sine and cosine precomputed (`Pose2::transform`).
#[derive(Clone, Copy, Debug)]
pub struct Transform2 {
    x: f64,
    y: f64,
    s: f64,
    c: f64,
}

impl Transform2 {
    #[inline]
    pub fn apply(&self, px: f64, py: f64) -> (f64, f64) {
        (self.x + self.c * px - self.s * py, self.y + self.s * px + self.c * py)
    }
}

/// `x.floor() as i32` without a call into libm (for |x| < 2^31; NaN gives 0, as the
/// cast of floor does).
#[inline]
pub fn floor_i32(x: f64) -> i32 {
    let t = x as i32;
    t - ((t as f64) > x) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose() -> impl Strategy<Value = Pose2> {
        (-50.0..50.0f64, -50.0..50.0f64, -4.0..4.0f64).prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    fn close(a: &Pose2, b: &Pose2) -> bool {
        (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9 && normalize_angle(a.theta - b.theta).abs() < 1e-9
    }

    proptest! {
        #[test]
        fn associativity(a in pose(), b in pose(), c in pose()) {
            prop_assert!(close(&((a * b) * c), &(a * (b * c))));
        }

        #[test]
        fn identity_is_neutral(a in pose()) {
            prop_assert!(close(&(a * Pose2::IDENTITY), &a));
            prop_assert!(close(&(Pose2::IDENTITY * a), &a));
        }

        #[test]
        fn inverse_cancels(a in pose()) {
            prop_assert!(close(&(a * a.inverse()), &Pose2::IDENTITY));
            prop_assert!(close(&(a.inverse() * a), &Pose2::IDENTITY));
        }

        #[test]
        fn between_recovers_the_relative_pose(a in pose(), d in pose()) {
            let b = a * d;
            prop_assert!(close(&a.between(&b), &d));
        }

        #[test]
        fn inverse_of_product(a in pose(), b in pose()) {
            prop_assert!(close(&(a * b).inverse(), &(b.inverse() * a.inverse())));
        }

        #[test]
        fn angles_stay_wrapped(t in -100.0..100.0f64) {
            let a = normalize_angle(t);
            prop_assert!(a > -PI - 1e-12 && a <= PI + 1e-12);
            prop_assert!(((a - t) / (2.0 * PI)).round() * 2.0 * PI - (a - t) < 1e-9);
        }
    }

    #[test]
    fn fast_floor_is_floor() {
        for &x in &[0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999, -2.999, 1e9, -1e9, 123.0, -123.0, -1e-300, f64::NAN] {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x}");
        }
        let a = Pose2::new(1.0, 2.0, 0.5);
        assert_eq!(a.transform().apply(3.0, -1.0), a.transform_point(3.0, -1.0));
    }

    #[test]
    fn transform_point_matches_compose() {
        let a = Pose2::new(1.0, 2.0, 0.5);
        let (x, y) = a.transform_point(3.0, -1.0);
        let p = a * Pose2::new(3.0, -1.0, 0.0);
        assert!((x - p.x).abs() < 1e-12 && (y - p.y).abs() < 1e-12);
    }
}
