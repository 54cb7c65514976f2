//! The estimator: strapdown INS ([`ins`]) in a 15-state error-state EKF ([`ekf`]: the operations
//! on the state), the aiding sources that build its measurements ([`aiding`]), the estimator's
//! configuration ([`config`]) and the [`navigator`] state machine that decides which aiding to
//! use. Sans-IO: fed with timestamped data, it reads no clock and knows neither MAVLink nor the
//! dataset loaders. Imports only [`crate::frames`], [`crate::earth`], [`crate::config`] and
//! [`crate::mqn`].

pub mod aiding;
pub mod config;
pub mod ekf;
pub mod heading_chord;
pub mod history;
pub mod imu_shift;
pub mod ins;
pub mod navigator;
pub mod smoother;
pub mod window_log;
