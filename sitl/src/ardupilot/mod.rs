//! A flight driver for a real ArduCopter (issue 13): SITL started by PID in a folder of its own
//! ([`process`]), or a bench autopilot by its connection string; our own MAVLink link to it as a
//! ground station ([`link`]) recording truth and ArduPilot's estimate ([`record`]); the scripted
//! box flight with a GPS cut and mqnavd beside it on the companion's port ([`flight`]);
//! mqnavd's side read back from its tlog ([`tlog`]); the figures ([`figures`]); the
//! simulated copter's rotor drag fitted on its truth ([`drag`]).
//! `mqnav-sitl copter --help` runs it; `sitl/tests/ardupilot.rs` asserts on it.

pub mod cli;
pub mod drag;
pub mod figures;
pub mod flight;
pub mod link;
pub mod process;
pub mod record;
pub mod tlog;
