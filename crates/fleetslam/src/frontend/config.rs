//! The `[lodometry]` config section: every knob of laser-stabilized odometry, with
//! its default and its unit in its name.

use serde::{Deserialize, Serialize};

/// Upper bound on the field's cells that `validate` accepts (about 400 MB).
const MAX_FIELD_CELLS: f64 = 16.0 * 1024.0 * 1024.0;
/// Upper bound on the poses one brute-force search may visit.
const MAX_SEARCH_CANDIDATES: f64 = 10.0e6;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LodometryConfig {
    // --- Which end points take part (scan and local map alike) ---
    /// End points nearer than this to the laser are dropped (the robot's own body,
    /// people walking right beside it).
    pub min_range_m: f64,
    /// End points farther than this from the laser are dropped: far readings are
    /// noisy and would make the local map's field large.
    pub max_range_m: f64,
    /// Along a scan, an end point nearer than this to the last one kept is dropped,
    /// so that close walls (dense end points) do not outweigh far ones.
    pub point_spacing_m: f64,
    /// At most this many (evenly picked) end points take part in the brute-force
    /// search; the refinement uses all of them.
    pub max_search_points: usize,

    // --- The local map's field ---
    /// Cell size of the field the scan is matched against.
    pub resolution_m: f64,
    /// Cells farther than this from the local map's surface score zero and hold no
    /// nearest surface element.
    pub field_max_distance_m: f64,
    /// Spread of the field's score exp(-d²/2σ²) used by the brute-force search.
    pub score_sigma_m: f64,
    /// Neighbouring end points of a map scan closer than this are joined into a
    /// wall segment, so the field measures distance to a surface, not to samples.
    pub segment_max_gap_m: f64,
    /// The field covers at most this far (each axis) from the pose at which it was
    /// built, which bounds its memory and its rebuild time.
    pub field_half_size_m: f64,
    /// Slack around the map's points when the field is laid out, so later scans
    /// mostly fall inside it without a rebuild.
    pub field_margin_m: f64,

    // --- The brute-force (correlative) search around the predicted pose ---
    /// Half-width of the translation window (each axis) when odometry predicts:
    /// wide enough for a fast start (measured: docs/design/engine.md).
    pub search_window_m: f64,
    /// Half-width of the heading window when odometry predicts.
    pub search_window_rad: f64,
    /// When odometry predicts, the search first tries only the headings within this
    /// of the prediction, and the whole `search_window_rad` only when that search's
    /// best pose lies on its border or fits below `retry_below_quality` (0: the whole
    /// window at once). The default and what it costs in accuracy: docs/design/engine.md.
    pub first_window_rad: f64,
    /// Wider windows for logs without odometry (constant-velocity prediction).
    pub no_odometry_window_m: f64,
    pub no_odometry_window_rad: f64,
    /// Heading step of the search (the translation step is one cell).
    pub search_angle_step_rad: f64,
    /// A weak Gaussian prior on the offset from the prediction; it only decides
    /// between near-equal fits (a corridor's ridge of equally good poses).
    pub prior_translation_sigma_m: f64,
    pub prior_rotation_sigma_rad: f64,

    // --- Refinement (Gauss-Newton, point-to-surface) ---
    /// Gauss-Newton iterations at most.
    pub refine_iterations: u32,
    /// Residual scale: the Huber threshold and the assumed noise of an end point.
    pub refine_residual_scale_m: f64,

    // --- Match quality and fallbacks ---
    /// An end point within this distance of the map's surface counts as an inlier.
    pub inlier_distance_m: f64,
    /// A match whose inlier fraction is below this is rejected (raw odometry used).
    pub min_match_quality: f64,
    /// A match whose best pose lies on the window's border, or whose inlier
    /// fraction is below this, is retried from the constant-velocity prediction
    /// and in the wide window (the best fit wins).
    pub retry_below_quality: f64,
    /// A scan with fewer usable end points than this is not matched.
    pub min_match_points: usize,
    /// Time since the previous scan above which the data has a gap and odometry is
    /// used. Intel's stamps jitter by up to 3.5 s without a gap, hence the margin.
    pub max_gap_secs: f64,
    /// After this many scans in a row without a good match the local map is
    /// dropped and restarted from the current scan (the robot got lost).
    pub reset_after_failures: u32,

    // --- The bounded local map ---
    /// A scan joins the local map only once the robot has moved this far ...
    pub keyscan_min_distance_m: f64,
    /// ... or turned this much since the last scan that joined.
    pub keyscan_min_rotation_rad: f64,
    /// The local map never holds more scans than this.
    pub max_keyscans: usize,
    /// When it is full the map is rebuilt with this many fewer scans, so a full
    /// rebuild happens once per this many insertions and the scans in between are
    /// stamped in incrementally.
    pub rebuild_batch_keyscans: usize,
    /// Scans whose pose is farther than this from the current pose leave the map at
    /// the next rebuild.
    pub max_keyscan_distance_m: f64,
    /// Scans older than this leave the map at the next rebuild.
    pub max_keyscan_age_secs: f64,
}

impl Default for LodometryConfig {
    fn default() -> Self {
        LodometryConfig {
            min_range_m: 0.1,
            max_range_m: 20.0,
            point_spacing_m: 0.03,
            max_search_points: 150,
            resolution_m: 0.05,
            field_max_distance_m: 0.25,
            score_sigma_m: 0.06,
            segment_max_gap_m: 0.25,
            field_half_size_m: 20.0,
            field_margin_m: 2.0,
            search_window_m: 0.3,
            search_window_rad: 0.25,
            first_window_rad: 0.12,
            no_odometry_window_m: 0.4,
            no_odometry_window_rad: 0.4,
            search_angle_step_rad: 0.01,
            prior_translation_sigma_m: 0.5,
            prior_rotation_sigma_rad: 0.5,
            refine_iterations: 10,
            refine_residual_scale_m: 0.03,
            inlier_distance_m: 0.1,
            min_match_quality: 0.5,
            retry_below_quality: 0.6,
            min_match_points: 20,
            max_gap_secs: 5.0,
            reset_after_failures: 10,
            keyscan_min_distance_m: 0.3,
            keyscan_min_rotation_rad: 0.3,
            max_keyscans: 80,
            rebuild_batch_keyscans: 20,
            max_keyscan_distance_m: 10.0,
            max_keyscan_age_secs: 120.0,
        }
    }
}

impl LodometryConfig {
    /// Checks every field; the error names the field and the allowed range.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let bad = |field: &str, message: &str| Err(format!("[lodometry] {field}: {message}"));
        if !non_negative(self.min_range_m) {
            return bad("min_range_m", "must be a finite number >= 0");
        }
        if !positive(self.max_range_m) || self.max_range_m <= self.min_range_m {
            return bad("max_range_m", "must be finite and > min_range_m");
        }
        if !non_negative(self.point_spacing_m) || self.point_spacing_m > 1.0 {
            return bad("point_spacing_m", "must be in [0, 1] metres");
        }
        if self.max_search_points == 0 {
            return bad("max_search_points", "must be >= 1");
        }
        if !positive(self.resolution_m) || self.resolution_m > 1.0 {
            return bad("resolution_m", "must be in (0, 1] metres");
        }
        if !positive(self.field_max_distance_m) || self.field_max_distance_m > 5.0 {
            return bad("field_max_distance_m", "must be in (0, 5] metres");
        }
        if !positive(self.score_sigma_m) {
            return bad("score_sigma_m", "must be > 0");
        }
        if !non_negative(self.segment_max_gap_m) {
            return bad("segment_max_gap_m", "must be a finite number >= 0");
        }
        if !positive(self.field_half_size_m) || self.field_half_size_m > 200.0 {
            return bad("field_half_size_m", "must be in (0, 200] metres");
        }
        if !non_negative(self.field_margin_m) || self.field_margin_m > self.field_half_size_m {
            return bad("field_margin_m", "must be in [0, field_half_size_m]");
        }
        // The field's cells (24 bytes each) are allocated up front: bound them.
        let side_cells = 2.0 * (self.field_half_size_m + self.field_margin_m + self.field_max_distance_m) / self.resolution_m;
        if side_cells * side_cells > MAX_FIELD_CELLS {
            return bad("field_half_size_m", "with resolution_m, makes a field of more than 16M cells");
        }
        // The search visits (2w/res + 1)² translations per heading: keep it sane.
        for (field, v) in [("search_window_m", self.search_window_m), ("no_odometry_window_m", self.no_odometry_window_m)] {
            if !non_negative(v) || v > 2.0 {
                return bad(field, "must be in [0, 2] metres");
            }
        }
        for (field, v) in [
            ("search_window_rad", self.search_window_rad),
            ("first_window_rad", self.first_window_rad),
            ("no_odometry_window_rad", self.no_odometry_window_rad),
        ] {
            if !non_negative(v) || v > std::f64::consts::PI {
                return bad(field, "must be in [0, pi] radians");
            }
        }
        if !positive(self.search_angle_step_rad) || self.search_angle_step_rad > 0.5 {
            return bad("search_angle_step_rad", "must be in (0, 0.5] radians");
        }
        // One search visits (2w/res + 1)² translations at (2w_rad/step + 1) headings.
        for (field, linear_m, angular_rad) in [
            ("search_window_m", self.search_window_m, self.search_window_rad),
            ("no_odometry_window_m", self.no_odometry_window_m, self.no_odometry_window_rad),
        ] {
            let side = 2.0 * (linear_m / self.resolution_m).ceil() + 1.0;
            let headings = 2.0 * (angular_rad / self.search_angle_step_rad).ceil() + 1.0;
            if side * side * headings > MAX_SEARCH_CANDIDATES {
                return bad(field, "with resolution_m and search_angle_step_rad, makes more than 10M candidate poses");
            }
        }
        if !positive(self.prior_translation_sigma_m) {
            return bad("prior_translation_sigma_m", "must be > 0");
        }
        if !positive(self.prior_rotation_sigma_rad) {
            return bad("prior_rotation_sigma_rad", "must be > 0");
        }
        if self.refine_iterations > 100 {
            return bad("refine_iterations", "must be at most 100");
        }
        if !positive(self.refine_residual_scale_m) {
            return bad("refine_residual_scale_m", "must be > 0");
        }
        if !positive(self.inlier_distance_m) {
            return bad("inlier_distance_m", "must be > 0");
        }
        if !(0.0..=1.0).contains(&self.min_match_quality) {
            return bad("min_match_quality", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.retry_below_quality) {
            return bad("retry_below_quality", "must be in [0, 1]");
        }
        if !positive(self.max_gap_secs) {
            return bad("max_gap_secs", "must be > 0");
        }
        if !non_negative(self.keyscan_min_distance_m) {
            return bad("keyscan_min_distance_m", "must be a finite number >= 0");
        }
        if !non_negative(self.keyscan_min_rotation_rad) {
            return bad("keyscan_min_rotation_rad", "must be a finite number >= 0");
        }
        if self.max_keyscans == 0 || self.max_keyscans > 10_000 {
            return bad("max_keyscans", "must be between 1 and 10000");
        }
        if self.rebuild_batch_keyscans == 0 || self.rebuild_batch_keyscans > self.max_keyscans {
            return bad("rebuild_batch_keyscans", "must be between 1 and max_keyscans");
        }
        if !positive(self.max_keyscan_distance_m) {
            return bad("max_keyscan_distance_m", "must be > 0");
        }
        if !positive(self.max_keyscan_age_secs) {
            return bad("max_keyscan_age_secs", "must be > 0");
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml() {
        let c = LodometryConfig::default();
        assert_eq!(c.validate(), Ok(()));
        let text = toml::to_string(&c).unwrap_or_default();
        let back: LodometryConfig = toml::from_str(&text).unwrap_or_default();
        assert_eq!(back, c);
    }

    #[test]
    fn errors_name_the_field() {
        let c = LodometryConfig { resolution_m: -1.0, ..LodometryConfig::default() };
        assert!(c.validate().is_err_and(|e| e.contains("resolution_m")));
        let c = LodometryConfig { resolution_m: 1e-4, ..LodometryConfig::default() };
        assert!(c.validate().is_err_and(|e| e.contains("field_half_size_m")));
        let c = LodometryConfig { search_angle_step_rad: 1e-6, ..LodometryConfig::default() };
        assert!(c.validate().is_err_and(|e| e.contains("search_window_m")));
        let c = LodometryConfig { rebuild_batch_keyscans: 0, ..LodometryConfig::default() };
        assert!(c.validate().is_err_and(|e| e.contains("rebuild_batch_keyscans")));
        assert!(toml::from_str::<LodometryConfig>("no_such_field = 1").is_err());
    }
}
