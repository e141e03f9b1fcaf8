//! The Rao-Blackwellized particle filter: particles, weights, resampling, ancestry.

pub mod ancestry;
pub mod drawn;
pub mod particles;
pub mod resample;
pub mod rng;

pub use ancestry::PathNode;
pub use drawn::DrawnMap;
pub use particles::{Motion, Particle, ParticleFilter, RobotInstance, Teammates};
