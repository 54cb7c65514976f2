//! mqnav: inertial navigation for drones and mobile robots that lose GNSS.
//!
//! Layers, each importing only those below it:
//!
//! ```text
//!   eval/  (offline evaluation, GNSS simulation)      mavlink/  (the daemon's sans-IO core)
//!      |                \                               /
//!   dataset/ (loaders, training windows)             /
//!      |                  \                         /
//!      |                    nav/  (INS, EKF, aiding sources, navigator, estimator config)
//!      |                   /
//!   mqn/  (the network: window, model runtime, dead reckoning, periodicity)
//!      |
//!   frames, earth, config  (conventions, WGS-84, configuration plumbing)
//! ```
//!
//! The navigation core is sans-IO: [`nav::navigator::Navigator`] (a strapdown INS in a 15-state
//! error-state EKF with its aiding sources) is a plain value fed with timestamped samples and
//! measurements. The offline evaluation ([`eval`]), the daemon `mqnavd` (through
//! [`mavlink::companion`]) and the replay harness drive the very same types.
//! Conventions (frames, units, time) are stated once, in [`frames`].

pub mod config;
pub mod dataset;
pub mod earth;
pub mod eval;
pub mod frames;
pub mod mavlink;
pub mod mqn;
pub mod nav;
