//! The front end: laser-stabilized odometry ("lodometry", paper section IV-A).
//!
//! "The robot maintains a local map generated from recent laser scans, and each new
//! scan is first fitted against and then added to this map; the lodometric pose
//! estimate is derived from the fitted scan pose." The estimate has an arbitrary
//! origin and drifts, like odometry, but far more slowly, which is what the
//! particle filter's action model A needs (section III-A).
//!
//! - [`field`]: the local map's field (score and nearest wall segment per cell).
//! - [`matcher`]: brute-force search in a window around the prediction, then
//!   Gauss-Newton point-to-line refinement.
//! - [`local_map`]: the bounded local map (count, distance, age), updated
//!   incrementally and rebuilt in batches.
//! - [`lodometry`]: the pipeline, its fallbacks (gaps, poor matches, no odometry)
//!   and its stats.

pub mod config;
pub mod field;
pub mod local_map;
pub mod lodometry;
pub mod matcher;

pub use config::LodometryConfig;
pub use local_map::{Keyscan, LocalMap};
pub use lodometry::{lodometry_for_records, select_points, Lodometry, LodometryStats, PoseSource, ScanOutcome};
pub use matcher::{match_scan, MatchResult, SearchWindow};
