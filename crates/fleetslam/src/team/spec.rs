//! What a team is made of: its spec (team.toml's origin, robot radius, detector
//! noise, initial poses), each robot's data, and the errors of a team that cannot be
//! mapped.

use super::*;

/// What a team dataset says about the team as a whole (its `team.toml`).
#[derive(Clone, Debug)]
pub struct TeamSpec {
    /// The robot that seeds the map; its first pose defines the map frame.
    pub origin: String,
    pub robot_radius_m: f64,
    /// Detector noise (standard deviations), used to spread the joining robot's
    /// pose over the particles.
    pub detector_sigma_xy_m: f64,
    pub detector_sigma_theta_rad: f64,
    /// Each robot's pose at its first scan, in one common frame (known mode).
    pub initial_poses: BTreeMap<String, Pose2>,
    /// Whether the robots show in each other's scans (their lasers see the others'
    /// bodies, as the simulator's do). Then a match that would join a robot where a
    /// robot in the map sees through it, or where its own scan sees through one, does
    /// not count (`team/overlap.rs`). False when unknown: a laser mounted above the
    /// other robots, or a team cut from one robot's log (`bench/real_team.py`), whose
    /// robots are that robot at other times.
    pub teammates_in_scans: bool,
}

/// One robot's data.
#[derive(Clone, Debug)]
pub struct TeamRobotData {
    pub name: String,
    pub source: String,
    pub records: Vec<ScanRecord>,
    pub detections: Vec<RobotSeen>,
}

impl TeamRobotData {
    /// A robot's data from its log: one laser's scans with their odometry, and the
    /// log's ROBOTSEEN lines.
    pub fn from_log(name: &str, log: &CarmenLog, input: &InputConfig) -> Result<Self, InputError> {
        Ok(TeamRobotData {
            name: name.to_string(),
            source: log.source.clone(),
            records: scan_records(log, input)?,
            detections: log.detections.clone(),
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TeamError {
    #[error("the team has no robots")]
    NoRobots,
    #[error("origin robot {0:?} is not in the team (robots: {1})")]
    UnknownOrigin(String, String),
    #[error("robot {0:?} appears twice in the team")]
    DuplicateRobot(String),
    #[error("known mode needs every robot's initial pose; team.toml [initial_poses] lacks {0}")]
    MissingInitialPoses(String),
    #[error("robot {0:?} has no scans")]
    NoScans(String),
    #[error("robot index {0} is not in the team (team of {1})")]
    NoSuchRobot(usize, usize),
    #[error("robot {0:?} has ended its data; nothing more can be pushed for it")]
    RobotEnded(String),
    #[error(transparent)]
    Parse(#[from] ParseError),
    #[error(transparent)]
    Config(#[from] ConfigError),
}
