//! A [`CarmenLog`] built from arrays rather than read from a file: the way scans and
//! odometry from other formats (ROS bags, read in Python) reach the engine.
//!
//! Scans get `odom: None`, so [`CarmenLog::scan_odometry`] interpolates the odometry
//! records at each scan's stamp, as for RAWLASER messages (or, with
//! [`ScanOdometry::Latest`](super::carmen::ScanOdometry), holds the last one before
//! the scan). The `line` of a scan or an odometry record is its 1-based position in
//! the source's record order: `scan_lines` / `odom_lines` where given (a bag's messages
//! as written), else scans and odometry merged by stamp (odometry first at equal
//! stamps). A detection's `line` is its 1-based index among the detections. Bad values (non-finite stamps or
//! poses, mismatched lengths, an impossible scan geometry) are an
//! [`ParseError::Invalid`] naming the source, the record and the field; nothing panics.

use super::carmen::{CarmenLog, LaserScan, OdomRecord, ParseError, RobotSeen, MAX_READINGS};
use crate::geometry::Pose2;

/// The records of one robot's log as arrays; index i of each `scan_*` vector is scan
/// i, and so on.
#[derive(Clone, Debug, Default)]
pub struct LogArrays {
    pub scan_stamps_secs: Vec<f64>,
    pub ranges_m: Vec<Vec<f32>>,
    pub angle_min_rad: Vec<f64>,
    pub angle_increment_rad: Vec<f64>,
    /// Readings `>=` this are "no return" (non-finite readings are too).
    pub max_range_m: Vec<f64>,
    /// The laser's mount pose in the robot frame, the same for every scan.
    pub robot_from_laser: Pose2,
    pub odom_stamps_secs: Vec<f64>,
    /// world_from_robot in the odometry frame.
    pub odom_poses: Vec<Pose2>,
    /// Each scan's and odometry record's position in the source's record order
    /// (distinct, from 1; gaps allowed), or both empty: merged by stamp.
    pub scan_lines: Vec<usize>,
    pub odom_lines: Vec<usize>,
    pub detection_stamps_secs: Vec<f64>,
    pub detection_names: Vec<String>,
    /// The observed robot's centre in the observer's robot frame.
    pub detection_poses: Vec<Pose2>,
}

impl CarmenLog {
    /// Builds a log from arrays; `source` names it in messages (a bag's path, say).
    ///
    /// # Errors
    /// [`ParseError::Invalid`] for mismatched lengths or a non-finite or impossible
    /// value, [`ParseError::Empty`] if there is no scan.
    pub fn from_arrays(source: &str, a: LogArrays) -> Result<CarmenLog, ParseError> {
        let invalid = |message: String| ParseError::Invalid { path: source.to_string(), message };
        let n = a.scan_stamps_secs.len();
        for (name, len) in [
            ("ranges", a.ranges_m.len()),
            ("angle_min", a.angle_min_rad.len()),
            ("angle_increment", a.angle_increment_rad.len()),
            ("max_range", a.max_range_m.len()),
        ] {
            if len != n {
                return Err(invalid(format!("{n} scan stamps but {len} {name} values")));
            }
        }
        if a.odom_poses.len() != a.odom_stamps_secs.len() {
            return Err(invalid(format!(
                "{} odometry stamps but {} odometry poses",
                a.odom_stamps_secs.len(),
                a.odom_poses.len()
            )));
        }
        let d = a.detection_stamps_secs.len();
        if a.detection_names.len() != d || a.detection_poses.len() != d {
            return Err(invalid(format!(
                "{d} detection stamps but {} names and {} poses",
                a.detection_names.len(),
                a.detection_poses.len()
            )));
        }
        if n == 0 {
            return Err(ParseError::Empty { path: source.to_string(), message: format!("no laser scans in {source}") });
        }
        let (scan_lines, odom_lines) = record_lines(&a).map_err(invalid)?;
        let finite_pose = |p: &Pose2| p.x.is_finite() && p.y.is_finite() && p.theta.is_finite();
        if !finite_pose(&a.robot_from_laser) {
            return Err(invalid(format!("the laser mount pose {:?} is not finite", a.robot_from_laser)));
        }

        let robot_from_laser = Pose2::new(a.robot_from_laser.x, a.robot_from_laser.y, a.robot_from_laser.theta);
        let mut scans = Vec::with_capacity(n);
        for (i, ranges_m) in a.ranges_m.into_iter().enumerate() {
            let field = |name: &str, message: String| invalid(format!("scan {} field '{name}': {message}", i + 1));
            let stamp_secs = a.scan_stamps_secs[i];
            if !stamp_secs.is_finite() {
                return Err(field("stamp", format!("not finite: {stamp_secs}")));
            }
            let (angle_min_rad, angle_increment_rad, max_range_m) =
                (a.angle_min_rad[i], a.angle_increment_rad[i], a.max_range_m[i]);
            if !angle_min_rad.is_finite() {
                return Err(field("angle_min", format!("not finite: {angle_min_rad}")));
            }
            if !(angle_increment_rad.is_finite() && angle_increment_rad != 0.0) {
                return Err(field("angle_increment", format!("must be finite and non-zero, got {angle_increment_rad}")));
            }
            if !(max_range_m > 0.0) {
                return Err(field("max_range", format!("must be positive, got {max_range_m}")));
            }
            if ranges_m.is_empty() || ranges_m.len() > MAX_READINGS {
                return Err(field("ranges", format!("{} readings (1 to {MAX_READINGS} accepted)", ranges_m.len())));
            }
            scans.push(LaserScan {
                stamp_secs,
                line: scan_lines[i],
                laser_id: 1,
                angle_min_rad,
                angle_increment_rad,
                max_range_m,
                ranges_m,
                robot_from_laser,
                odom: None,
            });
        }
        let mut odometry = Vec::with_capacity(a.odom_poses.len());
        for (i, (&stamp_secs, pose)) in a.odom_stamps_secs.iter().zip(&a.odom_poses).enumerate() {
            if !stamp_secs.is_finite() || !finite_pose(pose) {
                return Err(invalid(format!("odometry record {}: stamp {stamp_secs} or pose {pose:?} is not finite", i + 1)));
            }
            odometry.push(OdomRecord { stamp_secs, line: odom_lines[i], pose: Pose2::new(pose.x, pose.y, pose.theta) });
        }
        let mut detections = Vec::with_capacity(d);
        for (i, ((&stamp_secs, name), pose)) in
            a.detection_stamps_secs.iter().zip(a.detection_names).zip(&a.detection_poses).enumerate()
        {
            if !stamp_secs.is_finite() || !finite_pose(pose) {
                return Err(invalid(format!("detection {}: stamp {stamp_secs} or pose {pose:?} is not finite", i + 1)));
            }
            if name.is_empty() || name.chars().any(char::is_whitespace) {
                return Err(invalid(format!("detection {}: robot name {name:?} is empty or has white space", i + 1)));
            }
            detections.push(RobotSeen { stamp_secs, line: i + 1, observed: name, observed_in_observer: *pose });
        }
        let line_count = scans.len() + odometry.len() + detections.len();
        Ok(CarmenLog { source: source.to_string(), scans, odometry, detections, line_count, ..CarmenLog::default() })
    }
}

/// The `line` of each scan and odometry record (see the module doc).
fn record_lines(a: &LogArrays) -> Result<(Vec<usize>, Vec<usize>), String> {
    let (n, m) = (a.scan_stamps_secs.len(), a.odom_stamps_secs.len());
    if a.scan_lines.is_empty() && a.odom_lines.is_empty() {
        // Merged by stamp, odometry first at equal stamps (as interpolation sees it).
        let mut order: Vec<(f64, u8, usize)> = (0..m).map(|i| (a.odom_stamps_secs[i], 0, i)).collect();
        order.extend((0..n).map(|i| (a.scan_stamps_secs[i], 1, i)));
        order.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let (mut scan_lines, mut odom_lines) = (vec![0; n], vec![0; m]);
        for (k, &(_, kind, i)) in order.iter().enumerate() {
            if kind == 0 {
                odom_lines[i] = k + 1
            } else {
                scan_lines[i] = k + 1
            }
        }
        return Ok((scan_lines, odom_lines));
    }
    if a.scan_lines.len() != n || a.odom_lines.len() != m {
        return Err(format!(
            "{n} scans and {m} odometry records but {} scan_lines and {} odom_lines (give both, or neither)",
            a.scan_lines.len(),
            a.odom_lines.len()
        ));
    }
    let mut all: Vec<usize> = a.scan_lines.iter().chain(&a.odom_lines).copied().collect();
    all.sort_unstable();
    if all.first() == Some(&0) {
        return Err("scan_lines and odom_lines count from 1".to_string());
    }
    if let Some(w) = all.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("record position {} is given twice in scan_lines and odom_lines", w[0]));
    }
    Ok((a.scan_lines.clone(), a.odom_lines.clone()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arrays(n: usize) -> LogArrays {
        LogArrays {
            scan_stamps_secs: (0..n).map(|i| i as f64 * 0.1).collect(),
            ranges_m: vec![vec![1.0, 2.0, f32::INFINITY]; n],
            angle_min_rad: vec![-1.0; n],
            angle_increment_rad: vec![1.0; n],
            max_range_m: vec![10.0; n],
            robot_from_laser: Pose2::new(0.1, 0.0, 0.0),
            odom_stamps_secs: vec![0.0, 1.0],
            odom_poses: vec![Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.0, 0.0, 0.0)],
            ..LogArrays::default()
        }
    }

    #[test]
    fn scans_take_interpolated_odometry() {
        let log = CarmenLog::from_arrays("t", arrays(3)).expect("valid arrays");
        let poses = log.scan_odometry(&log.scans_of(1)).expect("odometry");
        assert!((poses[2].x - 0.2).abs() < 1e-12);
        assert_eq!(log.scans[1].robot_from_laser, Pose2::new(0.1, 0.0, 0.0));
    }

    #[test]
    fn record_order_picks_the_held_odometry() {
        use crate::io::carmen::ScanOdometry;
        // Without an order, scans and odometry merge by stamp: scan 3 (t = 0.2) lies
        // between the records at 0.0 and 1.0 and holds the first.
        let log = CarmenLog::from_arrays("t", arrays(3)).expect("valid arrays");
        assert_eq!(log.scans.iter().map(|s| s.line).collect::<Vec<_>>(), vec![2, 3, 4]);
        assert_eq!(log.odometry.iter().map(|r| r.line).collect::<Vec<_>>(), vec![1, 5]);
        let held = log.scan_odometry_by(&log.scans_of(1), ScanOdometry::Latest).expect("odometry");
        assert!(held.iter().all(|p| *p == Pose2::IDENTITY), "{held:?}");
        // With an order, the record written last before the scan, whatever its stamp.
        let mut a = arrays(3);
        a.scan_lines = vec![1, 3, 4];
        a.odom_lines = vec![5, 2];
        let log = CarmenLog::from_arrays("t", a).expect("valid arrays");
        let held = log.scan_odometry_by(&log.scans_of(1), ScanOdometry::Latest).expect("odometry");
        // Scan 1 comes before any record: the first one in record order (odom 2).
        assert_eq!(held, vec![Pose2::new(1.0, 0.0, 0.0); 3]);
        let interpolated = log.scan_odometry(&log.scans_of(1)).expect("odometry");
        assert!((interpolated[2].x - 0.2).abs() < 1e-12);
        for (scan_lines, odom_lines, needle) in
            [(vec![1, 2, 3], vec![4], "give both"), (vec![0, 2, 3], vec![4, 5], "from 1"), (vec![1, 2, 3], vec![3, 4], "twice")]
        {
            let mut a = arrays(3);
            (a.scan_lines, a.odom_lines) = (scan_lines, odom_lines);
            let e = CarmenLog::from_arrays("b.bag", a).unwrap_err().to_string();
            assert!(e.contains("b.bag") && e.contains(needle), "{e}");
        }
    }

    #[test]
    fn bad_values_are_errors_not_panics() {
        let mut a = arrays(3);
        a.scan_stamps_secs[1] = f64::NAN;
        let e = CarmenLog::from_arrays("b.bag", a).unwrap_err().to_string();
        assert!(e.contains("b.bag") && e.contains("scan 2") && e.contains("stamp"), "{e}");
        let mut a = arrays(3);
        a.ranges_m.pop();
        assert!(CarmenLog::from_arrays("b", a).unwrap_err().to_string().contains("3 scan stamps but 2 ranges"));
        let mut a = arrays(3);
        a.odom_poses.pop();
        assert!(CarmenLog::from_arrays("b", a).is_err());
        let mut a = arrays(2);
        a.max_range_m[0] = f64::NAN;
        assert!(CarmenLog::from_arrays("b", a).is_err());
        assert!(matches!(CarmenLog::from_arrays("b", arrays(0)), Err(ParseError::Empty { .. })));
    }
}
