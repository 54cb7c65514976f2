//! mqnav-sim: the simulated autopilot and everything sans-IO around it, shared by the replay
//! harness (`mqnav-sitl`), the fuzzer, the benches and the library's tests.
//!
//! * [`recording`]: a recorded flight prepared for replay (IMU, attitude, simulated GNSS);
//! * [`scenario`]: the seeded outages, GNSS jumps, reboots and link faults of a replay;
//! * [`autopilot`]: ArduPilot or PX4 as a companion computer sees it: time in → messages out,
//!   messages in → reactions; [`encode`]: its side of the decoder's scalings;
//! * [`impair`]: the faulty link (loss, latency, jitter, reordering, duplication, drops);
//! * [`observe`]: what is heard back from the companion; [`score`]: its scoring by phase;
//! * [`pair`]: an autopilot and a companion core stepped in one process;
//! * [`flights`]: synthetic flights for tests.

pub mod autopilot;
pub mod encode;
pub mod flights;
pub mod impair;
pub mod observe;
pub mod pair;
pub mod recording;
pub mod scenario;
pub mod score;
