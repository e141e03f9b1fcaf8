//! The action model A and its time-reversed form Ā.
//!
//! Both perturb the odometry increment `u = odom_prev⁻¹ * odom_next` (in the robot
//! frame) with zero-mean Gaussian noise whose spread grows with the distance and the
//! angle travelled. A applies the noisy increment forwards from the earlier pose; Ā,
//! used by acausal (virtual) robot instances that drive back in time, applies its
//! inverse backwards from the later pose (paper, eq. 9).

use crate::config::MotionConfig;
use crate::geometry::Pose2;
use rand::Rng;
use rand_distr::StandardNormal;

#[derive(Clone, Debug)]
pub struct MotionModel {
    config: MotionConfig,
}

impl MotionModel {
    pub fn new(config: MotionConfig) -> Self {
        MotionModel { config }
    }

    /// Standard deviations (translation m, rotation rad) for an increment.
    pub fn noise_std(&self, increment: &Pose2) -> (f64, f64) {
        let c = &self.config;
        let distance_m = increment.translation_norm();
        let turn_rad = increment.theta.abs();
        let translation =
            (c.translation_noise_per_m * distance_m + c.translation_noise_per_rad * turn_rad).max(c.min_translation_noise_m);
        let rotation = (c.rotation_noise_per_rad * turn_rad + c.rotation_noise_per_m * distance_m).max(c.min_rotation_noise_rad);
        (translation, rotation)
    }

    /// One draw of the increment with noise.
    pub fn sample_increment<R: Rng + ?Sized>(&self, increment: &Pose2, rng: &mut R) -> Pose2 {
        let (sd_t, sd_r) = self.noise_std(increment);
        let n = |rng: &mut R| -> f64 { rng.sample(StandardNormal) };
        Pose2::new(increment.x + sd_t * n(rng), increment.y + sd_t * n(rng), increment.theta + sd_r * n(rng))
    }

    /// A: the pose after `increment`, starting from `world_from_robot_before`.
    pub fn sample_forward<R: Rng + ?Sized>(&self, world_from_robot_before: &Pose2, increment: &Pose2, rng: &mut R) -> Pose2 {
        world_from_robot_before.compose(&self.sample_increment(increment, rng))
    }

    /// Ā: the pose before `increment`, starting from `world_from_robot_after`.
    pub fn sample_reverse<R: Rng + ?Sized>(&self, world_from_robot_after: &Pose2, increment: &Pose2, rng: &mut R) -> Pose2 {
        world_from_robot_after.compose(&self.sample_increment(increment, rng).inverse())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::normalize_angle;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn model() -> MotionModel {
        MotionModel::new(MotionConfig::default())
    }

    fn mean(poses: &[Pose2]) -> Pose2 {
        let n = poses.len() as f64;
        let (sx, sy) = poses.iter().fold((0.0, 0.0), |a, p| (a.0 + p.x, a.1 + p.y));
        let (ss, sc) = poses.iter().fold((0.0, 0.0), |a, p| (a.0 + p.theta.sin(), a.1 + p.theta.cos()));
        Pose2::new(sx / n, sy / n, ss.atan2(sc))
    }

    #[test]
    fn forward_is_centred_on_the_odometry() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let start = Pose2::new(2.0, -1.0, 0.3);
        let u = Pose2::new(0.5, 0.02, 0.1);
        let draws: Vec<Pose2> = (0..20000).map(|_| m.sample_forward(&start, &u, &mut rng)).collect();
        let got = mean(&draws);
        let want = start * u;
        assert!((got.x - want.x).abs() < 0.005 && (got.y - want.y).abs() < 0.005, "{got:?} vs {want:?}");
        assert!(normalize_angle(got.theta - want.theta).abs() < 0.003);
    }

    #[test]
    fn reverse_is_centred_on_the_pose_before() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(8);
        let before = Pose2::new(-3.0, 4.0, -2.0);
        let u = Pose2::new(0.3, -0.01, -0.2);
        let after = before * u;
        let draws: Vec<Pose2> = (0..20000).map(|_| m.sample_reverse(&after, &u, &mut rng)).collect();
        let got = mean(&draws);
        assert!((got.x - before.x).abs() < 0.005 && (got.y - before.y).abs() < 0.005, "{got:?} vs {before:?}");
        assert!(normalize_angle(got.theta - before.theta).abs() < 0.003);
    }

    #[test]
    fn forward_then_reverse_returns_to_the_start_in_expectation() {
        let m = model();
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let start = Pose2::new(1.0, 1.0, 1.0);
        let steps = [Pose2::new(0.2, 0.0, 0.05), Pose2::new(0.15, 0.01, -0.3), Pose2::new(0.25, -0.02, 0.2)];
        let mut ends = Vec::new();
        for _ in 0..5000 {
            let mut p = start;
            for u in &steps {
                p = m.sample_forward(&p, u, &mut rng);
            }
            for u in steps.iter().rev() {
                p = m.sample_reverse(&p, u, &mut rng);
            }
            ends.push(p);
        }
        let got = mean(&ends);
        assert!((got.x - start.x).abs() < 0.01 && (got.y - start.y).abs() < 0.01, "{got:?}");
        assert!(normalize_angle(got.theta - start.theta).abs() < 0.005);
        // And the noise is real: the draws spread out.
        let spread = ends.iter().map(|p| (p.x - got.x).powi(2)).sum::<f64>() / ends.len() as f64;
        assert!(spread.sqrt() > 0.01);
    }

    #[test]
    fn noise_grows_with_motion() {
        let m = model();
        let (t0, r0) = m.noise_std(&Pose2::IDENTITY);
        let (t1, r1) = m.noise_std(&Pose2::new(1.0, 0.0, 0.5));
        assert!(t1 > t0 && r1 > r0);
        assert_eq!((t0, r0), (MotionConfig::default().min_translation_noise_m, MotionConfig::default().min_rotation_noise_rad));
    }
}
