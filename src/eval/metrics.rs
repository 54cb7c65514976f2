//! Error metrics of PROTOCOL.md: position RMSE (3-D), horizontal RMSE and maximum error, pooled
//! over samples (RMS over all samples, not a mean of per-path RMSEs); figures over noise draws are
//! the mean of the per-draw pooled RMSE with its standard deviation.

use crate::frames::Vec3;

/// Running sums of position errors.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub n: u64,
    pub sse: f64,
    pub sse_h: f64,
    pub max: f64,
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
    pub fn merge(&mut self, o: &ErrorStats) {
        self.n += o.n;
        self.sse += o.sse;
        self.sse_h += o.sse_h;
        self.max = self.max.max(o.max);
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
