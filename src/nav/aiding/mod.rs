//! Aiding sources: each file holds one source's settings and their validation, its measurement
//! builder, its gating and rate policy, and its counters (PX4 EKF2's `aid_sources/`).
//!
//! * [`gnss`]: GNSS position fixes;
//! * [`network`]: the network's window (the paper's position update and our displacement update).

pub mod gnss;
pub mod network;
