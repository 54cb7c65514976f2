//! mqnav-sitl: the replay harness that stands in for the autopilot.
//!
//! Sans-IO parts, unit-tested on their own: the [`recording`] replayed, the [`scenario`] of
//! outages and faults, the simulated [`autopilot`], the faulty link ([`impair`]) and the scoring.
//! The async shell only moves datagrams and keeps time.

pub mod autopilot;
pub mod impair;
pub mod recording;
pub mod scenario;
