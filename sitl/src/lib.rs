//! mqnav-sitl: the replay harness that stands in for the autopilot.
//!
//! The sans-IO parts live in the `mqnav-sim` crate (re-exported here): the [`recording`]
//! replayed, the [`scenario`] of outages and faults, the simulated [`autopilot`], the faulty link
//! ([`impair`]), what is heard back ([`observe`]) and the scoring ([`score`]). The async shell
//! ([`runner`], [`replay`] for
//! tlogs) only moves datagrams and keeps time; [`harness`] runs one replay end to end with the
//! daemon ([`daemon`]); [`report`] and [`plot`] present the results; [`soak`] flies one daemon
//! for hours through every fault in turn.

pub use mqnav_sim::{autopilot, impair, observe, recording, scenario, score};
pub mod ardupilot;
pub mod daemon;
pub mod harness;
pub mod plot;
pub mod replay;
pub mod report;
pub mod runner;
pub mod soak;

/// `udpout:HOST:PORT` (or `udp:HOST:PORT`, or bare `HOST:PORT`): the daemon's address, where it
/// listens with udpin.
pub fn parse_udpout(s: &str) -> anyhow::Result<std::net::SocketAddr> {
    use anyhow::Context;
    use std::net::ToSocketAddrs;
    let rest = s
        .strip_prefix("udpout:")
        .or_else(|| s.strip_prefix("udp:"))
        .unwrap_or(s);
    rest.to_socket_addrs()
        .with_context(|| format!("connection {s:?}: expected udpout:HOST:PORT"))?
        .next()
        .with_context(|| format!("connection {s:?}: no address"))
}
