//! mqnav: inertial navigation for drones and mobile robots that lose GNSS.
//!
//! The navigation core is sans-IO: [`ekf::Ekf`] (strapdown INS in a 15-state error-state EKF) is a
//! plain value fed with timestamped samples and measurements. The offline evaluation
//! ([`eval`]), the daemon `mqnavd` (through [`companion`]) and the replay harness drive the very
//! same types.
//! Conventions (frames, units, time) are stated once, in [`frames`].

pub mod companion;
pub mod config;
pub mod dataset;
pub mod earth;
pub mod ekf;
pub mod eval;
pub mod frames;
pub mod gnss;
pub mod imu;
pub mod ins;
pub mod link;
pub mod mqn;
pub mod navigator;
pub mod output;
pub mod tlog;
