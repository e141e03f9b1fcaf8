//! The team dataset's `team.toml` (see the team formats: `DIR/<robot>.clf`,
//! `DIR/team.toml`); the CARMEN lines are written by `io/lines.rs`.

use super::config::DetectorConfig;
use crate::geometry::Pose2;
use std::fmt::Write as _;

/// `team.toml`: the origin robot, the robots' radius, that they show in each other's
/// scans (the simulated laser sees the other robots' discs), the detector's noise and
/// each robot's true pose at its first scan (world frame).
pub fn team_toml(names: &[String], radius_m: f64, detector: &DetectorConfig, initial_poses: &[Pose2]) -> String {
    let mut s = String::from("# fleetslam simulator: the team of this dataset\n");
    let origin = names.first().map(String::as_str).unwrap_or("robot0");
    let _ = writeln!(s, "origin = \"{origin}\"\nrobot_radius_m = {}\nteammates_in_scans = true\n", toml_float(radius_m));
    let _ = writeln!(
        s,
        "[detector]\nrange_m = {}\nsigma_xy_m = {}\nsigma_theta_rad = {}\n",
        toml_float(detector.range_m),
        toml_float(detector.sigma_xy_m),
        toml_float(detector.sigma_theta_rad)
    );
    s.push_str("[initial_poses]\n");
    for (name, p) in names.iter().zip(initial_poses) {
        let _ = writeln!(s, "{name} = [{:.6}, {:.6}, {:.6}]", p.x, p.y, p.theta);
    }
    s
}

/// A float TOML reads as a float (always a dot).
fn toml_float(v: f64) -> String {
    let s = format!("{v}");
    if s.contains(['.', 'e', 'i', 'N']) {
        s
    } else {
        format!("{s}.0")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::io::carmen::parse_carmen;
    use crate::io::lines::{odom_line, robotlaser_line, robotseen_line, BeamGeometry};

    #[test]
    fn lines_parse_with_the_reader() {
        let mut s = String::from("# fleetslam simulator test\n");
        let odom = Pose2::new(1.0, -2.0, 0.5);
        let laser = odom * Pose2::new(0.1, 0.0, 0.0);
        odom_line(&mut s, &odom, 0.3, -0.1, 10.0, "sim");
        let g = BeamGeometry {
            start_angle_rad: -std::f64::consts::FRAC_PI_2,
            field_of_view_rad: std::f64::consts::PI,
            resolution_rad: std::f64::consts::PI / 4.0,
            max_range_m: 20.0,
        };
        robotlaser_line(&mut s, &g, &[1.0, 2.5, 20.0, 3.0, 4.0], &laser, &odom, 0.3, -0.1, 10.0, "sim");
        robotseen_line(&mut s, "robot1", &Pose2::new(1.5, 0.2, -3.0), 10.0, "sim");
        let log = parse_carmen(s.as_bytes(), "t.clf").unwrap();
        assert_eq!((log.scans.len(), log.odometry.len(), log.detections.len()), (1, 1, 1));
        let scan = &log.scans[0];
        assert_eq!(scan.ranges_m.len(), 5);
        assert!((scan.robot_from_laser.x - 0.1).abs() < 1e-5 && scan.robot_from_laser.theta.abs() < 1e-5);
        assert!((scan.odom.unwrap().x - 1.0).abs() < 1e-9);
        assert_eq!(scan.max_range_m, 20.0);
        assert_eq!(log.detections[0].observed, "robot1");
        let t = team_toml(&["robot0".into(), "robot1".into()], 0.2, &DetectorConfig::default(), &[odom, laser]);
        let v: toml::Value = toml::from_str(&t).unwrap();
        assert_eq!(v["origin"].as_str(), Some("robot0"));
        assert_eq!(v["teammates_in_scans"].as_bool(), Some(true));
        assert_eq!(v["detector"]["range_m"].as_float(), Some(8.0));
        assert_eq!(v["initial_poses"]["robot1"].as_array().unwrap().len(), 3);
    }
}
