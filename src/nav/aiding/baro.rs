//! Barometric altitude aiding: the sample type, the measurement with the filter's barometer-bias
//! state, its settings, and the policy for a barometer that misbehaves.
//!
//! A barometer measures pressure altitude (ISA, [`crate::earth::pressure_altitude_m`]), which
//! differs from the geodetic height by the weather, the ISA's misfit to the day's atmosphere (up to
//! hundreds of metres against the ellipsoid) and the sensor's own drift (metres as it warms up).
//! The filter carries the difference as a bias state b (Groves §16.2.2): z = h + b + noise, with b
//! a random walk, set from the first sample. The barometer then holds the vertical channel: the
//! INS's height drift shows in z as a change that the slow bias cannot explain.
//!
//! Bad input, each counted and logged, navigation going on without it: a non-finite altitude or
//! one outside the ISA altitudes of 300–1100 hPa; a frozen sensor (the same reading for
//! `frozen_after_s`); a jump (the χ² gate; a jump that persists for `reset_after_s` re-anchors
//! the bias on the new readings, not the position).

use crate::config::{Problems, Validate};
use crate::earth;
use crate::nav::aiding::{fuse, MeasurementModel, Nominal};
use crate::nav::ekf::{Ekf, UpdateOutcome, IBB, IP, N};
use nalgebra::{SMatrix, SVector};

/// One barometer reading on the IMU clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroSample {
    /// Seconds, on the same clock as the IMU samples.
    pub t: f64,
    /// Pressure altitude, m (up).
    pub alt_m: f64,
}

/// A pressure altitude z: h(x) = height + barometer bias, H = −1 at δp_D (δh = −δp_D), +1 at δb.
#[derive(Debug, Clone, Copy)]
pub struct Altitude {
    pub alt_m: f64,
    /// 1-σ, m.
    pub sigma: f64,
    pub gate: Option<f64>,
}

impl MeasurementModel<1> for Altitude {
    /// None until the bias is set.
    fn predict(&self, x: &Nominal) -> Option<SVector<f64, 1>> {
        x.baro_bias
            .map(|b| SVector::<f64, 1>::new(x.state.pos.h + b))
    }
    fn residual(&self, x: &Nominal) -> Option<SVector<f64, 1>> {
        self.predict(x).map(|h| h.map(|h| self.alt_m - h))
    }
    fn jacobian(&self, _: &Nominal) -> (SMatrix<f64, 1, N>, Option<SMatrix<f64, 1, 3>>) {
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[(0, IP + 2)] = -1.0;
        h[(0, IBB)] = 1.0;
        (h, None)
    }
    fn noise(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(self.sigma * self.sigma)
    }
    fn gate(&self) -> Option<f64> {
        self.gate
    }
}

/// Barometer fusion settings (`estimator.baro`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaroFusion {
    /// Fuse barometer samples where the vehicle sends them.
    pub enabled: bool,
    /// 1-σ of one reading, m (sensor noise and the propellers' pressure field).
    pub sigma_m: f64,
    /// Random walk of the bias, m/√s. PROTOCOL.md's S7 barometer drifts 0.01; a real one warming
    /// up drifts metres in ten minutes (0.1 m/√s for that stretch), hence more.
    pub bias_walk_m_per_sqrt_s: f64,
    /// Extra 1-σ of the bias when it is set from a sample, m, on top of the height's own
    /// uncertainty (which the bias inherits).
    pub bias_sigma_m: f64,
    /// χ² gate on the innovation (1 dof; 10.83 = 99.9 %). 0 disables the gate.
    pub gate_chi2: f64,
    /// Re-anchor the bias on the readings after they have been rejected for this long, s.
    pub reset_after_s: f64,
    /// The same reading for this long is a frozen sensor, refused until it changes, s.
    pub frozen_after_s: f64,
}

impl Default for BaroFusion {
    fn default() -> Self {
        Self {
            enabled: true,
            sigma_m: 0.5,
            bias_walk_m_per_sqrt_s: 0.05,
            bias_sigma_m: 1.0,
            gate_chi2: 10.83,
            reset_after_s: 5.0,
            frozen_after_s: 2.0,
        }
    }
}

impl Validate for BaroFusion {
    fn check(&self, p: &mut Problems) {
        p.positive("sigma_m", self.sigma_m);
        p.positive("bias_walk_m_per_sqrt_s", self.bias_walk_m_per_sqrt_s);
        p.non_negative("bias_sigma_m", self.bias_sigma_m);
        p.non_negative("gate_chi2", self.gate_chi2);
        p.positive("reset_after_s", self.reset_after_s);
        p.positive("frozen_after_s", self.frozen_after_s);
    }
}

/// What the barometer aiding did with one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BaroOutcome {
    /// The first usable sample set the bias.
    BiasSet,
    Fused {
        nis: f64,
    },
    Rejected {
        nis: f64,
    },
    /// Readings rejected for longer than the reset time: the bias is re-anchored on them.
    BiasReset,
    /// Non-finite, or outside the ISA altitudes of 300–1100 hPa.
    Invalid,
    /// The same reading for `frozen_after_s` or longer.
    Frozen,
    /// Fusion is disabled.
    Off,
}

/// The barometer as an aiding source: gated fusion of the altitude with the bias state, and the
/// bad-input policy of the module docs.
#[derive(Debug, Clone)]
pub struct BaroAiding {
    cfg: BaroFusion,
    /// The last reading and since when it has not changed.
    last: Option<(f64, f64)>,
    rejecting_since: Option<f64>,
}

impl BaroAiding {
    pub fn new(cfg: BaroFusion) -> Self {
        Self {
            cfg,
            last: None,
            rejecting_since: None,
        }
    }

    fn gate(&self) -> Option<f64> {
        (self.cfg.gate_chi2 > 0.0).then_some(self.cfg.gate_chi2)
    }

    /// Fuse one sample (the filter must have been propagated to its time).
    pub fn update(&mut self, ekf: &mut Ekf, s: &BaroSample) -> BaroOutcome {
        if !self.cfg.enabled {
            return BaroOutcome::Off;
        }
        // ISA altitude falls with pressure: 1100 hPa is the lowest altitude, 300 hPa the highest.
        let range = earth::pressure_altitude_m(1100.0)..=earth::pressure_altitude_m(300.0);
        if !(s.t.is_finite() && s.alt_m.is_finite() && range.contains(&s.alt_m)) {
            return BaroOutcome::Invalid;
        }
        let since = match self.last {
            Some((alt, since)) if alt == s.alt_m => since,
            _ => s.t,
        };
        self.last = Some((s.alt_m, since));
        if s.t - since >= self.cfg.frozen_after_s {
            return BaroOutcome::Frozen;
        }
        let walk = self.cfg.bias_walk_m_per_sqrt_s;
        let Some(_) = ekf.baro_bias() else {
            self.init_bias(ekf, s.alt_m, walk);
            return BaroOutcome::BiasSet;
        };
        let m = Altitude {
            alt_m: s.alt_m,
            sigma: self.cfg.sigma_m,
            gate: self.gate(),
        };
        match fuse(ekf, &m) {
            UpdateOutcome::Accepted { nis } => {
                self.rejecting_since = None;
                BaroOutcome::Fused { nis }
            }
            UpdateOutcome::Rejected { nis } => {
                let since = *self.rejecting_since.get_or_insert(s.t);
                if s.t - since >= self.cfg.reset_after_s {
                    self.rejecting_since = None;
                    self.init_bias(ekf, s.alt_m, walk);
                    BaroOutcome::BiasReset
                } else {
                    BaroOutcome::Rejected { nis }
                }
            }
            UpdateOutcome::Invalid => BaroOutcome::Invalid,
        }
    }

    /// b = z − ĥ: its error δb = δp_D − noise inherits the height's variance; the extra
    /// `bias_sigma_m` covers what a reading right after a jump or at start-up may still carry.
    fn init_bias(&self, ekf: &mut Ekf, alt_m: f64, walk: f64) {
        let var_h = ekf.covariance()[(IP + 2, IP + 2)];
        let sigma = (var_h + self.cfg.sigma_m.powi(2) + self.cfg.bias_sigma_m.powi(2)).sqrt();
        ekf.init_baro_bias(alt_m, sigma, walk);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::earth::Origin;
    use crate::frames::{ImuSample, Quat, Vec3};
    use crate::nav::ekf::{InitialSigma, ProcessNoise};
    use crate::nav::ins::NavState;

    /// A stationary filter whose accelerometer reads `accel_bias_d` m/s² too much along down
    /// (what makes the unaided vertical channel diverge), fed barometer readings at 10 Hz of
    /// `alt(t)`; the true height is 0 and the pressure altitude's offset 250 m.
    fn run(alt: impl Fn(f64) -> f64, secs: f64, accel_bias_d: f64) -> (Ekf, Vec<BaroOutcome>) {
        let origin = Origin::protocol_default();
        let g = earth::gravity(origin.geo.lat, origin.geo.h);
        let mut ekf = Ekf::new(
            NavState {
                t: 0.0,
                pos: origin.geo,
                v_n: Vec3::zeros(),
                q: Quat::identity(),
                b_a: Vec3::zeros(),
                b_g: Vec3::zeros(),
            },
            &InitialSigma {
                pos: Vec3::repeat(1.0),
                vel: Vec3::repeat(0.1),
                att: Vec3::repeat(0.01),
                accel_bias: Vec3::repeat(0.1),
                gyro_bias: Vec3::repeat(1e-3),
            },
            ProcessNoise {
                accel: Vec3::repeat(0.05),
                gyro: Vec3::repeat(1e-4),
                accel_bias: Vec3::repeat(1e-4),
                gyro_bias: Vec3::repeat(1e-6),
            },
        );
        let mut aiding = BaroAiding::new(BaroFusion::default());
        let w = earth::earth_rate_n(origin.geo.lat);
        let mut out = Vec::new();
        for k in 0..=(secs * 100.0) as usize {
            let t = k as f64 / 100.0;
            ekf.propagate(&ImuSample {
                t,
                f_b: Vec3::new(0.0, 0.0, -g + accel_bias_d),
                w_b: w,
            })
            .unwrap();
            if k % 10 == 0 {
                out.push(aiding.update(
                    &mut ekf,
                    &BaroSample {
                        t,
                        alt_m: origin.geo.h + 250.0 + alt(t),
                    },
                ));
            }
        }
        (ekf, out)
    }

    /// A reproducible ±0.3 m noise (a barometer never repeats itself exactly).
    fn noise(t: f64) -> f64 {
        0.3 * (t * 37.0).sin() * (t * 11.0).cos()
    }

    fn height(ekf: &Ekf) -> f64 {
        ekf.state().pos.h - Origin::protocol_default().geo.h
    }

    #[test]
    fn the_barometer_holds_the_vertical_channel_and_the_offset_goes_into_the_bias() {
        // 0.05 m/s² unaided: ½·0.05·60² = 90 m after a minute (the next test).
        let (ekf, out) = run(noise, 60.0, 0.05);
        assert_eq!(out[0], BaroOutcome::BiasSet);
        assert!(
            out[1..]
                .iter()
                .all(|o| matches!(o, BaroOutcome::Fused { .. })),
            "{out:?}"
        );
        assert!(height(&ekf).abs() < 2.0, "height {:.2} m", height(&ekf));
        let b = ekf.baro_bias().unwrap();
        assert!((b - 250.0).abs() < 2.0, "bias {b:.2} m");
        // Honest: the height error within 3σ.
        let sd = ekf.covariance()[(IP + 2, IP + 2)].sqrt();
        assert!(
            height(&ekf).abs() < 3.0 * sd + 0.3,
            "{} vs σ {sd}",
            height(&ekf)
        );
    }

    #[test]
    fn without_barometer_samples_the_vertical_channel_drifts() {
        // The counterpart of the test above (it could fail): the same IMU, no barometer.
        let (ekf, _) = run(|_| f64::NAN, 60.0, 0.05);
        assert!(height(&ekf) < -50.0, "height {:.1} m", height(&ekf));
        assert_eq!(ekf.baro_bias(), None);
    }

    #[test]
    fn bad_readings_are_refused_and_navigation_goes_on() {
        // NaN for 2 s, a value outside the 300–1100 hPa altitudes for 2 s, then stuck at its
        // reading of 10 s.
        let alt = |t: f64| match t {
            t if (2.0..4.0).contains(&t) => f64::NAN,
            t if (4.0..6.0).contains(&t) => 20_000.0,
            t if t >= 10.0 => noise(10.0),
            t => noise(t),
        };
        let (ekf, out) = run(alt, 20.0, 0.0);
        let count = |f: fn(&BaroOutcome) -> bool| out.iter().filter(|o| f(o)).count();
        assert_eq!(count(|o| *o == BaroOutcome::Invalid), 40, "{out:?}");
        // Frozen from 2 s after the value stopped changing: 12.0 … 20.0 s.
        assert_eq!(count(|o| *o == BaroOutcome::Frozen), 81, "{out:?}");
        assert!(height(&ekf).abs() < 2.0, "height {:.2} m", height(&ekf));
    }

    #[test]
    fn a_jump_is_refused_then_moves_the_bias_not_the_position() {
        // +40 m from 10 s on (a sensor fault, a door opened in a cabin).
        let alt = |t: f64| noise(t) + if t >= 10.0 { 40.0 } else { 0.0 };
        let (ekf, out) = run(alt, 30.0, 0.0);
        let rejected = out
            .iter()
            .filter(|o| matches!(o, BaroOutcome::Rejected { .. }))
            .count();
        // 10.0 … 14.9 s rejected, re-anchored at 15.0 s.
        assert_eq!(rejected, 50, "{out:?}");
        assert_eq!(out[150], BaroOutcome::BiasReset, "{:?}", &out[145..155]);
        assert!(matches!(out[160], BaroOutcome::Fused { .. }));
        assert!(height(&ekf).abs() < 2.0, "height {:.2}", height(&ekf));
        assert!((ekf.baro_bias().unwrap() - 290.0).abs() < 2.0);
    }
}
