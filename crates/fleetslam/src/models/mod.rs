//! The paper's three models (eq. 2): the action model A (and its time-reversed form
//! Ā), the sensor model S and the map update M.

pub mod mapping;
pub mod motion;
pub mod refine;
pub mod scan;
pub mod sensor;

pub use mapping::{draw_scans, integrate_scan, integrate_scan_within};
pub use motion::MotionModel;
pub use refine::{refine_pose, Prior};
pub use scan::PreparedScan;
pub use sensor::SensorModel;
