//! What became of each network window the navigator wanted in an outage (issue 12 item 5): used,
//! or left out and by which rule. Kept only when asked for ([`crate::nav::navigator::Navigator::with_window_log`]):
//! `mqnav eval` scores each window's displacement against the reference, which says whether each
//! gate keeps out the windows that would have hurt.

use crate::frames::Vec3;
use serde::Serialize;

/// Why an outage window was used or left out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WindowFate {
    /// Fused at full weight.
    Used,
    /// Fused with its weight reduced by the step rule (`network.max_step_sigmas`).
    Deweighted,
    /// Fused with its variance inflated by the OOD gate (`ood_gate.far_variance_scale`).
    Inflated,
    /// Left out: the periodicity detector saw no periodic motion (`require_periodic`).
    Periodicity,
    /// Left out: the window's input lies too far from the training windows (`ood_gate`).
    OutOfDistribution,
    /// Left out: the learnt inflation λ is above `network_error.max_inflation`.
    Agreement,
    /// Left out: the learnt error is beyond `network_error.max_error_sigmas` of its prior.
    ErrorBound,
    /// Left out by the filter: refused by the step rule or the χ² gate, or not a valid update.
    Refused,
}

impl WindowFate {
    pub const ALL: [WindowFate; 8] = [
        WindowFate::Used,
        WindowFate::Deweighted,
        WindowFate::Inflated,
        WindowFate::Periodicity,
        WindowFate::OutOfDistribution,
        WindowFate::Agreement,
        WindowFate::ErrorBound,
        WindowFate::Refused,
    ];

    /// Whether the window reached the filter.
    pub fn used(self) -> bool {
        matches!(
            self,
            WindowFate::Used | WindowFate::Deweighted | WindowFate::Inflated
        )
    }

    pub fn name(self) -> &'static str {
        match self {
            WindowFate::Used => "used",
            WindowFate::Deweighted => "deweighted",
            WindowFate::Inflated => "inflated",
            WindowFate::Periodicity => "periodicity",
            WindowFate::OutOfDistribution => "out-of-distribution",
            WindowFate::Agreement => "agreement",
            WindowFate::ErrorBound => "error-bound",
            WindowFate::Refused => "refused",
        }
    }
}

/// One window: its first and last sample times, the network's displacement in the heading frame
/// at its start (None if inference failed), and its fate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowRecord {
    pub t_a: f64,
    pub t_b: f64,
    pub disp_h: Option<Vec3>,
    pub fate: WindowFate,
}
