//! fleetslam: multi-robot Rao-Blackwellized particle-filter SLAM (A. Howard, 2006).
//!
//! The engine has no Python in it; `fleetslam-py` binds it.

pub mod config;
pub mod filter;
pub mod frontend;
pub mod geometry;
pub mod grid;
pub mod input;
pub mod io;
pub mod loops;
pub mod models;
pub mod sim;
pub mod slam;
pub mod team;

pub use geometry::Pose2;
