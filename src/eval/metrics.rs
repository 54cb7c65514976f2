//! Error metrics of PROTOCOL.md: position RMSE (3-D), horizontal RMSE and maximum error, pooled
//! over samples (RMS over all samples, not a mean of per-path RMSEs); figures over noise draws are
//! the mean of the per-draw pooled RMSE with its standard deviation. Consistency: the mean 2-D
//! horizontal NEES e_hᵀ Σ_h⁻¹ e_h (Bar-Shalom et al. 2001, §5.4), pooled over samples like the RMSE;
//! χ²(2) has mean 2, so a mean above 2 says the reported covariance is smaller than the error.

use crate::frames::Vec3;
use nalgebra::Matrix2;

/// Running sums of position errors.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub n: u64,
    pub sse: f64,
    pub sse_h: f64,
    pub max: f64,
    /// Sum and count of the horizontal NEES (samples scored with a covariance).
    pub nees_sum: f64,
    pub nees_n: u64,
}

/// e_hᵀ Σ_h⁻¹ e_h of a horizontal error (N, E) with its 2×2 covariance; None where the covariance
/// is not positive definite (or not finite), so that such a sample cannot pass as consistent.
pub fn horizontal_nees(e: &Vec3, p_h: &Matrix2<f64>) -> Option<f64> {
    let (a, b, d) = (p_h[(0, 0)], 0.5 * (p_h[(0, 1)] + p_h[(1, 0)]), p_h[(1, 1)]);
    let det = a * d - b * b;
    if !(a > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    // Inverse of [[a, b], [b, d]] is [[d, −b], [−b, a]] / det.
    let q = (d * e.x * e.x - 2.0 * b * e.x * e.y + a * e.y * e.y) / det;
    q.is_finite().then_some(q)
}

impl ErrorStats {
    pub fn add(&mut self, e: &Vec3) {
        let h2 = e.x * e.x + e.y * e.y;
        let d2 = h2 + e.z * e.z;
        self.n += 1;
        self.sse += d2;
        self.sse_h += h2;
        self.max = self.max.max(d2.sqrt());
    }
    /// [`ErrorStats::add`] with the estimate's horizontal covariance (NED m²) at the sample.
    /// A covariance that is not positive definite is counted in `n` but not in `nees_n`.
    pub fn add_with_covariance(&mut self, e: &Vec3, p_h: &Matrix2<f64>) {
        self.add(e);
        if let Some(q) = horizontal_nees(e, p_h) {
            self.nees_sum += q;
            self.nees_n += 1;
        }
    }
    pub fn merge(&mut self, o: &ErrorStats) {
        self.n += o.n;
        self.sse += o.sse;
        self.sse_h += o.sse_h;
        self.max = self.max.max(o.max);
        self.nees_sum += o.nees_sum;
        self.nees_n += o.nees_n;
    }
    /// Mean horizontal NEES; None without a sample scored with a covariance.
    pub fn mean_nees(&self) -> Option<f64> {
        (self.nees_n > 0).then(|| self.nees_sum / self.nees_n as f64)
    }
    pub fn rmse(&self) -> f64 {
        (self.sse / self.n.max(1) as f64).sqrt()
    }
    pub fn hrmse(&self) -> f64 {
        (self.sse_h / self.n.max(1) as f64).sqrt()
    }
}

/// A figure over noise draws: mean and standard deviation of the per-draw pooled RMSE.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Figure {
    pub rmse_m: f64,
    pub rmse_sd_m: f64,
    pub hrmse_m: f64,
    /// Largest error of any sample in any draw.
    pub max_m: f64,
    pub draws: usize,
    /// Reference samples scored per draw.
    pub samples: u64,
    /// Mean horizontal NEES over every sample of every draw (2 when consistent); None where the
    /// scenario has no covariance (S3).
    pub mean_nees: Option<f64>,
}

impl Figure {
    /// From one pooled `ErrorStats` per draw.
    pub fn from_draws(per_draw: &[ErrorStats]) -> Self {
        let k = per_draw.len();
        if k == 0 {
            return Self::default();
        }
        let r: Vec<f64> = per_draw.iter().map(ErrorStats::rmse).collect();
        let mean = r.iter().sum::<f64>() / k as f64;
        let sd = if k > 1 {
            (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1) as f64).sqrt()
        } else {
            0.0
        };
        Figure {
            rmse_m: mean,
            rmse_sd_m: sd,
            hrmse_m: per_draw.iter().map(ErrorStats::hrmse).sum::<f64>() / k as f64,
            max_m: per_draw.iter().map(|s| s.max).fold(0.0, f64::max),
            draws: k,
            samples: per_draw[0].n,
            mean_nees: per_draw
                .iter()
                .fold(ErrorStats::default(), |mut a, s| {
                    a.merge(s);
                    a
                })
                .mean_nees(),
        }
    }
}

/// Paired improvement 100·(baseline − ours)/baseline per draw: (mean, sd).
pub fn paired_improvement(baseline: &[ErrorStats], ours: &[ErrorStats]) -> (f64, f64) {
    let v: Vec<f64> = baseline
        .iter()
        .zip(ours)
        .map(|(b, o)| 100.0 * (b.rmse() - o.rmse()) / b.rmse())
        .collect();
    let k = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / k;
    let sd = if v.len() > 1 {
        (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (k - 1.0)).sqrt()
    } else {
        0.0
    };
    (mean, sd)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_is_rms_over_samples_not_mean_of_rmses() {
        let mut a = ErrorStats::default();
        a.add(&Vec3::new(3.0, 4.0, 0.0)); // 5 m
        let mut b = ErrorStats::default();
        for _ in 0..3 {
            b.add(&Vec3::new(0.0, 0.0, 1.0)); // 1 m ×3
        }
        let mut p = a;
        p.merge(&b);
        assert!((p.rmse() - (28.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((p.hrmse() - (25.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert_eq!(p.max, 5.0);
    }

    #[test]
    fn nees_matches_the_closed_form_and_chi_square_on_gaussian_errors() {
        // Diagonal: (3/3)² + (4/2)² = 5.
        let d = Matrix2::new(9.0, 0.0, 0.0, 4.0);
        let q = horizontal_nees(&Vec3::new(3.0, 4.0, 7.0), &d).unwrap();
        assert!((q - 5.0).abs() < 1e-12, "{q}");
        // Correlated, against nalgebra's general inverse.
        let p = Matrix2::new(4.0, 1.5, 1.5, 2.0);
        let e = nalgebra::Vector2::new(1.0, -2.0);
        let want = (e.transpose() * p.try_inverse().unwrap() * e)[(0, 0)];
        let got = horizontal_nees(&Vec3::new(1.0, -2.0, 0.0), &p).unwrap();
        assert!((got - want).abs() < 1e-12, "{got} {want}");
        // Not positive definite: no figure.
        assert!(horizontal_nees(&Vec3::zeros(), &Matrix2::new(1.0, 2.0, 2.0, 1.0)).is_none());
        assert!(horizontal_nees(&Vec3::zeros(), &Matrix2::zeros()).is_none());
        // Errors drawn from N(0, P) through its Cholesky factor: χ²(2), mean 2 (sd of the mean
        // 2/√n = 0.009 for n = 50 000), and 4 when the covariance reported is half the real one.
        let l = p.cholesky().unwrap().l();
        let mut rng = super::super::gnss_sim::NoiseStream::from_seed_string("nees");
        let (mut honest, mut halved) = (ErrorStats::default(), ErrorStats::default());
        for _ in 0..50_000 {
            let v = l * nalgebra::Vector2::new(rng.normal(), rng.normal());
            let e = Vec3::new(v.x, v.y, 0.0);
            honest.add_with_covariance(&e, &p);
            halved.add_with_covariance(&e, &(p * 0.5));
        }
        assert!((honest.mean_nees().unwrap() - 2.0).abs() < 0.04);
        assert!((halved.mean_nees().unwrap() - 4.0).abs() < 0.08);
        assert_eq!(ErrorStats::default().mean_nees(), None);
    }

    #[test]
    fn figure_over_draws() {
        let mk = |e: f64| {
            let mut s = ErrorStats::default();
            s.add(&Vec3::new(e, 0.0, 0.0));
            s
        };
        let f = Figure::from_draws(&[mk(1.0), mk(3.0)]);
        assert_eq!(f.rmse_m, 2.0);
        assert!((f.rmse_sd_m - 2f64.sqrt()).abs() < 1e-12);
        let (m, _) = paired_improvement(&[mk(4.0), mk(2.0)], &[mk(3.0), mk(1.0)]);
        assert!((m - 37.5).abs() < 1e-12);
    }
}
