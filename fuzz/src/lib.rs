//! mqnav-fuzz: fuzz targets for mqnav and a stable-toolchain engine to run them.
//!
//! cargo-fuzz (libFuzzer) needs a nightly toolchain, which the project's machines do not have,
//! so the targets run under [`engine`]: a seeded generator of random bytes, structured random
//! inputs and mutations of valid seeds (the flights of mqnav-sim's simulated autopilot, framed),
//! for a fixed time per target. No coverage feedback; every target checks invariants, not just
//! the absence of panics.
//!
//! `mqnav-fuzz all --seconds 60` runs every target (README, "Fuzzing"); crashing inputs are saved
//! under `fuzz/crashes/<target>/`, and once fixed, kept under `fuzz/regressions/<target>/`, which
//! `cargo test -p mqnav-fuzz` replays.

pub mod engine;
pub mod targets;

pub use engine::{execute, fuzz, RunReport, Target, Verdict};
pub use targets::{all, by_name};
