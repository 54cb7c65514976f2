//! The daemon's core over MAVLink, sans-IO: [`companion`] (the core `mqnavd` drives), [`decode`]
//! (autopilot messages → navigator inputs), [`imu_stream`] (IMU scalings, mounting rotation,
//! streaming resampling), [`pose`] (the pose and its covariance as the autopilots read them),
//! [`encode`] (navigator → MAVLink messages), [`config`] (the daemon's configuration) and
//! [`tlog`] (recordings). Built on [`crate::nav`] and [`crate::mqn`]; the async shell is
//! `src/bin/mqnavd.rs`.

pub mod companion;
pub mod config;
pub mod decode;
pub mod encode;
pub mod imu_stream;
pub mod pose;
pub mod tlog;
