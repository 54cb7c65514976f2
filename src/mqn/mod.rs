//! Mini-QuadNet (MQN) and our compact network: learned inertial dead reckoning. Depends only on
//! the conventions ([`crate::frames`]) and the configuration plumbing; the estimator uses it.
//!
//! * [`window`]: the network's input window, its rate and the heading frame of its outputs, as
//!   PROTOCOL.md defines them (the labelled windows of a recording are built by
//!   [`crate::dataset::windows`] and exported for training in Python);
//! * [`model`]: a trained network and its metadata, validated and run with tract;
//! * [`dr`]: dead reckoning with the paper's equations and ours;
//! * [`periodicity`]: the detector that gates network updates to periodic motion;
//! * [`ood`]: how far a window lies from the model's training windows (the OOD gate's score).
//!
//! The network's measurement in the filter is an aiding source, [`crate::nav::aiding::network`].

pub mod dr;
pub mod model;
pub mod ood;
pub mod periodicity;
pub mod window;
