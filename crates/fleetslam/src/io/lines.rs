//! CARMEN lines written: one record each (`odom_line`, `robotlaser_line`,
//! `robotseen_line`, as the reader in `io/carmen.rs` accepts them; the simulator
//! writes its logs with them), and a whole log back as lines (a bag replayed by a
//! networked node goes over the wire, and into the node's logs, in the same text form
//! as a CARMEN log).

use crate::geometry::Pose2;
use crate::io::carmen::{CarmenLog, ParseError, ScanOdometry};
use std::fmt::Write as _;

/// `ODOM x y theta tv rv accel ipc_timestamp host logger_timestamp`.
pub fn odom_line(out: &mut String, odom: &Pose2, tv_mps: f64, rv_rps: f64, stamp_secs: f64, host: &str) {
    let _ = writeln!(
        out,
        "ODOM {:.6} {:.6} {:.6} {:.6} {:.6} 0.000000 {stamp_secs:.6} {host} {stamp_secs:.6}",
        odom.x, odom.y, odom.theta, tv_mps, rv_rps
    );
}

/// The geometry of the laser's beams, as ROBOTLASER writes it.
#[derive(Clone, Copy, Debug)]
pub struct BeamGeometry {
    pub start_angle_rad: f64,
    pub field_of_view_rad: f64,
    pub resolution_rad: f64,
    pub max_range_m: f64,
}

/// `ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range
/// accuracy remission_mode num_readings ranges.. num_remissions(0) laser_pose(3)
/// robot_pose(3) laser_tv laser_rv forward_safety_dist side_safety_dist turn_axis
/// ipc_timestamp host logger_timestamp`, both poses in the odometry frame.
#[allow(clippy::too_many_arguments)]
pub fn robotlaser_line(
    out: &mut String,
    geometry: &BeamGeometry,
    ranges_m: &[f64],
    odom_from_laser: &Pose2,
    odom_from_robot: &Pose2,
    tv_mps: f64,
    rv_rps: f64,
    stamp_secs: f64,
    host: &str,
) {
    let g = geometry;
    let _ = write!(
        out,
        "ROBOTLASER1 0 {:.9} {:.9} {:.9} {:.3} 0.010 0 {}",
        g.start_angle_rad,
        g.field_of_view_rad,
        g.resolution_rad,
        g.max_range_m,
        ranges_m.len()
    );
    for r in ranges_m {
        let _ = write!(out, " {r:.3}");
    }
    let (l, p) = (odom_from_laser, odom_from_robot);
    let _ = writeln!(
        out,
        " 0 {:.6} {:.6} {:.6} {:.6} {:.6} {:.6} {tv_mps:.6} {rv_rps:.6} 0.000 0.000 0.000 {stamp_secs:.6} {host} {stamp_secs:.6}",
        l.x, l.y, l.theta, p.x, p.y, p.theta
    );
}

/// `ROBOTSEEN observed x y theta ipc_timestamp host logger_timestamp`: the observed
/// robot's centre in the observer's robot frame.
pub fn robotseen_line(out: &mut String, observed: &str, observer_from_observed: &Pose2, stamp_secs: f64, host: &str) {
    let p = observer_from_observed;
    let _ = writeln!(out, "ROBOTSEEN {observed} {:.6} {:.6} {:.6} {stamp_secs:.6} {host} {stamp_secs:.6}", p.x, p.y, p.theta);
}

/// The log's ODOM records, one laser's scans (as ROBOTLASER lines with their
/// odometry, the message's own or else as `how` says) and its ROBOTSEEN detections, one
/// line each (no newline), in time order; at one stamp ODOM, then ROBOTSEEN, then the
/// scan. The reader gives back the same records (ranges to the millimetre).
///
/// # Errors
/// As [`CarmenLog::scan_odometry`]: a scan with no odometry at all.
pub fn carmen_lines(log: &CarmenLog, laser_id: u8, how: ScanOdometry, host: &str) -> Result<Vec<String>, ParseError> {
    let scans = log.scans_of(laser_id);
    let odometry = log.scan_odometry_by(&scans, how)?;
    let mut lines: Vec<(f64, u8, String)> = Vec::with_capacity(scans.len() + log.odometry.len() + log.detections.len());
    for o in &log.odometry {
        let mut s = String::new();
        odom_line(&mut s, &o.pose, 0.0, 0.0, o.stamp_secs, host);
        lines.push((o.stamp_secs, 0, s));
    }
    for d in &log.detections {
        let mut s = String::new();
        robotseen_line(&mut s, &d.observed, &d.observed_in_observer, d.stamp_secs, host);
        lines.push((d.stamp_secs, 1, s));
    }
    for (scan, odom_from_robot) in scans.into_iter().zip(odometry) {
        let n = scan.ranges_m.len();
        let geometry = BeamGeometry {
            start_angle_rad: scan.angle_min_rad,
            field_of_view_rad: scan.angle_increment_rad * n.saturating_sub(1) as f64,
            resolution_rad: scan.angle_increment_rad,
            max_range_m: scan.max_range_m,
        };
        let ranges: Vec<f64> = scan.ranges_m.iter().map(|&r| f64::from(r)).collect();
        let odom_from_laser = odom_from_robot * scan.robot_from_laser;
        let mut s = String::new();
        robotlaser_line(&mut s, &geometry, &ranges, &odom_from_laser, &odom_from_robot, 0.0, 0.0, scan.stamp_secs, host);
        lines.push((scan.stamp_secs, 2, s));
    }
    lines.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    Ok(lines.into_iter().map(|(_, _, s)| s.trim_end().to_string()).collect())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::io::carmen::parse_carmen_piece;

    #[test]
    fn lines_read_back_as_the_same_records() {
        let text = "ODOM 0.0 0.0 0.0 0 0 0 1.0 h 1.0\n\
                    ROBOTLASER1 0 -1.5707963 3.1415926 1.5707963 20.0 0.01 0 3 1.0 2.0 20.0 0 0.1 0 0 0.0 0.0 0.0 0 0 0 0 0 1.5 h 1.5\n\
                    ROBOTSEEN b 1.0 0.5 0.2 1.6 h 1.6\n\
                    ODOM 1.0 0.0 0.0 0 0 0 2.0 h 2.0\n";
        let log = parse_carmen_piece(text, "t.clf", 1).unwrap();
        let lines = carmen_lines(&log, 1, ScanOdometry::Interpolate, "h").unwrap();
        assert_eq!(lines.len(), 4);
        assert!(lines[1].starts_with("ROBOTLASER1 ") && lines[2].starts_with("ROBOTSEEN b "), "{lines:?}");
        let back = parse_carmen_piece(&(lines.join("\n") + "\n"), "back.clf", 1).unwrap();
        assert_eq!(back.scans.len(), 1);
        let (a, b) = (&log.scans[0], &back.scans[0]);
        assert_eq!(a.ranges_m, b.ranges_m);
        assert!((a.angle_min_rad - b.angle_min_rad).abs() < 1e-8 && (a.angle_increment_rad - b.angle_increment_rad).abs() < 1e-8);
        assert!((a.robot_from_laser.x - b.robot_from_laser.x).abs() < 1e-6);
        assert_eq!(back.detections[0].observed, "b");
        assert_eq!(back.odometry.len(), 2);
    }

    #[test]
    fn a_piece_without_scans_is_no_error_and_keeps_its_line_numbers() {
        let log = parse_carmen_piece("ODOM 0 0 0 0 0 0 1.0 h 1.0\n", "t.clf", 41).unwrap();
        assert_eq!(log.odometry[0].line, 41);
        let e = parse_carmen_piece("ODOM 0 0 zero 0 0 0 1.0 h 1.0\n", "t.clf", 7).unwrap_err();
        assert!(e.to_string().starts_with("t.clf:7: ODOM"), "{e}");
    }
}
