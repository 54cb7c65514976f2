//! IMU stream conditioning for live data: autopilot scalings to SI, the sensor-to-body rotation,
//! and streaming resampling onto the uniform grid the estimator and the network expect.
//!
//! Sans-IO: fed with timestamped raw samples (microseconds, as MAVLink carries them), it returns
//! the grid samples that became available. Gaps, repeated or backward timestamps (an autopilot
//! reboot) and bad values are counted, never silently absorbed: a gap longer than `max_gap_s`
//! or time going backwards restarts the grid, and the caller sees it in [`ResamplerStats`].

use crate::frames::{ImuSample, Quat, Vec3};

/// Standard gravity used by MAVLink's milli-g scaling, m/s².
pub const G0: f64 = 9.806_65;

/// RAW_IMU / SCALED_IMU scaling (ArduPilot): accelerations in milli-g, rates in milli-rad/s,
/// body FRD. Returns (specific force m/s², rate rad/s).
pub fn from_scaled_imu(acc_mg: [i16; 3], gyro_mrad_s: [i16; 3]) -> (Vec3, Vec3) {
    let f = Vec3::new(acc_mg[0] as f64, acc_mg[1] as f64, acc_mg[2] as f64) * (G0 / 1000.0);
    let w = Vec3::new(
        gyro_mrad_s[0] as f64,
        gyro_mrad_s[1] as f64,
        gyro_mrad_s[2] as f64,
    ) / 1000.0;
    (f, w)
}

#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ResamplerStats {
    pub raw_samples: u64,
    pub grid_samples: u64,
    /// Raw samples whose time did not increase (duplicates, reordering), dropped.
    pub not_increasing: u64,
    /// Time jumped backwards by more than a second (an autopilot reboot): grid restarted.
    pub clock_restarts: u64,
    /// Gaps longer than `max_gap_s`: grid restarted across them.
    pub gaps: u64,
    /// Samples with non-finite or absurd values, dropped.
    pub bad_values: u64,
}

/// Streaming linear resampler onto t_k = t_start + k / rate.
#[derive(Debug, Clone)]
pub struct Resampler {
    rate_hz: f64,
    max_gap_s: f64,
    /// Sensor-to-body rotation C_s^b.
    mount: Quat,
    prev: Option<ImuSample>,
    /// Next grid time, s.
    next_t: Option<f64>,
    stats: ResamplerStats,
}

impl Resampler {
    pub fn new(rate_hz: f64, max_gap_s: f64, mount: Quat) -> Self {
        Self {
            rate_hz,
            max_gap_s,
            mount,
            prev: None,
            next_t: None,
            stats: ResamplerStats::default(),
        }
    }

    pub fn stats(&self) -> &ResamplerStats {
        &self.stats
    }

    /// Feed one raw sample in the sensor frame (seconds, SI); returns the grid samples (body frame)
    /// up to its time. A restart is reported by the returned flag being true: the caller must not
    /// integrate across it as if the stream were continuous.
    pub fn push(&mut self, t: f64, f_s: Vec3, w_s: Vec3, out: &mut Vec<ImuSample>) -> bool {
        self.stats.raw_samples += 1;
        let ok = t.is_finite()
            && f_s.iter().chain(w_s.iter()).all(|x| x.is_finite())
            && f_s.norm() < 50.0 * G0
            && w_s.norm() < 50.0;
        if !ok {
            self.stats.bad_values += 1;
            return false;
        }
        let s = ImuSample {
            t,
            f_b: self.mount * f_s,
            w_b: self.mount * w_s,
        };
        let mut restarted = false;
        if let Some(p) = self.prev {
            if t <= p.t {
                if p.t - t > 1.0 {
                    self.stats.clock_restarts += 1;
                    restarted = true;
                    self.prev = None;
                    self.next_t = None;
                } else {
                    self.stats.not_increasing += 1;
                    return false;
                }
            } else if t - p.t > self.max_gap_s {
                self.stats.gaps += 1;
                restarted = true;
                self.prev = None;
                self.next_t = None;
            }
        }
        let Some(p) = self.prev.replace(s) else {
            // First sample (or after a restart): the grid starts on it.
            out.push(s);
            self.stats.grid_samples += 1;
            self.next_t = Some(t + 1.0 / self.rate_hz);
            return restarted;
        };
        let dt = 1.0 / self.rate_hz;
        let mut k = self.next_t.unwrap_or(t);
        // MAVLink stamps are whole microseconds: a grid time up to 1 µs past this sample is due
        // now (extrapolated by at most 1 µs) rather than one sample later.
        while k <= t + 1e-6 {
            let a = (k - p.t) / (s.t - p.t);
            out.push(ImuSample {
                t: k,
                f_b: p.f_b + (s.f_b - p.f_b) * a,
                w_b: p.w_b + (s.w_b - p.w_b) * a,
            });
            self.stats.grid_samples += 1;
            k += dt;
        }
        self.next_t = Some(k);
        restarted
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_imu_scaling() {
        let (f, w) = from_scaled_imu([0, 0, -1000], [1000, -500, 0]);
        assert!((f.z + G0).abs() < 1e-12);
        assert!((w.x - 1.0).abs() < 1e-12 && (w.y + 0.5).abs() < 1e-12);
    }

    #[test]
    fn resamples_a_100hz_sine_onto_120hz() {
        let mut r = Resampler::new(120.0, 0.1, Quat::identity());
        let mut out = Vec::new();
        let sig = |t: f64| (2.0 * std::f64::consts::PI * 1.5 * t).sin();
        for k in 0..=500 {
            let t = 10.0 + k as f64 / 100.0;
            r.push(
                t,
                Vec3::new(sig(t), 0.0, -9.8),
                Vec3::new(0.0, 0.0, sig(t)),
                &mut out,
            );
        }
        // 5 s at 120 Hz plus the first sample.
        assert_eq!(out.len(), 601);
        for w in out.windows(2) {
            assert!((w[1].t - w[0].t - 1.0 / 120.0).abs() < 1e-9);
        }
        // Linear interpolation of a 1.5-Hz sine sampled at 100 Hz: error ≤ (2π·1.5/100)²/8 ≈ 1.1e-3.
        let worst = out
            .iter()
            .map(|s| (s.f_b.x - sig(s.t)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1.2e-3, "{worst}");
    }

    #[test]
    fn mount_rotation_is_applied() {
        // Sensor mounted upside down about x (FLU-like): its z reads +g at rest; in body FRD −g.
        let mount = Quat::from_axis_angle(&Vec3::x_axis(), std::f64::consts::PI);
        let mut r = Resampler::new(120.0, 0.1, mount);
        let mut out = Vec::new();
        r.push(
            0.0,
            Vec3::new(0.0, 0.0, G0),
            Vec3::new(0.0, 0.1, 0.0),
            &mut out,
        );
        assert!((out[0].f_b.z + G0).abs() < 1e-9 && (out[0].w_b.y + 0.1).abs() < 1e-12);
    }

    #[test]
    fn duplicates_gaps_reboots_and_nan_are_counted() {
        let mut r = Resampler::new(120.0, 0.1, Quat::identity());
        let mut out = Vec::new();
        let f = Vec3::new(0.0, 0.0, -9.8);
        assert!(!r.push(1.0, f, Vec3::zeros(), &mut out));
        r.push(1.01, f, Vec3::zeros(), &mut out);
        r.push(1.01, f, Vec3::zeros(), &mut out); // duplicate
        r.push(1.005, f, Vec3::zeros(), &mut out); // reordered
        r.push(1.02, Vec3::new(f64::NAN, 0.0, 0.0), Vec3::zeros(), &mut out);
        assert!(
            r.push(1.5, f, Vec3::zeros(), &mut out),
            "a 0.48-s gap restarts the grid"
        );
        assert!(
            r.push(0.2, f, Vec3::zeros(), &mut out),
            "a reboot restarts the grid"
        );
        let s = r.stats();
        assert_eq!(
            (s.not_increasing, s.bad_values, s.gaps, s.clock_restarts),
            (2, 1, 1, 1),
            "{s:?}"
        );
        assert!(out.iter().all(|x| x.f_b.iter().all(|v| v.is_finite())));
    }
}
