//! A laser scan prepared once for all particles: beam end points in the robot frame.

use crate::config::{SensorConfig, TeamConfig};
use crate::geometry::Pose2;

/// End points in the robot frame, split by what the models do with them.
#[derive(Clone, Debug, Default)]
pub struct PreparedScan {
    /// The laser's position in the robot frame (where every beam starts).
    pub origin_in_robot: (f64, f64),
    /// End points of beams with a usable return: occupied in M, scored in S.
    pub hits_in_robot: Vec<(f64, f64)>,
    /// Ends of no-return and beyond-usable-range beams, cut at the usable range, when
    /// `clear_on_no_return` is set: M clears the space up to them (end included); S
    /// ignores them. (Logs code "no return" differently, e.g. 81.9 or 50.0 m, so a
    /// reading beyond the usable range is taken as one.)
    pub clear_ends_in_robot: Vec<(f64, f64)>,
    /// The subset of `hits_in_robot` scored by S (every `beam_step`-th beam).
    pub scored_in_robot: Vec<(f64, f64)>,
    /// The farthest end point's distance from the robot centre (m).
    pub reach_m: f64,
}

impl PreparedScan {
    /// `ranges_m[i]` is at angle `angle_min_rad + i * angle_increment_rad` in the laser
    /// frame; readings at or beyond `max_range_m`, or not positive, are no-returns.
    pub fn new(
        ranges_m: &[f32],
        angle_min_rad: f64,
        angle_increment_rad: f64,
        max_range_m: f64,
        robot_from_laser: &Pose2,
        config: &SensorConfig,
    ) -> Self {
        let mut scan = PreparedScan { origin_in_robot: (robot_from_laser.x, robot_from_laser.y), ..Default::default() };
        let usable = config.usable_range_m.min(max_range_m);
        for (i, &r) in ranges_m.iter().enumerate() {
            let r = r as f64;
            let angle = angle_min_rad + i as f64 * angle_increment_rad;
            let (s, c) = angle.sin_cos();
            let no_return = !(r.is_finite() && r > 0.0) || r >= max_range_m;
            if no_return || r > usable {
                if config.clear_on_no_return {
                    scan.clear_ends_in_robot.push(robot_from_laser.transform_point(usable * c, usable * s));
                }
                continue;
            }
            let p = robot_from_laser.transform_point(r * c, r * s);
            scan.hits_in_robot.push(p);
            if i % config.beam_step == 0 {
                scan.scored_in_robot.push(p);
            }
        }
        scan.reach_m = scan.hits_in_robot.iter().chain(&scan.clear_ends_in_robot).map(|&(x, y)| x.hypot(y)).fold(0.0, f64::max);
        scan
    }

    /// A copy without the end points within radius r of any disc (x, y, r) of
    /// `discs` (robot frame): the beams that struck another robot.
    pub fn without_points_near(&self, discs: &[(f64, f64, f64)]) -> PreparedScan {
        let far = |&&(x, y): &&(f64, f64)| discs.iter().all(|&(cx, cy, r)| (x - cx).powi(2) + (y - cy).powi(2) > r * r);
        PreparedScan {
            origin_in_robot: self.origin_in_robot,
            hits_in_robot: self.hits_in_robot.iter().filter(far).copied().collect(),
            clear_ends_in_robot: self.clear_ends_in_robot.clone(),
            scored_in_robot: self.scored_in_robot.iter().filter(far).copied().collect(),
            reach_m: self.reach_m,
        }
    }
}

/// A robot's radius when the data does not say (team.toml `robot_radius_m`).
pub const DEFAULT_ROBOT_RADIUS_M: f64 = 0.2;

/// The discs (x, y, radius; robot frame) that a robot's recent detections of other
/// robots mask out of its scan at `stamp`: each seen robot's radius plus the margin,
/// growing by `robot_speed_mps` with the detection's age, for detections up to
/// `detection_mask_s` old.
pub fn detection_discs<'a>(
    seen: impl IntoIterator<Item = &'a (f64, Pose2)>,
    stamp: f64,
    team: &TeamConfig,
    robot_radius_m: f64,
) -> Vec<(f64, f64, f64)> {
    if team.detection_mask_s <= 0.0 {
        return Vec::new();
    }
    let radius = robot_radius_m + team.teammate_margin_m;
    seen.into_iter()
        .filter(|&&(t, _)| t <= stamp && t >= stamp - team.detection_mask_s)
        .map(|&(t, p)| (p.x, p.y, radius + team.robot_speed_mps * (stamp - t)))
        .collect()
}
