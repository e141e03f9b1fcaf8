//! The format-neutral input below every mapper: a log's scans as the mappers keep
//! them (`ScanRecord`), each with its odometry pose and the config's geometry
//! overrides in place (`scan_records`), and what the motion source gives between
//! them (`odometry_moves`, `chain_by_motion`).
//!
//! Layers: `io` (the CARMEN reader, bag arrays) gives a `CarmenLog`; this module
//! turns it into records; the front end, the single-robot mapper and the team read
//! records. The one decimation rule is `config::DecimationConfig::keeps`; the masks
//! of detected robots are `models::scan::detection_discs`, beside `PreparedScan`.

use crate::config::{InputConfig, SensorConfig};
use crate::geometry::Pose2;
use crate::io::carmen::{CarmenLog, LaserScan, ParseError};
use crate::models::PreparedScan;

#[derive(Debug, thiserror::Error)]
pub enum InputError {
    #[error(transparent)]
    Parse(#[from] ParseError),
    #[error("{source_name}: no scans from laser {laser_id} (the log has {total} scans in all; set [input] laser_id)")]
    NoScans { source_name: String, laser_id: u8, total: usize },
}

/// One scan as the mapper keeps it.
#[derive(Clone, Debug)]
pub struct ScanRecord {
    pub stamp_secs: f64,
    /// world_from_robot in the odometry frame.
    pub odom: Pose2,
    pub scan: LaserScan,
}

impl ScanRecord {
    /// The scan's end points, prepared once for the front end and all particles.
    pub fn prepare(&self, sensor: &SensorConfig) -> PreparedScan {
        let s = &self.scan;
        PreparedScan::new(&s.ranges_m, s.angle_min_rad, s.angle_increment_rad, s.max_range_m, &s.robot_from_laser, sensor)
    }
}

/// The scans of the `[input]` laser of a log, each with its odometry pose (as
/// `[input] scan_odometry` says for scans without their own) and with the `[input]`
/// geometry overrides in place: what the filter and the front end get.
pub fn scan_records(log: &CarmenLog, input: &InputConfig) -> Result<Vec<ScanRecord>, InputError> {
    let laser_id = input.laser_id;
    let scans = log.scans_of(laser_id);
    if scans.is_empty() {
        return Err(InputError::NoScans { source_name: log.source.clone(), laser_id, total: log.scans.len() });
    }
    Ok(records_of(log, &scans, input)?)
}

/// [`scan_records`] of the given scans (none is fine).
///
/// # Errors
/// As [`CarmenLog::scan_odometry`]: a scan with no odometry at all.
pub fn records_of(log: &CarmenLog, scans: &[&LaserScan], input: &InputConfig) -> Result<Vec<ScanRecord>, ParseError> {
    let odometry = log.scan_odometry_by(scans, input.scan_odometry)?;
    Ok(scans
        .iter()
        .zip(odometry)
        .map(|(&scan, odom)| {
            let mut scan = scan.clone();
            input.override_geometry(&mut scan);
            ScanRecord { stamp_secs: scan.stamp_secs, odom, scan }
        })
        .collect())
}

/// Whether the records' odometry moves at all: a log without odometry has it filled
/// in as a constant, and the front end should then predict without it.
pub fn odometry_moves(records: &[ScanRecord]) -> bool {
    records.len() == 1 || records.windows(2).any(|w| w[0].odom != w[1].odom)
}

/// Poses for every scan: at the path's own scans their filtered pose, elsewhere the
/// last filtered pose moved by the motion source since (`motion_poses`, one per scan).
/// Scans before the path's first are chained backwards from it.
pub fn chain_by_motion(motion_poses: &[Pose2], path: &[(u32, Pose2)]) -> Vec<Pose2> {
    let Some(&(first_tag, first_pose)) = path.first() else {
        return motion_poses.to_vec();
    };
    let mut out = Vec::with_capacity(motion_poses.len());
    let mut anchor = (first_tag as usize, first_pose);
    let mut k = 0;
    for (i, pose_i) in motion_poses.iter().enumerate() {
        while k < path.len() && (path[k].0 as usize) <= i {
            anchor = (path[k].0 as usize, path[k].1);
            k += 1;
        }
        let (j, pose_j) = anchor;
        out.push(pose_j * motion_poses[j.min(motion_poses.len() - 1)].between(pose_i));
    }
    out
}
