//! The daemon's core over MAVLink, sans-IO: [`companion`] (the core `mqnavd` drives, and its
//! call order), split along its seams into [`clock`] (the autopilot's IMU time mapped onto the
//! navigator's), [`streams`] (stream and origin requests), [`ground_state`] (the autopilot's word on being
//! on the ground), [`health`] (the health snapshot), [`sequences`] (frames lost on the link),
//! [`timer`] (its deadlines), [`signing`] (signatures made and checked, the replay rule) and [`transmit`] (finished, numbered, signed frames); [`decode`]
//! (autopilot messages → navigator inputs), [`imu_stream`] (IMU scalings, mounting rotation,
//! streaming resampling), [`pose`] (the pose and its covariance as the autopilots read them),
//! [`encode`] (navigator → MAVLink messages), [`config`] (the daemon's configuration) and
//! [`tlog`] (recordings). Built on [`crate::nav`] and [`crate::mqn`]; the async shell is
//! `src/bin/mqnavd.rs`.

pub mod clock;
pub mod companion;
pub mod config;
pub mod decode;
pub mod encode;
pub mod flight_log;
pub mod ground_state;
pub mod health;
pub mod imu_stream;
pub mod pose;
pub mod sequences;
pub mod signing;
pub mod streams;
pub mod timer;
pub mod tlog;
pub mod transmit;
