//! A floor on the horizontal position covariance in dead reckoning from the heading's
//! uncertainty and the track since the loss (issue 11 item 4): what the linearised error-state
//! model cannot carry once the heading is uncertain by tens of degrees.
//!
//! In dead reckoning on body-frame motion (the network's displacement, the motion constraints)
//! the track is right in the body's frame and turned by the heading error: the truth's increment
//! is R(δψ_k)·dr_k for the estimate's increment dr_k, and the position error since the loss is
//! e = Σ_k (R(δψ_k) − I) dr_k. The EKF's P carries this to first order, δp ≈ ∫ −[v×] ε dt, i.e.
//! (distance)·σ_ψ, which is meaningless once σ_ψ is tens of degrees: the true error is the chord
//! of a rotation, up to 2|r|, and the linear P, built about one wrong heading, is far below it.
//!
//! The floor, derived here, uses only the marginal of each δψ_k, N(0, σ_k²) with σ_k² the filter's
//! own heading variance at the step (any correlation in time is allowed). With c = cos δψ,
//! s = sin δψ and u, u⊥ the unit vectors along and across dr_k:
//! (R − I) dr = |dr| [(c − 1) u + s u⊥], E(c − 1) s = 0 (odd), E c = e^{−σ²/2},
//! E c² = (1 + e^{−2σ²})/2, so its second moment is
//! M_k = |dr|² [α u uᵀ + β u⊥ u⊥ᵀ], α = E(c − 1)² = 3/2 − 2e^{−σ²/2} + e^{−2σ²}/2,
//! β = E s² = (1 − e^{−2σ²})/2, tr M_k = 2|dr|²(1 − e^{−σ²/2}) (→ |dr|²σ² for small σ, 2|dr|²
//! saturated). For the sum, Cauchy–Schwarz gives, for any weights w_k > 0 and any direction z,
//! (zᵀe)² = (Σ √w_k · zᵀx_k/√w_k)² ≤ (Σ w_k)(Σ (zᵀx_k)²/w_k), so
//! E e eᵀ ⪯ B = (Σ_k w_k) · Σ_k M_k / w_k, and with w_k = √(tr M_k) tr B = (Σ_k √tr M_k)², the
//! Minkowski bound. B is exact for a straight track with a constant heading error (the case of a
//! turn-on gyro bias) and conservative where the track turns back on itself.
//!
//! The floor is then P_h ← P_h + (B − P_h)₊ (the positive part of the difference, ⪰ 0), which
//! makes P_h ⪰ B and P_h ⪰ its old self: inflation only ([`crate::nav::ekf::Ekf::floor_horizontal_position`]).

use nalgebra::{Matrix2, Vector2};

/// The bound's running sums since the loss.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadingChord {
    /// Σ_k w_k, m.
    w: f64,
    /// Σ_k M_k / w_k, m.
    a: Matrix2<f64>,
}

impl HeadingChord {
    /// One increment of the estimated horizontal track (N, E metres) while the heading is
    /// uncertain by `var_psi` (rad², the filter's P_ψψ).
    pub fn step(&mut self, dr: Vector2<f64>, var_psi: f64) {
        let d = dr.norm();
        if !(d.is_finite() && d > 0.0 && var_psi.is_finite() && var_psi > 0.0) {
            return;
        }
        // 1 − e^{−x} by exp_m1: exact where σ is a fraction of a degree.
        let tr = -2.0 * (-0.5 * var_psi).exp_m1();
        let beta = -0.5 * (-2.0 * var_psi).exp_m1();
        let alpha = (tr - beta).max(0.0);
        let s = tr.sqrt();
        let u = dr / d;
        let v = Vector2::new(-u.y, u.x);
        self.w += d * s;
        self.a += (u * u.transpose() * alpha + v * v.transpose() * beta) * (d / s);
    }

    /// B = (Σ w_k)(Σ M_k / w_k): the second moment of the heading's share of the position error.
    pub fn bound(&self) -> Matrix2<f64> {
        self.a * self.w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Monte Carlo of e = Σ (R(δψ_k) − I) dr_k with the heading error of a gyro bias
    /// (δψ_k = b·t_k, b ~ N(0, σ_b²)) on a straight track and on a closed square.
    fn monte_carlo(track: &[Vector2<f64>], sigma_at: impl Fn(usize) -> f64) -> Matrix2<f64> {
        let n = 4000;
        let mut m = Matrix2::zeros();
        let mut seed = 12345u64;
        let mut normal = || {
            // Box–Muller on a 64-bit LCG: an independent generator for the check.
            let mut uni = || {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
            };
            let (a, b) = (uni(), uni());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        for _ in 0..n {
            let z = normal();
            let mut e = Vector2::zeros();
            for (k, dr) in track.iter().enumerate() {
                let a = z * sigma_at(k);
                let r = nalgebra::Rotation2::new(a);
                e += r * dr - dr;
            }
            m += e * e.transpose();
        }
        m / n as f64
    }

    /// B − E eeᵀ ⪰ 0, up to the Monte Carlo's sampling error (a share of tr E eeᵀ).
    fn covers(b: Matrix2<f64>, mc: Matrix2<f64>, tol: f64) -> bool {
        (b - mc).symmetric_eigen().eigenvalues.min() > -tol * mc.trace()
    }

    #[test]
    fn the_bound_is_the_chord_on_a_straight_track_and_covers_a_turning_one() {
        // 100 steps of 1 m east.
        let straight: Vec<_> = (0..100).map(|_| Vector2::new(0.0, 1.0)).collect();
        let run = |track: &[Vector2<f64>], sig: &dyn Fn(usize) -> f64| {
            let mut hc = HeadingChord::default();
            for (k, dr) in track.iter().enumerate() {
                hc.step(*dr, sig(k).powi(2));
            }
            (hc.bound(), monte_carlo(track, sig))
        };
        // A heading error of 1 rad from the loss on: the chord's second moment, exactly
        // (2|r|²(1 − e^{−1/2}) = 7869 m², within the Monte Carlo's few %).
        let (b, mc) = run(&straight, &|_| 1.0);
        let chord = 2.0 * 100.0f64.powi(2) * (1.0 - (-0.5f64).exp());
        assert!((b.trace() / chord - 1.0).abs() < 1e-9, "{}", b.trace());
        assert!((mc.trace() / chord - 1.0).abs() < 0.05, "{}", mc.trace());
        assert!(covers(b, mc, 0.05));
        // A gyro bias's error, growing to 90° (correlated in time): covered.
        let growing = |k: usize| 1.5 * (k + 1) as f64 / 100.0;
        let (b, mc) = run(&straight, &growing);
        assert!(covers(b, mc, 0.05), "{b} vs {mc}");
        // A small error: the linear model's |r|²σ² across the track, nothing along it.
        let (s, _) = run(&straight, &|_| 1e-3);
        assert!((s[(0, 0)] - 100.0f64.powi(2) * 1e-6).abs() < 1e-6, "{s}");
        assert!(s[(1, 1)] < 1e-5 * s[(0, 0)], "{s}");
        // A closed square (the error returns towards zero): still covered, conservatively.
        let square: Vec<_> = (0..100)
            .map(|k| match k / 25 {
                0 => Vector2::new(1.0, 0.0),
                1 => Vector2::new(0.0, 1.0),
                2 => Vector2::new(-1.0, 0.0),
                _ => Vector2::new(0.0, -1.0),
            })
            .collect();
        let (b, mc) = run(&square, &growing);
        assert!(covers(b, mc, 0.0), "{b} vs {mc}");
        // Saturated: never beyond the largest possible error, 2 × the path length.
        let (b, _) = run(&square, &|_| 10.0);
        assert!(b.trace() <= 4.0 * 100.0f64.powi(2) * (1.0 + 1e-9), "{b}");
    }

    #[test]
    fn no_motion_or_no_heading_uncertainty_adds_nothing() {
        let mut hc = HeadingChord::default();
        hc.step(Vector2::zeros(), 1.0);
        hc.step(Vector2::new(1.0, 0.0), 0.0);
        hc.step(Vector2::new(f64::NAN, 0.0), 1.0);
        assert_eq!(hc.bound(), Matrix2::zeros());
    }
}
