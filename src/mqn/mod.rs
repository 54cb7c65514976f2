//! Mini-QuadNet (MQN) and our compact network: learned inertial dead reckoning.
//!
//! * [`window`]: the network's input windows and labels, exactly as PROTOCOL.md defines them
//!   (also exported for training in Python, so that alignment, frames and labels have one source);
//! * [`model`]: a trained network and its metadata, validated and run with tract;
//! * [`dr`]: dead reckoning with the paper's equations and ours;
//! * [`fusion`]: the network's measurement in the EKF (the paper's position update and ours);
//! * [`periodicity`]: the detector that gates network updates to periodic motion.

pub mod dr;
pub mod fusion;
pub mod model;
pub mod periodicity;
pub mod window;
