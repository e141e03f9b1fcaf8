//! One config section per component, with every default in this file.
//!
//! `fleetslam config` prints `Config::default()` as TOML; a user's TOML overrides any
//! subset of it, and every run writes the config it used beside its outputs.

use crate::frontend::LodometryConfig;
use crate::geometry::Pose2;
use crate::io::carmen::{LaserScan, ScanOdometry};
use serde::{Deserialize, Serialize};

#[derive(Default, Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub input: InputConfig,
    pub lodometry: LodometryConfig,
    pub decimation: DecimationConfig,
    pub motion: MotionConfig,
    pub sensor: SensorConfig,
    pub refine: RefineConfig,
    pub loops: LoopsConfig,
    pub grid: GridConfig,
    pub filter: FilterConfig,
    pub team: TeamConfig,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{source_name}: {message}")]
    Parse { source_name: String, message: String },
    #[error("{source_name}: [{section}] {field}: {message}")]
    Invalid { source_name: String, section: &'static str, field: &'static str, message: String },
    #[error("{source_name}: [{section}] {message}")]
    Section { source_name: String, section: &'static str, message: String },
}

impl Config {
    /// Parses a TOML text (any subset of the sections) over the defaults and checks it.
    pub fn from_toml(text: &str, source_name: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let start = e.span().map(|s| s.start);
            let (line, col) = start.map(|s| line_col(text, s)).unwrap_or((0, 0));
            let key = start.and_then(|s| key_at(text, s)).map(|k| format!("{k}: ")).unwrap_or_default();
            ConfigError::Parse {
                source_name: source_name.to_string(),
                message: format!("line {line}, column {col}: {key}{}", e.message()),
            }
        })?;
        config.validate(source_name)?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# config could not be written: {e}\n"))
    }

    pub fn validate(&self, source_name: &str) -> Result<(), ConfigError> {
        let bad = |section, field, message: &str| {
            Err(ConfigError::Invalid { source_name: source_name.to_string(), section, field, message: message.to_string() })
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let input = &self.input;
        if input.scan_angle_min_rad.is_some_and(|v| !(v.is_finite() && v.abs() <= 2.0 * std::f64::consts::PI)) {
            return bad(
                "input",
                "scan_angle_min_rad",
                "must be a finite angle in [-2 pi, 2 pi] radians (or absent: each scan's own)",
            );
        }
        if input.scan_angle_increment_rad.is_some_and(|v| !(v.is_finite() && v != 0.0 && v.abs() <= std::f64::consts::PI)) {
            return bad(
                "input",
                "scan_angle_increment_rad",
                "must be a non-zero angle in [-pi, pi] radians (or absent: each scan's own)",
            );
        }
        if let Some(mount) = &input.laser_mount {
            let ok = matches!(mount.as_slice(), &[x, y, theta]
                if x.is_finite() && y.is_finite() && x.abs() <= 100.0 && y.abs() <= 100.0 && theta.is_finite() && theta.abs() <= 2.0 * std::f64::consts::PI);
            if !ok {
                return bad(
                    "input",
                    "laser_mount",
                    &format!(
                        "must be [x, y, theta]: the laser's pose in the robot frame, metres within 100 of the centre and \
                         radians in [-2 pi, 2 pi] (or absent: the input's own), got {mount:?}"
                    ),
                );
            }
        }
        if !positive(self.grid.resolution_m) || self.grid.resolution_m > 10.0 {
            return bad("grid", "resolution_m", "must be in (0, 10] metres");
        }
        if !(self.grid.occupied_log_odds > 0.0) {
            return bad("grid", "occupied_log_odds", "must be > 0");
        }
        if !(self.grid.free_log_odds < 0.0) {
            return bad("grid", "free_log_odds", "must be < 0");
        }
        if !(self.grid.particle_free_m >= 0.0) {
            return bad("grid", "particle_free_m", "must be >= 0 metres (inf for whole beams)");
        }
        if !(self.grid.clamp_log_odds > 0.0) {
            return bad("grid", "clamp_log_odds", "must be > 0");
        }
        if self.filter.particles == 0 || self.filter.particles > 1_000_000 {
            return bad("filter", "particles", "must be between 1 and 1000000");
        }
        if !(0.0..=1.0).contains(&self.filter.resample_threshold) {
            return bad("filter", "resample_threshold", "must be in [0, 1]");
        }
        for (field, v) in [
            ("translation_noise_per_m", self.motion.translation_noise_per_m),
            ("translation_noise_per_rad", self.motion.translation_noise_per_rad),
            ("rotation_noise_per_rad", self.motion.rotation_noise_per_rad),
            ("rotation_noise_per_m", self.motion.rotation_noise_per_m),
            ("min_translation_noise_m", self.motion.min_translation_noise_m),
            ("min_rotation_noise_rad", self.motion.min_rotation_noise_rad),
        ] {
            if !non_negative(v) {
                return bad("motion", field, "must be a finite number >= 0");
            }
        }
        if !positive(self.sensor.usable_range_m) {
            return bad("sensor", "usable_range_m", "must be > 0");
        }
        if !positive(self.sensor.hit_sigma_m) {
            return bad("sensor", "hit_sigma_m", "must be > 0");
        }
        if !non_negative(self.sensor.search_radius_m) || self.sensor.search_radius_m > 2.0 {
            return bad("sensor", "search_radius_m", "must be in [0, 2] metres");
        }
        if self.sensor.beam_step == 0 {
            return bad("sensor", "beam_step", "must be >= 1");
        }
        if !(self.sensor.random_likelihood > 0.0 && self.sensor.random_likelihood < 1.0) {
            return bad("sensor", "random_likelihood", "must be in (0, 1)");
        }
        if !(self.sensor.unknown_likelihood > 0.0 && self.sensor.unknown_likelihood <= 1.0) {
            return bad("sensor", "unknown_likelihood", "must be in (0, 1]");
        }
        if !positive(self.sensor.likelihood_scale) {
            return bad("sensor", "likelihood_scale", "must be > 0");
        }
        if !non_negative(self.refine.linear_step_m) || self.refine.linear_step_m > 1.0 {
            return bad("refine", "linear_step_m", "must be in [0, 1] metres");
        }
        if !non_negative(self.refine.angular_step_rad) || self.refine.angular_step_rad > 1.0 {
            return bad("refine", "angular_step_rad", "must be in [0, 1] radians");
        }
        if !non_negative(self.refine.prior_scale) {
            return bad("refine", "prior_scale", "must be a finite number >= 0");
        }
        if self.refine.halvings > 10 {
            return bad("refine", "halvings", "must be at most 10");
        }
        for (field, v) in [
            ("keyframe_spacing_m", self.loops.keyframe_spacing_m),
            ("min_separation_s", self.loops.min_separation_s),
            ("min_travel_m", self.loops.min_travel_m),
            ("submap_span_m", self.loops.submap_span_m),
            ("sequence_sigma_m", self.loops.sequence_sigma_m),
            ("sequence_sigma_rad", self.loops.sequence_sigma_rad),
            ("shape_edge_m", self.loops.shape_edge_m),
            ("shape_sigma_m", self.loops.shape_sigma_m),
            ("shape_sigma_rad", self.loops.shape_sigma_rad),
            ("wide_min_graph_m", self.loops.wide_min_graph_m),
            ("wide_window_per_m", self.loops.wide_window_per_m),
            ("wide_window_rad_per_m", self.loops.wide_window_rad_per_m),
            ("wide_exclusion_m", self.loops.wide_exclusion_m),
        ] {
            if !non_negative(v) {
                return bad("loops", field, "must be a finite number >= 0");
            }
        }
        if !non_negative(self.loops.max_distance_m) || self.loops.max_distance_m > 20.0 {
            return bad("loops", "max_distance_m", "must be in [0, 20] metres");
        }
        if !non_negative(self.loops.cross_robot_distance_m) || self.loops.cross_robot_distance_m > 20.0 {
            return bad("loops", "cross_robot_distance_m", "must be in [0, 20] metres");
        }
        if !non_negative(self.loops.window_m) || self.loops.window_m > 5.0 {
            return bad("loops", "window_m", "must be in [0, 5] metres");
        }
        if !non_negative(self.loops.window_rad) || self.loops.window_rad > 1.0 {
            return bad("loops", "window_rad", "must be in [0, 1] radians");
        }
        if !(self.loops.min_quality >= 0.0 && self.loops.min_quality <= 1.0) {
            return bad("loops", "min_quality", "must be in [0, 1]");
        }
        if !positive(self.loops.match_points) {
            return bad("loops", "match_points", "must be > 0");
        }
        if self.loops.iterations > 100 {
            return bad("loops", "iterations", "must be at most 100");
        }
        if self.loops.passes > 10 {
            return bad("loops", "passes", "must be at most 10");
        }
        if !non_negative(self.loops.wide_max_window_m) || self.loops.wide_max_window_m > 100.0 {
            return bad("loops", "wide_max_window_m", "must be in [0, 100] metres");
        }
        if !non_negative(self.loops.wide_max_window_rad) || self.loops.wide_max_window_rad > std::f64::consts::PI {
            return bad("loops", "wide_max_window_rad", "must be in [0, pi] radians");
        }
        if !(self.loops.wide_margin >= 0.0 && self.loops.wide_margin < 1.0) {
            return bad("loops", "wide_margin", "must be in [0, 1)");
        }
        if !(1..=20).contains(&self.loops.wide_verify) {
            return bad("loops", "wide_verify", "must be in [1, 20]");
        }
        if let Err(message) = self.lodometry.validate() {
            return Err(ConfigError::Section { source_name: source_name.to_string(), section: "lodometry", message });
        }
        if !non_negative(self.decimation.min_distance_m) {
            return bad("decimation", "min_distance_m", "must be >= 0");
        }
        if !non_negative(self.decimation.min_rotation_rad) {
            return bad("decimation", "min_rotation_rad", "must be >= 0");
        }
        for (field, v) in [
            ("stationary_update_s", self.team.stationary_update_s),
            ("teammate_margin_m", self.team.teammate_margin_m),
            ("teammate_time_s", self.team.teammate_time_s),
            ("join_time_s", self.team.join_time_s),
            ("detection_mask_s", self.team.detection_mask_s),
            ("robot_speed_mps", self.team.robot_speed_mps),
            ("overlap_span_m", self.team.overlap_span_m),
            ("overlap_exclusion_m", self.team.overlap_exclusion_m),
        ] {
            if !non_negative(v) {
                return bad("team", field, "must be a finite number >= 0");
            }
        }
        for (field, v) in [
            ("overlap_min_score", self.team.overlap_min_score),
            ("overlap_min_quality", self.team.overlap_min_quality),
            ("overlap_max_conflict", self.team.overlap_max_conflict),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad("team", field, "must be in [0, 1]");
            }
        }
        if !(self.team.overlap_margin >= 0.0 && self.team.overlap_margin < 1.0) {
            return bad("team", "overlap_margin", "must be in [0, 1)");
        }
        if self.team.overlap_every == 0 {
            return bad("team", "overlap_every", "must be at least 1");
        }
        if !(1..=20).contains(&self.team.overlap_verify) {
            return bad("team", "overlap_verify", "must be in [1, 20]");
        }
        Ok(())
    }
}

/// "[section] key" of a `key = value` line whose value holds `offset`, for parse
/// errors about a value (a wrong type, an unknown variant).
fn key_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let (key, _) = text[start..offset].split_once('=')?;
    let key = key.trim();
    if key.is_empty() || key.starts_with('#') || key.starts_with('[') {
        return None;
    }
    let section = text[..start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('[') && !l.starts_with("[["))
        .map(|l| l.trim_start_matches('[').split(']').next().unwrap_or("").trim().to_string());
    Some(match section {
        Some(section) => format!("[{section}] {key}"),
        None => key.to_string(),
    })
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
    (line, col)
}

/// What feeds the action model: laser-stabilized odometry (the paper's choice,
/// section IV-A) or the log's raw odometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MotionSource {
    Lodometry,
    Odometry,
}

impl MotionSource {
    /// Whether the loop graph's motion edges follow this source rather than the
    /// best particle's path. Lodometry's motion between two nodes, matched scan to
    /// local map, is closer to the truth than the path's, which carries the motion
    /// noise the particles were drawn with; raw odometry's is not.
    pub fn steers_motion_edges(self) -> bool {
        self == MotionSource::Lodometry
    }
}

/// Which scans are read, which pose stream moves the robot between them, and
/// overrides of what the input says about its laser.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// 1 = front laser (FLASER, ROBOTLASER1, RAWLASER1), 2 = rear laser.
    pub laser_id: u8,
    /// "lodometry" (default) or "odometry".
    pub motion: MotionSource,
    /// The odometry of a scan whose message carries none (every ROS bag scan, RAWLASER
    /// lines): "interpolate" (default) at its stamp, or "latest", the last odometry
    /// record before it in the input's record order (see [`ScanOdometry`]).
    pub scan_odometry: ScanOdometry,
    /// Overrides, for every scan of the laser, the angle of beam 0 in the laser frame
    /// (radians); absent: each message's own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scan_angle_min_rad: Option<f64>,
    /// Overrides, for every scan of the laser, the angle between beams (radians);
    /// absent: each message's own.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scan_angle_increment_rad: Option<f64>,
    /// Overrides the laser's mount pose in the robot frame (base_from_laser), as
    /// `[x_m, y_m, theta_rad]`; absent: the input's (a log's pose triples, a bag's
    /// /tf_static).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub laser_mount: Option<Vec<f64>>,
}

impl Default for InputConfig {
    fn default() -> Self {
        InputConfig {
            laser_id: 1,
            motion: MotionSource::Lodometry,
            scan_odometry: ScanOdometry::Interpolate,
            scan_angle_min_rad: None,
            scan_angle_increment_rad: None,
            laser_mount: None,
        }
    }
}

impl InputConfig {
    /// The scan with the configured overrides of its beam angles and mount in place
    /// (a validated config's; the fields not overridden are the message's own).
    pub fn override_geometry(&self, scan: &mut LaserScan) {
        if let Some(angle_min_rad) = self.scan_angle_min_rad {
            scan.angle_min_rad = angle_min_rad;
        }
        if let Some(angle_increment_rad) = self.scan_angle_increment_rad {
            scan.angle_increment_rad = angle_increment_rad;
        }
        if let Some(mount) = self.laser_mount_pose() {
            scan.robot_from_laser = mount;
        }
    }

    /// `laser_mount` as a pose, if set (and three numbers long).
    pub fn laser_mount_pose(&self) -> Option<Pose2> {
        match self.laser_mount.as_deref() {
            Some(&[x, y, theta]) => Some(Pose2::new(x, y, theta)),
            _ => None,
        }
    }
}

/// A scan enters the filter once the robot has moved this far since the last one
/// that did (the paper uses one scan per 0.1 m).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DecimationConfig {
    pub min_distance_m: f64,
    pub min_rotation_rad: f64,
}

impl Default for DecimationConfig {
    fn default() -> Self {
        DecimationConfig { min_distance_m: 0.1, min_rotation_rad: 0.1 }
    }
}

impl DecimationConfig {
    /// The one decimation rule, for one robot and for the team: a scan enters the
    /// filter when the motion source moved the robot `increment` since the last scan
    /// that did, by at least `min_distance_m` or `min_rotation_rad`, or when
    /// `stationary_s` > 0 and that long has passed since it (`[team]
    /// stationary_update_s`, for a robot standing still among moving teammates).
    pub fn keeps(&self, increment: &Pose2, elapsed_s: f64, stationary_s: f64) -> bool {
        let moved = increment.translation_norm() >= self.min_distance_m || increment.theta.abs() >= self.min_rotation_rad;
        moved || (stationary_s > 0.0 && elapsed_s >= stationary_s)
    }
}

/// The action model A: Gaussian noise on the odometry increment, with standard
/// deviations that grow with the distance and angle travelled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Translation std per metre travelled (m/m).
    pub translation_noise_per_m: f64,
    /// Translation std per radian turned (m/rad).
    pub translation_noise_per_rad: f64,
    /// Rotation std per radian turned (rad/rad).
    pub rotation_noise_per_rad: f64,
    /// Rotation std per metre travelled (rad/m).
    pub rotation_noise_per_m: f64,
    /// Floors on the stds, so a robot standing still still explores a little.
    pub min_translation_noise_m: f64,
    pub min_rotation_noise_rad: f64,
}

impl Default for MotionConfig {
    // Sized for laser-stabilized odometry, the default motion source; raw odometry
    // wants about three to five times more (see docs/mapping.md, "Raw odometry").
    fn default() -> Self {
        MotionConfig {
            translation_noise_per_m: 0.02,
            translation_noise_per_rad: 0.02,
            rotation_noise_per_rad: 0.03,
            rotation_noise_per_m: 0.01,
            min_translation_noise_m: 0.005,
            min_rotation_noise_rad: 0.005,
        }
    }
}

/// The sensor model S, evaluated at the beam end points against the particle's map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    /// Readings beyond this are not end points; they only clear space up to it.
    pub usable_range_m: f64,
    /// Use every n-th beam in S (M uses every beam).
    pub beam_step: usize,
    /// Std of the end point's distance to the nearest occupied cell.
    pub hit_sigma_m: f64,
    /// How far around the end point to look for an occupied cell.
    pub search_radius_m: f64,
    /// Likelihood floor of a beam that hits nothing known to be occupied.
    pub random_likelihood: f64,
    /// Likelihood of a beam whose end point lies in unobserved space. (With end
    /// points only in the particles' maps, `configs/end-points.toml` sets it to
    /// `random_likelihood`: most unobserved cells near the robot are free space.)
    pub unknown_likelihood: f64,
    /// Exponent on the scan likelihood: beams are not independent, so their product
    /// is far too peaked (a common tempering of the RBPF weights).
    pub likelihood_scale: f64,
    /// Whether readings at max range clear the space along the beam.
    pub clear_on_no_return: bool,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            usable_range_m: 30.0,
            beam_step: 2,
            hit_sigma_m: 0.05,
            search_radius_m: 0.15,
            random_likelihood: 0.05,
            unknown_likelihood: 0.1,
            likelihood_scale: 0.3,
            clear_on_no_return: false,
        }
    }
}

/// Each particle's drawn pose can be refined by climbing the sensor model against its
/// own map, held near the drawn pose by the action model's density (see
/// `models/refine.rs`). Off by default (the paper's filter). Without loop closing, on
/// Intel it removes the bent early loops that 2 seeds of 6 give (all 6 within
/// 0.026-0.038 m), but it made ACES worse (0.088 against 0.075 m over 6 seeds) and
/// Intel takes 1.7 times as long (16.9 against 9.7 s); with loop closing it gains
/// little and fails ACES at one seed of 6: `configs/refined.toml` turns it on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RefineConfig {
    pub enabled: bool,
    /// First step sizes; each round halves them.
    pub linear_step_m: f64,
    pub angular_step_rad: f64,
    pub halvings: u32,
    /// Bound on sensor-model evaluations per particle and update.
    pub max_evaluations: u32,
    /// Weight of the action model's density in the climb: the climb maximises
    /// log S + prior_scale · log A, so it cannot slide far from the drawn pose where
    /// the map does not pin it (along a corridor). 0: S alone.
    pub prior_scale: f64,
    /// Whether acausal instances climb too. Off: an acausal instance drives backwards
    /// with its laser facing the way the robot went, so each of its scans reaches
    /// past the edge of what its later scans mapped, and the climb pulls it towards
    /// the mapped side (measured: docs/design/engine.md).
    pub acausal: bool,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            enabled: false,
            linear_step_m: 0.02,
            angular_step_rad: 0.01,
            halvings: 1,
            max_evaluations: 20,
            prior_scale: 0.1,
            acausal: false,
        }
    }
}

/// Loop closing after the run (beyond the paper): a pose graph over the best
/// particle's path, with an edge wherever a scan matches the map its path drew
/// long before nearby, solved by Gauss-Newton (see `loops.rs`). The trajectory and
/// the map written are then the closed path's. `fleetslam team` closes the whole
/// team's loops in one graph: loop edges within and across robots, and the
/// encounters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopsConfig {
    pub enabled: bool,
    /// One graph node per this much travel (or 0.5 rad of turn) along the path.
    pub keyframe_spacing_m: f64,
    /// A node is matched against the path's map around an earlier node at least this
    /// much earlier, this much farther back along the path, and within
    /// `max_distance_m` of it where the path has them.
    pub min_separation_s: f64,
    pub min_travel_m: f64,
    pub max_distance_m: f64,
    /// A node is also matched against the map another robot drew around its nearest
    /// node within this distance, whatever their times.
    pub cross_robot_distance_m: f64,
    /// The earlier node's map: the path's scans within this much travel of it.
    pub submap_span_m: f64,
    /// Half-widths of the match's search around where the path has the node.
    pub window_m: f64,
    pub window_rad: f64,
    /// Fraction of the scan's end points within the front end's
    /// `inlier_distance_m` of that map for the match to make an edge.
    pub min_quality: f64,
    /// A match's information is that of this many independent end points (its end
    /// points' errors are not independent).
    pub match_points: f64,
    /// Standard deviation of the motion edges (lodometry's, or the path's with raw
    /// odometry) between two nodes, per metre
    /// travelled (and 0.01 m, 0.002 rad at least).
    pub sequence_sigma_m: f64,
    pub sequence_sigma_rad: f64,
    /// Where the motion edges follow the front end, an edge of the path's own pose
    /// across every this much travel too (0: none), of these standard deviations
    /// per metre travelled.
    pub shape_edge_m: f64,
    pub shape_sigma_m: f64,
    pub shape_sigma_rad: f64,
    /// Gauss-Newton iterations per pass.
    pub iterations: u32,
    /// Rounds of matching and solving: each looks for loops on the path as the last
    /// left it, so a loop that came back too far off for the first is closed by the
    /// next (and a failed match is tried again).
    pub passes: u32,
    /// The wide search, for loops that came back farther off than `max_distance_m`:
    /// a node is matched against the map of every node within reach that the graph
    /// ties to it only through more than `wide_min_graph_m` of travel. The reach and
    /// the window grow with that travel (`wide_window_per_m`, `wide_window_rad_per_m`)
    /// up to `wide_max_window_m` and `wide_max_window_rad`.
    pub wide_search: bool,
    pub wide_min_graph_m: f64,
    pub wide_window_per_m: f64,
    pub wide_window_rad_per_m: f64,
    pub wide_max_window_m: f64,
    pub wide_max_window_rad: f64,
    /// A wide match counts only if no place `wide_exclusion_m` or more from it scores
    /// within `wide_margin` (a fraction of its score) of it, and it is taken only
    /// when `wide_verify` nodes in a row agree on where the path belongs.
    pub wide_margin: f64,
    pub wide_exclusion_m: f64,
    pub wide_verify: u32,
}

impl Default for LoopsConfig {
    fn default() -> Self {
        LoopsConfig {
            enabled: true,
            keyframe_spacing_m: 0.5,
            min_separation_s: 30.0,
            min_travel_m: 10.0,
            max_distance_m: 2.0,
            cross_robot_distance_m: 4.0,
            submap_span_m: 3.0,
            window_m: 1.5,
            window_rad: 0.1,
            min_quality: 0.8,
            match_points: 20.0,
            sequence_sigma_m: 0.02,
            sequence_sigma_rad: 0.005,
            shape_edge_m: 100.0,
            shape_sigma_m: 0.005,
            shape_sigma_rad: 0.0005,
            iterations: 10,
            passes: 2,
            wide_search: true,
            wide_min_graph_m: 25.0,
            wide_window_per_m: 0.1,
            wide_window_rad_per_m: 0.002,
            wide_max_window_m: 30.0,
            wide_max_window_rad: 0.5,
            wide_margin: 0.1,
            wide_exclusion_m: 1.0,
            wide_verify: 3,
        }
    }
}

/// The occupancy grid and the map update M.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridConfig {
    pub resolution_m: f64,
    /// Log-odds added at a beam's end point.
    pub occupied_log_odds: f32,
    /// Log-odds added to cells a beam passes through.
    pub free_log_odds: f32,
    /// Cells saturate at +/- this, so the map can still change its mind.
    pub clamp_log_odds: f32,
    /// Cells above this log-odds count as occupied in S.
    pub occupied_threshold_log_odds: f32,
    /// In the particles' own maps, a beam marks free only the cells within this
    /// distance before its end point (0: end points only, the paper's
    /// approximation, section IV-B, `configs/end-points.toml`; `inf`, the default:
    /// whole beams). The map written out is drawn with whole beams along the best
    /// particle's path.
    pub particle_free_m: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig {
            resolution_m: 0.05,
            occupied_log_odds: 0.85,
            free_log_odds: -0.4,
            clamp_log_odds: 6.0,
            occupied_threshold_log_odds: 0.5,
            particle_free_m: f64::INFINITY,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    pub particles: usize,
    /// Resample when the effective sample size falls below this fraction of N.
    pub resample_threshold: f64,
    pub seed: u64,
    /// Update particles in parallel (results are identical either way).
    pub parallel: bool,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig { particles: 30, resample_threshold: 0.5, seed: 1, parallel: true }
    }
}

/// How the team filter lets robots into the map (paper, sections III-B to III-G).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TeamMode {
    /// Every robot's initial pose is known (team.toml [initial_poses]; eq. 4).
    Known,
    /// Robots join at their first encounter; their data before it is dropped (Fig. 5).
    Join,
    /// Joins plus acausal instances that drive back through the data before the
    /// encounter (Fig. 7).
    Virtual,
}

/// The team filter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeamConfig {
    /// "virtual" (default), "join" or "known".
    pub mode: TeamMode,
    /// A robot standing still gets one filter update per this many seconds of its
    /// data even though decimation would skip its scans, so that its pose
    /// hypotheses keep their spread while resampling driven by the moving robots
    /// copies whole particles (the paper's impoverishment warning, section III-B).
    /// 0 turns it off.
    pub stationary_update_s: f64,
    /// Beams ending within a teammate's radius plus this margin are dropped (m).
    pub teammate_margin_m: f64,
    /// An instance counts as a teammate of an update when its current scan is this
    /// close in time to the updated scan (s): instances at other times are elsewhere.
    pub teammate_time_s: f64,
    /// An encounter joins the observed robot only if one of its scans lies within
    /// this time of the encounter (s).
    pub join_time_s: f64,
    /// A robot's own detections of others mask its scans for this long (s): the end
    /// points on the detected robot (its radius plus the margin, plus
    /// `robot_speed_mps` times the detection's age) are dropped before the front end
    /// and the filter, whether or not that robot is in the map yet. Without it a
    /// robot moving along in a corridor looks like a wall to the scan matcher.
    /// 0 turns it off.
    pub detection_mask_s: f64,
    /// The fastest a robot moves (m/s), for the detection mask.
    pub robot_speed_mps: f64,
    /// Where the particles of more than half the weight see a teammate in a robot's
    /// scan (end points on it that their map cannot explain), the update moves that
    /// robot by its raw odometry instead of by the front end's (lodometry's) motion,
    /// and so do the loop graph's motion edges: a robot moving along beside it in a
    /// corridor looks like a wall to the front end's scan matcher, which cannot know
    /// where its teammates are when no detector saw them (docs/team.md, "Teammates
    /// and the front end"). For robots with odometry only.
    pub odometry_near_teammates: bool,
    /// Later encounters between robots already in the map weigh the particles by
    /// how well the two robots' poses in each agree with the measurement (detector
    /// noise from team.toml, tempered by `[sensor] likelihood_scale`). Off by
    /// default: the paper ignores them (they are recorded either way).
    pub encounter_updates: bool,
    /// A robot that no robot in the map has seen joins where its recent scans fit the
    /// map the joined robots drew (`team/overlap.rs`): tried every `overlap_every`
    /// kept scans on its last `overlap_span_m` of travel. A match counts when it
    /// scores at least `overlap_min_score` (mean coarse score of its points), no
    /// place `overlap_exclusion_m` or more away scores within `overlap_margin` (a
    /// fraction) of it, and the fine match fits (`overlap_min_quality`, the share
    /// of points on the map's walls); `overlap_verify` counted matches in a row
    /// that agree join the robot.
    pub join_by_overlap: bool,
    pub overlap_every: u32,
    pub overlap_span_m: f64,
    pub overlap_min_score: f64,
    pub overlap_margin: f64,
    pub overlap_exclusion_m: f64,
    pub overlap_min_quality: f64,
    /// A match counts only if the map contradicts at most this share of its beams:
    /// an end point where the map has seen free space, or a beam through a wall of
    /// the map (a room like another, but another).
    pub overlap_max_conflict: f64,
    pub overlap_verify: u32,
}

impl Default for TeamConfig {
    fn default() -> Self {
        TeamConfig {
            mode: TeamMode::Virtual,
            stationary_update_s: 5.0,
            teammate_margin_m: 0.15,
            teammate_time_s: 0.5,
            join_time_s: 1.0,
            detection_mask_s: 1.0,
            robot_speed_mps: 0.5,
            odometry_near_teammates: true,
            encounter_updates: false,
            join_by_overlap: true,
            overlap_every: 20,
            overlap_span_m: 3.0,
            overlap_min_score: 0.7,
            overlap_margin: 0.1,
            overlap_exclusion_m: 1.0,
            overlap_min_quality: 0.8,
            overlap_max_conflict: 0.1,
            overlap_verify: 3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let text = Config::default().to_toml();
        let back = Config::from_toml(&text, "defaults").expect("defaults parse");
        assert_eq!(back, Config::default());
    }

    #[test]
    fn partial_toml_overrides_only_what_it_names() {
        let c = Config::from_toml("[filter]\nparticles = 77\n", "t.toml").expect("parses");
        assert_eq!(c.filter.particles, 77);
        assert_eq!(c.grid, GridConfig::default());
    }

    #[test]
    fn input_overrides_parse_apply_and_round_trip() {
        let c = Config::default();
        assert!(!c.to_toml().contains("scan_angle") && !c.to_toml().contains("laser_mount"), "{}", c.to_toml());
        let text = "[input]\nscan_odometry = \"latest\"\nscan_angle_min_rad = -1.5707963267948966\n\
                    scan_angle_increment_rad = 0.017453292519943295\nlaser_mount = [-0.04, 0.0, 0.0]\n";
        let c = Config::from_toml(text, "t.toml").expect("parses");
        assert_eq!(c.input.scan_odometry, ScanOdometry::Latest);
        assert_eq!(c.input.scan_angle_min_rad, Some(-std::f64::consts::FRAC_PI_2));
        assert_eq!(c.input.scan_angle_increment_rad, Some(std::f64::consts::PI / 180.0));
        let back = Config::from_toml(&c.to_toml(), "back").expect("round trip");
        assert_eq!(back, c);
        let mut scan = LaserScan {
            angle_min_rad: -1.0,
            angle_increment_rad: 0.5,
            robot_from_laser: Pose2::new(0.1, 0.2, 0.3),
            ..LaserScan::default()
        };
        let untouched = scan.clone();
        Config::default().input.override_geometry(&mut scan);
        assert_eq!(scan, untouched);
        c.input.override_geometry(&mut scan);
        assert_eq!((scan.angle_min_rad, scan.angle_increment_rad), (-std::f64::consts::FRAC_PI_2, std::f64::consts::PI / 180.0));
        assert_eq!(scan.robot_from_laser, Pose2::new(-0.04, 0.0, 0.0));
        // One override alone leaves the rest as the message has it.
        let only = Config::from_toml("[input]\nlaser_mount = [0.2, 0.0, 3.0]\n", "t.toml").expect("parses");
        let mut scan = untouched.clone();
        only.input.override_geometry(&mut scan);
        assert_eq!((scan.angle_min_rad, scan.angle_increment_rad), (-1.0, 0.5));
        assert_eq!(scan.robot_from_laser, Pose2::new(0.2, 0.0, 3.0));
    }

    #[test]
    fn bad_input_overrides_name_the_field() {
        for (text, field) in [
            ("scan_angle_increment_rad = 0.0", "scan_angle_increment_rad"),
            ("scan_angle_increment_rad = nan", "scan_angle_increment_rad"),
            ("scan_angle_increment_rad = 4.0", "scan_angle_increment_rad"),
            ("scan_angle_min_rad = inf", "scan_angle_min_rad"),
            ("laser_mount = [0.1, 0.0]", "laser_mount"),
            ("laser_mount = [0.1, 0.0, 0.0, 0.0]", "laser_mount"),
            ("laser_mount = [0.1, nan, 0.0]", "laser_mount"),
            ("laser_mount = [1000.0, 0.0, 0.0]", "laser_mount"),
        ] {
            let e = Config::from_toml(&format!("[input]\n{text}\n"), "bags.toml").unwrap_err().to_string();
            assert!(e.starts_with("bags.toml: [input] ") && e.contains(field), "{text}: {e}");
        }
        // Wrong types: the parser's message, with the line and the key.
        for (text, field) in [
            ("scan_odometry = \"nearest\"", "scan_odometry"),
            ("laser_mount = \"behind\"", "laser_mount"),
            ("scan_angle_increment_rad = \"1deg\"", "scan_angle_increment_rad"),
        ] {
            let e = Config::from_toml(&format!("[input]\n{text}\n"), "bags.toml").unwrap_err().to_string();
            assert!(e.starts_with(&format!("bags.toml: line 2, column {}: [input] {field}: ", field.len() + 4)), "{text}: {e}");
        }
    }

    #[test]
    fn errors_name_the_place() {
        let e = Config::from_toml("[filter]\nparticles = \"many\"\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("t.toml") && e.contains("line 2"), "{e}");
        let e = Config::from_toml("[grid]\nresolution_m = -1.0\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("[grid] resolution_m"), "{e}");
        let e = Config::from_toml("[sensr]\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("sensr"), "{e}");
        let e = Config::from_toml("# c\n[filter]\nparticles = \"many\"\n", "t.toml").unwrap_err().to_string();
        assert!(e.contains("line 3, column 13: [filter] particles: invalid type"), "{e}");
    }
}
