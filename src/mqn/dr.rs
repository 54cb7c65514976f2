//! Network dead reckoning: position propagated window by window from the regressed motion and a
//! heading.
//!
//! * The paper's equations (its eqs. for x, y, z): x += d·cos ψ, y += d·sin ψ, z += Δh with ψ the
//!   AHRS heading. They assume the body moves where its nose points, which tail-first and sideways
//!   legs break.
//! * Ours: p += R_z(ψ)·Δp_h, the regressed displacement vector turned from the heading frame into
//!   NED, so backwards and sideways motion come out right.
//!
//! Windows of 120 samples span 119 sample intervals; consecutive non-overlapping windows leave one
//! interval between them. The propagation scales each window's displacement by 120/119 so that the
//! chain covers the whole time line.

use super::model::Prediction;
use super::window::{heading_to_ned, WINDOW};
use crate::frames::Vec3;

/// Which propagation equations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DrEquations {
    /// x += d cos ψ, y += d sin ψ, z += Δh (NED: D −= Δh).
    Paper,
    /// p += R_z(ψ) Δp_h (falls back to the paper's when the model has no vector output).
    Vector,
}

/// Displacement in NED over one window from a prediction and the heading at the window start.
pub fn window_displacement(p: &Prediction, psi: f64, eq: DrEquations) -> Vec3 {
    match (eq, p.disp_h) {
        (DrEquations::Vector, Some(v)) => heading_to_ned(&v, psi),
        _ => Vec3::new(p.d * psi.cos(), p.d * psi.sin(), -p.dh),
    }
}

/// Scale from a window's own span (WINDOW − 1 intervals) to the stride between windows.
pub fn span_to_stride(stride: usize) -> f64 {
    stride as f64 / (WINDOW - 1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pred(d: f64, dh: f64, v: Option<Vec3>) -> Prediction {
        Prediction {
            d,
            dh,
            disp_h: v,
            var_h: None,
        }
    }

    #[test]
    fn paper_equations_follow_the_heading() {
        let psi = 30f64.to_radians();
        let dp = window_displacement(&pred(2.0, 0.5, None), psi, DrEquations::Paper);
        assert!((dp - Vec3::new(2.0 * psi.cos(), 2.0 * psi.sin(), -0.5)).norm() < 1e-12);
    }

    #[test]
    fn vector_equations_handle_tail_first_flight() {
        // Nose to the east, flying backwards (west) at 3 m per window: the paper's equations send
        // the vehicle east, ours west.
        let psi = std::f64::consts::FRAC_PI_2;
        let p = pred(3.0, 0.0, Some(Vec3::new(-3.0, 0.0, 0.0)));
        let ours = window_displacement(&p, psi, DrEquations::Vector);
        let paper = window_displacement(&p, psi, DrEquations::Paper);
        assert!((ours - Vec3::new(0.0, -3.0, 0.0)).norm() < 1e-12, "{ours}");
        assert!((paper - Vec3::new(0.0, 3.0, 0.0)).norm() < 1e-12, "{paper}");
    }

    #[test]
    fn stride_scale() {
        assert!((span_to_stride(120) - 120.0 / 119.0).abs() < 1e-15);
    }
}
