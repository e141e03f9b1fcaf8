//! The simulator's config: one section per part, every default in this file.
//!
//! Every run writes the resolved config (with the start poses it chose) as `sim.toml`
//! beside its outputs; `--config sim.toml` with the same seed reruns it exactly.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub sim: RunConfig,
    pub world: WorldConfig,
    pub robot: RobotConfig,
    pub odometry: OdometryConfig,
    pub laser: LaserConfig,
    pub detector: DetectorConfig,
    pub exploration: ExplorationConfig,
    /// Optional per-robot settings, robot0 first: a start pose and/or a scripted route.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub robots: Vec<RobotSpec>,
}

/// The run: how many robots, for how long, on which seed, at which rates.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    pub seed: u64,
    pub robots: usize,
    pub duration_s: f64,
    /// Internal simulation rate (motion, collision checks).
    pub step_hz: f64,
    /// Rate of the ODOM lines; step_hz must be a multiple of it.
    pub odometry_hz: f64,
    /// The host field of every line.
    pub host: String,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig { seed: 1, robots: 4, duration_s: 600.0, step_hz: 20.0, odometry_hz: 10.0, host: "sim".into() }
    }
}

/// The generated floor plan: outer rooms around a corridor ring, a block of rooms
/// inside it split by a cross corridor (a second loop). Ignored for a map world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldConfig {
    /// "generated", or the map file a world was read from (informational).
    pub source: String,
    pub width_m: f64,
    pub height_m: f64,
    pub resolution_m: f64,
    /// Depth of the rooms between the outer wall and the corridor ring.
    pub outer_room_depth_m: f64,
    pub corridor_width_m: f64,
    pub door_width_m: f64,
    pub room_width_min_m: f64,
    pub room_width_max_m: f64,
    pub wall_thickness_m: f64,
    /// A corridor across the inner block, joining the two long legs of the ring.
    pub cross_corridor: bool,
    /// Chance that a room gets a box (a table, a cupboard) away from its walls.
    pub furniture_probability: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            source: "generated".into(),
            width_m: 36.0,
            height_m: 22.0,
            resolution_m: 0.05,
            outer_room_depth_m: 4.5,
            corridor_width_m: 2.0,
            door_width_m: 1.0,
            room_width_min_m: 3.0,
            room_width_max_m: 5.5,
            wall_thickness_m: 0.15,
            cross_corridor: true,
            furniture_probability: 0.5,
        }
    }
}

/// A robot: a disc with a unicycle drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    pub radius_m: f64,
    pub max_speed_mps: f64,
    pub max_turn_rps: f64,
    pub max_accel_mps2: f64,
    pub max_turn_accel_rps2: f64,
    /// Extra clearance the planner keeps from walls, beyond the radius.
    pub safety_margin_m: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            radius_m: 0.2,
            max_speed_mps: 0.5,
            max_turn_rps: 1.0,
            max_accel_mps2: 1.0,
            max_turn_accel_rps2: 3.0,
            safety_margin_m: 0.1,
        }
    }
}

/// Odometry errors: systematic per robot (drawn once at the start, uniform in the
/// ranges and with a random sign) and random per step (variances growing with the
/// distance and angle of the step).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryConfig {
    /// Wheel scale error on the distance travelled, as a fraction.
    pub scale_error_min: f64,
    pub scale_error_max: f64,
    /// Scale error on the angle turned, as a fraction (up to this, either sign).
    pub turn_scale_error_max: f64,
    /// Heading drift per metre driven (up to this, either sign).
    pub turn_bias_max_rad_per_m: f64,
    /// Random noise: std of the distance is `translation_noise * sqrt(distance)`.
    pub translation_noise_m_per_sqrt_m: f64,
    /// Std of the angle: `sqrt(rotation_noise² |angle| + rotation_per_distance² |distance|)`.
    pub rotation_noise_rad_per_sqrt_rad: f64,
    pub rotation_noise_rad_per_sqrt_m: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        OdometryConfig {
            scale_error_min: 0.01,
            scale_error_max: 0.03,
            turn_scale_error_max: 0.01,
            turn_bias_max_rad_per_m: 0.01,
            translation_noise_m_per_sqrt_m: 0.01,
            rotation_noise_rad_per_sqrt_rad: 0.01,
            rotation_noise_rad_per_sqrt_m: 0.005,
        }
    }
}

/// The laser range-finder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LaserConfig {
    pub beams: usize,
    pub field_of_view_deg: f64,
    /// Readings beyond it (and dropouts) are written as exactly this value.
    pub max_range_m: f64,
    pub range_sigma_m: f64,
    /// Share of beams that return nothing (written as max range).
    pub dropout_rate: f64,
    pub rate_hz: f64,
    /// The laser's pose on the robot [x, y, theta] (m, m, rad).
    pub mount: [f64; 3],
}

impl Default for LaserConfig {
    fn default() -> Self {
        LaserConfig {
            beams: 181,
            field_of_view_deg: 180.0,
            max_range_m: 20.0,
            range_sigma_m: 0.015,
            dropout_rate: 0.005,
            rate_hz: 5.0,
            mount: [0.0; 3],
        }
    }
}

/// The fiducial detector: sees another robot's centre pose in line of sight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    pub range_m: f64,
    pub sigma_xy_m: f64,
    pub sigma_theta_rad: f64,
    /// At most one ROBOTSEEN per observer and observed robot per this interval.
    pub min_interval_s: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig { range_m: 8.0, sigma_xy_m: 0.03, sigma_theta_rad: 0.02, min_interval_s: 1.0 }
    }
}

/// Frontier exploration on each robot's own knowledge grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExplorationConfig {
    /// Cell size of the knowledge and planning grids.
    pub grid_resolution_m: f64,
    /// Beams mark the knowledge grid up to this range.
    pub sensing_range_m: f64,
    /// Frontiers closer than this are not goals (the robot already stands there).
    pub min_goal_distance_m: f64,
    /// Each robot adds up to this much (per 1 m block, redrawn at each plan) to the
    /// path length of a frontier, so robots with the same view pick different ones.
    pub goal_jitter_m: f64,
    /// A frontier within this of another robot's goal or position costs `spread_penalty_m` more.
    pub spread_radius_m: f64,
    pub spread_penalty_m: f64,
    /// How often a robot checks that its goal is still a frontier.
    pub goal_check_interval_s: f64,
    /// Moving less than 0.2 m in this long counts as stuck: plan around the robots, then drop the goal.
    pub stuck_timeout_s: f64,
    /// Spin in place at the start to see all around.
    pub initial_spin: bool,
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        ExplorationConfig {
            grid_resolution_m: 0.1,
            sensing_range_m: 6.0,
            min_goal_distance_m: 1.0,
            goal_jitter_m: 3.0,
            spread_radius_m: 4.0,
            spread_penalty_m: 8.0,
            goal_check_interval_s: 0.5,
            stuck_timeout_s: 4.0,
            initial_spin: true,
        }
    }
}

/// One robot's optional settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotSpec {
    /// The true start pose [x, y, theta] in the world frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start: Option<[f64; 3]>,
    /// Waypoints [x, y] followed with the planner instead of exploring; the robot
    /// stops at the last one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub route: Option<Vec<[f64; 2]>>,
    /// The start site the default placement put the robot at (pairs share one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub group: Option<usize>,
}

#[derive(Debug, thiserror::Error)]
pub enum SimConfigError {
    #[error("{source_name}: {message}")]
    Parse { source_name: String, message: String },
    #[error("{source_name}: [{section}] {field}: {message}")]
    Invalid { source_name: String, section: &'static str, field: String, message: String },
}

/// Largest team and duration accepted (a typo should not allocate for hours).
pub const MAX_ROBOTS: usize = 64;
pub const MAX_DURATION_S: f64 = 24.0 * 3600.0;

impl SimConfig {
    /// Parses a TOML text (any subset of the sections) over the defaults and checks it.
    pub fn from_toml(text: &str, source_name: &str) -> Result<SimConfig, SimConfigError> {
        let config: SimConfig = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1).unwrap_or(0);
            SimConfigError::Parse { source_name: source_name.to_string(), message: format!("line {line}: {}", e.message()) }
        })?;
        config.validate(source_name)?;
        Ok(config)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# config could not be written: {e}\n"))
    }

    pub fn validate(&self, source_name: &str) -> Result<(), SimConfigError> {
        let bad = |section: &'static str, field: &str, message: &str| {
            Err(SimConfigError::Invalid {
                source_name: source_name.to_string(),
                section,
                field: field.to_string(),
                message: message.to_string(),
            })
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let multiple = |rate: f64| {
            let k = self.sim.step_hz / rate;
            positive(rate) && k >= 1.0 - 1e-9 && (k - k.round()).abs() < 1e-9
        };
        let s = &self.sim;
        if s.robots == 0 || s.robots > MAX_ROBOTS {
            return bad("sim", "robots", &format!("must be between 1 and {MAX_ROBOTS}"));
        }
        if !positive(s.duration_s) || s.duration_s > MAX_DURATION_S {
            return bad("sim", "duration_s", &format!("must be in (0, {MAX_DURATION_S}] seconds"));
        }
        if !positive(s.step_hz) || s.step_hz > 1000.0 {
            return bad("sim", "step_hz", "must be in (0, 1000]");
        }
        if !multiple(s.odometry_hz) {
            return bad("sim", "odometry_hz", "step_hz must be a whole multiple of it");
        }
        if s.host.is_empty() || s.host.chars().any(char::is_whitespace) {
            return bad("sim", "host", "must be one word");
        }
        let w = &self.world;
        if !positive(w.resolution_m) || w.resolution_m > 1.0 {
            return bad("world", "resolution_m", "must be in (0, 1] metres");
        }
        for (field, v) in [
            ("width_m", w.width_m),
            ("height_m", w.height_m),
            ("outer_room_depth_m", w.outer_room_depth_m),
            ("corridor_width_m", w.corridor_width_m),
            ("door_width_m", w.door_width_m),
            ("room_width_min_m", w.room_width_min_m),
            ("room_width_max_m", w.room_width_max_m),
            ("wall_thickness_m", w.wall_thickness_m),
        ] {
            if !positive(v) {
                return bad("world", field, "must be > 0");
            }
        }
        if w.width_m * w.height_m / (w.resolution_m * w.resolution_m) > 1e8 {
            return bad("world", "width_m", "the grid would have more than 1e8 cells");
        }
        if w.room_width_max_m < w.room_width_min_m {
            return bad("world", "room_width_max_m", "must be >= room_width_min_m");
        }
        if w.room_width_min_m < w.door_width_m + 0.6 {
            return bad("world", "room_width_min_m", "must leave room for a door (door_width_m + 0.6)");
        }
        let inner_h = w.height_m - 2.0 * (w.outer_room_depth_m + w.corridor_width_m);
        let inner_w = w.width_m - 2.0 * (w.outer_room_depth_m + w.corridor_width_m);
        if inner_h < 4.0 || inner_w < 2.0 * w.room_width_min_m + w.corridor_width_m {
            return bad("world", "width_m", "too small for outer rooms, a corridor ring and an inner block (try >= 24 x 16 m)");
        }
        if !(0.0..=1.0).contains(&w.furniture_probability) {
            return bad("world", "furniture_probability", "must be in [0, 1]");
        }
        let r = &self.robot;
        for (field, v) in [
            ("radius_m", r.radius_m),
            ("max_speed_mps", r.max_speed_mps),
            ("max_turn_rps", r.max_turn_rps),
            ("max_accel_mps2", r.max_accel_mps2),
            ("max_turn_accel_rps2", r.max_turn_accel_rps2),
        ] {
            if !positive(v) {
                return bad("robot", field, "must be > 0");
            }
        }
        if r.radius_m > 2.0 {
            return bad("robot", "radius_m", "must be at most 2 m");
        }
        if !non_negative(r.safety_margin_m) {
            return bad("robot", "safety_margin_m", "must be >= 0");
        }
        let o = &self.odometry;
        for (field, v) in [
            ("scale_error_min", o.scale_error_min),
            ("scale_error_max", o.scale_error_max),
            ("turn_scale_error_max", o.turn_scale_error_max),
            ("turn_bias_max_rad_per_m", o.turn_bias_max_rad_per_m),
            ("translation_noise_m_per_sqrt_m", o.translation_noise_m_per_sqrt_m),
            ("rotation_noise_rad_per_sqrt_rad", o.rotation_noise_rad_per_sqrt_rad),
            ("rotation_noise_rad_per_sqrt_m", o.rotation_noise_rad_per_sqrt_m),
        ] {
            if !non_negative(v) || v > 1.0 {
                return bad("odometry", field, "must be in [0, 1]");
            }
        }
        if o.scale_error_max < o.scale_error_min {
            return bad("odometry", "scale_error_max", "must be >= scale_error_min");
        }
        let l = &self.laser;
        if l.beams == 0 || l.beams > 10_000 {
            return bad("laser", "beams", "must be between 1 and 10000");
        }
        if !positive(l.field_of_view_deg) || l.field_of_view_deg > 360.0 {
            return bad("laser", "field_of_view_deg", "must be in (0, 360]");
        }
        if !positive(l.max_range_m) || l.max_range_m > 1000.0 {
            return bad("laser", "max_range_m", "must be in (0, 1000] metres");
        }
        if !non_negative(l.range_sigma_m) {
            return bad("laser", "range_sigma_m", "must be >= 0");
        }
        if !(0.0..=1.0).contains(&l.dropout_rate) {
            return bad("laser", "dropout_rate", "must be in [0, 1]");
        }
        if !multiple(l.rate_hz) {
            return bad("laser", "rate_hz", "step_hz must be a whole multiple of it");
        }
        if !l.mount.iter().all(|v| v.is_finite()) {
            return bad("laser", "mount", "must be finite numbers [x, y, theta]");
        }
        let d = &self.detector;
        if !non_negative(d.range_m) {
            return bad("detector", "range_m", "must be >= 0");
        }
        for (field, v) in
            [("sigma_xy_m", d.sigma_xy_m), ("sigma_theta_rad", d.sigma_theta_rad), ("min_interval_s", d.min_interval_s)]
        {
            if !non_negative(v) {
                return bad("detector", field, "must be >= 0");
            }
        }
        let e = &self.exploration;
        if !positive(e.grid_resolution_m) || e.grid_resolution_m > 1.0 || e.grid_resolution_m < self.world.resolution_m.min(0.02)
        {
            return bad("exploration", "grid_resolution_m", "must be in [0.02, 1] metres");
        }
        for (field, v) in [
            ("sensing_range_m", e.sensing_range_m),
            ("goal_check_interval_s", e.goal_check_interval_s),
            ("stuck_timeout_s", e.stuck_timeout_s),
        ] {
            if !positive(v) {
                return bad("exploration", field, "must be > 0");
            }
        }
        for (field, v) in [
            ("min_goal_distance_m", e.min_goal_distance_m),
            ("goal_jitter_m", e.goal_jitter_m),
            ("spread_radius_m", e.spread_radius_m),
            ("spread_penalty_m", e.spread_penalty_m),
        ] {
            if !non_negative(v) {
                return bad("exploration", field, "must be >= 0");
            }
        }
        if self.robots.len() > s.robots {
            return bad(
                "robots",
                "",
                &format!("{} [[robots]] entries for {} robots (sim.robots / --robots)", self.robots.len(), s.robots),
            );
        }
        for (i, spec) in self.robots.iter().enumerate() {
            if let Some(p) = spec.start {
                if !p.iter().all(|v| v.is_finite()) {
                    return bad("robots", &format!("{i}.start"), "must be finite numbers [x, y, theta]");
                }
            }
            if let Some(route) = &spec.route {
                if route.iter().flatten().any(|v| !v.is_finite()) {
                    return bad("robots", &format!("{i}.route"), "must be finite [x, y] waypoints");
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_and_validate() {
        let c = SimConfig::default();
        c.validate("defaults").unwrap();
        let text = c.to_toml();
        assert_eq!(SimConfig::from_toml(&text, "t").unwrap(), c);
        let mut c = c;
        c.robots = vec![RobotSpec { start: Some([1.0, 2.0, 0.5]), route: Some(vec![[3.0, 4.0]]), group: None }];
        assert_eq!(SimConfig::from_toml(&c.to_toml(), "t").unwrap(), c);
    }

    #[test]
    fn errors_name_section_and_field() {
        let e = SimConfig::from_toml("[laser]\nrate_hz = 3.0\n", "my.toml").err().unwrap().to_string();
        assert!(e.starts_with("my.toml: [laser] rate_hz"), "{e}");
        let e = SimConfig::from_toml("[laser]\nbeamz = 3\n", "my.toml").err().unwrap().to_string();
        assert!(e.contains("line 2") && e.contains("beamz"), "{e}");
        let e = SimConfig::from_toml("[sim]\nrobots = 0\n", "x").err().unwrap().to_string();
        assert!(e.contains("[sim] robots"), "{e}");
    }
}
