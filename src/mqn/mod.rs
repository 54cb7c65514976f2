//! Mini-QuadNet (MQN) and our compact network: learned inertial dead reckoning.
//!
//! * [`window`]: the network's input windows and labels, exactly as PROTOCOL.md defines them
//!   (also exported for training in Python, so that alignment, frames and labels have one source).

pub mod window;
