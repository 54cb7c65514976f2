//! GNSS aiding: the fix type the filter consumes, its measurement covariance, and the simulated
//! receiver of PROTOCOL.md ("GNSS model").
//!
//! Simulation: 1-Hz fixes at whole seconds of the reference, reference position plus white Gaussian
//! noise with σ_N = σ_E = 3 m, σ_D = 5 m, independent per epoch. Draw `d` of path `P`, IMU `k` of a
//! dataset is seeded from the string `"{dataset}/{P}/{k}/{d}"`, e.g. `"ansfl-quadrotor/Horizontal/path_1/1/0"`.
//!
//! Generator (chosen so any tool, in any language, draws the same noise in ten lines):
//! * seed = FNV-1a 64-bit hash of the UTF-8 seed string (offset 0xcbf29ce484222325, prime 0x100000001b3);
//! * uniform stream = SplitMix64 from that seed (Steele et al. 2014): state += 0x9e3779b97f4a7c15,
//!   z = (state ^ state>>30)·0xbf58476d1ce4e5b9, z = (z ^ z>>27)·0x94d049bb133111eb, out = z ^ z>>31;
//!   a uniform u ∈ (0, 1) is ((out >> 11) + 0.5) / 2⁵³;
//! * normals by Box–Muller, both outputs used: n₁ = √(−2 ln u₁) cos 2πu₂, n₂ = √(−2 ln u₁) sin 2πu₂;
//! * per epoch, in order of time, the N, E, D noise are the next three normals of the stream.

use crate::dataset::FlightPath;
use crate::earth::Origin;
use crate::ekf::{Ekf, UpdateOutcome};
use crate::frames::{RefSample, Vec3};
use nalgebra::Matrix3;

/// One GNSS position fix in the local NED tangent plane of the flight's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssFix {
    /// Seconds, on the same clock as the IMU samples.
    pub t: f64,
    pub p_n: Vec3,
    /// 1-σ horizontal (per axis) and vertical accuracy, m.
    pub h_acc: f64,
    pub v_acc: f64,
}

impl GnssFix {
    /// Measurement covariance R from the receiver's reported accuracies.
    pub fn covariance(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vec3::new(
            self.h_acc.powi(2),
            self.h_acc.powi(2),
            self.v_acc.powi(2),
        ))
    }
}

/// What the GNSS aiding did with one fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GnssOutcome {
    Fused {
        nis: f64,
    },
    Rejected {
        nis: f64,
    },
    /// Fixes were rejected for longer than the reset time: the filter, not the receiver, is taken
    /// to be wrong, and its position is re-anchored on the fix.
    Reset,
    Invalid,
}

/// GNSS position aiding of the filter (one control per aiding source, as in PX4's EKF2):
/// gated fusion, and a reset when consistent fixes are rejected for too long.
#[derive(Debug, Clone)]
pub struct GnssAiding {
    gate: Option<f64>,
    reset_after_s: f64,
    /// Time of the first fix of the current run of rejections.
    rejecting_since: Option<f64>,
    /// Residual (fix − filter, NED m) of the last rejected fix.
    rejected_residual: Option<Vec3>,
}

impl GnssAiding {
    /// `gate`: χ² threshold (None: no gate). `reset_after_s`: how long rejections may last before
    /// the filter is re-anchored on the fixes.
    pub fn new(gate: Option<f64>, reset_after_s: f64) -> Self {
        Self {
            gate,
            reset_after_s,
            rejecting_since: None,
            rejected_residual: None,
        }
    }

    /// Fuse one fix (the filter must have been propagated to the fix time).
    ///
    /// During a run of rejections the filter's uncertainty grows, so a fix carrying the same
    /// offset as the rejected one (a GNSS jump, spoofing) would soon pass the gate and drag the
    /// filter. Such a fix — its residual within 3σ of the rejected fix's residual — is refused
    /// as well; a fix that agrees with the filter again (the jump is over) is tested as usual.
    /// An offset that persists for `reset_after_s` is taken to be the filter's error and
    /// re-anchored on (the trade-off between a drifted filter and a long spoof).
    pub fn update(&mut self, ekf: &mut Ekf, origin: &Origin, fix: &GnssFix) -> GnssOutcome {
        let z = origin.to_geodetic(&fix.p_n);
        let residual = ekf.position_residual(&z);
        let same_offset = self.rejected_residual.is_some_and(|r| {
            let d = residual - r;
            let s2 = 2.0 * fix.h_acc * fix.h_acc;
            d.x * d.x + d.y * d.y < 9.0 * s2
        });
        // A gate of 0 rejects any innovation and still reports its NIS.
        let gate = if same_offset { Some(0.0) } else { self.gate };
        match ekf.update_position(&z, &fix.covariance(), gate) {
            UpdateOutcome::Accepted { nis } => {
                self.rejecting_since = None;
                self.rejected_residual = None;
                GnssOutcome::Fused { nis }
            }
            UpdateOutcome::Rejected { nis } => {
                let since = *self.rejecting_since.get_or_insert(fix.t);
                self.rejected_residual = Some(residual);
                if fix.t - since >= self.reset_after_s {
                    // Re-anchor on the fix with its own accuracy; the velocity is widened to what
                    // a position error growing over the rejection time implies.
                    let dv = residual.norm() / self.reset_after_s.max(1.0);
                    ekf.reset_position(z, &Vec3::new(fix.h_acc, fix.h_acc, fix.v_acc), dv.max(1.0));
                    self.rejecting_since = None;
                    self.rejected_residual = None;
                    GnssOutcome::Reset
                } else {
                    GnssOutcome::Rejected { nis }
                }
            }
            UpdateOutcome::Invalid => GnssOutcome::Invalid,
        }
    }
}

/// PROTOCOL.md's receiver model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssModel {
    pub rate_hz: f64,
    pub sigma_h_m: f64,
    pub sigma_v_m: f64,
}

impl Default for GnssModel {
    fn default() -> Self {
        Self {
            rate_hz: 1.0,
            sigma_h_m: 3.0,
            sigma_v_m: 5.0,
        }
    }
}

/// FNV-1a 64-bit hash.
pub fn fnv1a64(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.as_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// SplitMix64 stream with Box–Muller normals (see the module documentation).
#[derive(Debug, Clone)]
pub struct NoiseStream {
    state: u64,
    spare: Option<f64>,
}

impl NoiseStream {
    pub fn from_seed_string(s: &str) -> Self {
        Self {
            state: fnv1a64(s),
            spare: None,
        }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in the open interval (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let u1 = self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// The seed string of PROTOCOL.md.
pub fn seed_string(dataset: &str, path: &str, imu: u32, draw: u32) -> String {
    format!("{dataset}/{path}/{imu}/{draw}")
}

/// Reference position at time t by linear interpolation (None outside the reference span).
pub fn interpolate_reference(reference: &[RefSample], t: f64) -> Option<Vec3> {
    let first = reference.first()?;
    let last = reference.last()?;
    if t < first.t - 1e-9 || t > last.t + 1e-9 {
        return None;
    }
    let i = reference.partition_point(|r| r.t <= t);
    if i == 0 {
        return Some(first.p_n);
    }
    if i >= reference.len() {
        return Some(last.p_n);
    }
    let (a, b) = (&reference[i - 1], &reference[i]);
    let w = if b.t > a.t {
        (t - a.t) / (b.t - a.t)
    } else {
        0.0
    };
    Some(a.p_n + (b.p_n - a.p_n) * w)
}

/// Simulated fixes for one path, IMU and draw: at every whole multiple of 1/rate inside
/// [t_start, t_end] (exclusive of t_start, where the filter is initialised from the reference).
pub fn simulate(
    model: &GnssModel,
    path: &FlightPath,
    imu: u32,
    draw: u32,
    t_start: f64,
    t_end: f64,
) -> Vec<GnssFix> {
    let mut rng = NoiseStream::from_seed_string(&seed_string(&path.dataset, &path.name, imu, draw));
    let period = 1.0 / model.rate_hz;
    let mut fixes = Vec::new();
    let Some(last) = path.reference.last() else {
        return fixes;
    };
    let t_end = t_end.min(last.t);
    let mut k = (t_start / period).floor() as i64 + 1;
    loop {
        let t = k as f64 * period;
        if t > t_end + 1e-9 {
            break;
        }
        k += 1;
        let Some(p) = interpolate_reference(&path.reference, t) else {
            continue;
        };
        let noise = Vec3::new(
            rng.normal() * model.sigma_h_m,
            rng.normal() * model.sigma_h_m,
            rng.normal() * model.sigma_v_m,
        );
        fixes.push(GnssFix {
            t,
            p_n: p + noise,
            h_acc: model.sigma_h_m,
            v_acc: model.sigma_v_m,
        });
    }
    fixes
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stationary filter with a vibrating airframe's process noise (its uncertainty grows
    /// fast between fixes), fed fixes at the truth except where `offset` says.
    fn stationary_run(offset: impl Fn(f64) -> f64, secs: u32) -> (Vec<GnssOutcome>, Ekf) {
        use crate::ekf::{InitialSigma, ProcessNoise};
        use crate::frames::{ImuSample, Quat};
        use crate::ins::NavState;
        let origin = Origin::protocol_default();
        let g = crate::earth::gravity(origin.geo.lat, 0.0);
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
                pos: Vec3::repeat(3.0),
                vel: Vec3::repeat(0.3),
                att: Vec3::repeat(0.05),
                accel_bias: Vec3::repeat(0.5),
                gyro_bias: Vec3::repeat(0.01),
            },
            ProcessNoise {
                accel: Vec3::repeat(0.5),
                gyro: Vec3::repeat(1e-3),
                accel_bias: Vec3::repeat(1e-3),
                gyro_bias: Vec3::repeat(1e-5),
            },
        );
        let mut aiding = GnssAiding::new(Some(16.27), 3.0);
        let mut out = Vec::new();
        for k in 1..=secs * 100 {
            let t = k as f64 / 100.0;
            let w = crate::earth::earth_rate_n(origin.geo.lat);
            ekf.propagate(&ImuSample {
                t,
                f_b: Vec3::new(0.0, 0.0, -g),
                w_b: w,
            })
            .unwrap();
            if k % 100 == 0 {
                let fix = GnssFix {
                    t,
                    p_n: Vec3::new(offset(t), 0.0, 0.0),
                    h_acc: 3.0,
                    v_acc: 5.0,
                };
                out.push(aiding.update(&mut ekf, &origin, &fix));
            }
        }
        (out, ekf)
    }

    #[test]
    fn a_short_gnss_jump_is_refused_even_as_the_uncertainty_grows() {
        // 25 m north at t = 20, 21, 22 s: three fixes, under the 3-s re-anchoring time.
        let jump = |t: f64| if (19.5..22.5).contains(&t) { 25.0 } else { 0.0 };
        let (out, ekf) = stationary_run(jump, 30);
        let during = &out[19..22];
        assert!(
            during
                .iter()
                .all(|o| matches!(o, GnssOutcome::Rejected { .. })),
            "{during:?}"
        );
        // The plain χ² gate would have let the later ones in: their NIS fell under 16.27.
        assert!(
            matches!(during[2], GnssOutcome::Rejected { nis } if nis < 16.27),
            "{during:?}"
        );
        assert!(
            matches!(out[22], GnssOutcome::Fused { .. }),
            "{:?}",
            out[22]
        );
        let p = crate::earth::local_delta_ned(&ekf.state().pos, &Origin::protocol_default().geo);
        assert!(p.norm() < 3.0, "the filter stayed at the truth: {p:?}");
    }

    #[test]
    fn a_persisting_offset_is_re_anchored_on() {
        let (out, ekf) = stationary_run(|t| if t > 19.5 { 30.0 } else { 0.0 }, 30);
        assert!(out[19..].contains(&GnssOutcome::Reset), "{:?}", &out[19..]);
        let p = crate::earth::local_delta_ned(&ekf.state().pos, &Origin::protocol_default().geo);
        assert!((p.x - 30.0).abs() < 3.0, "{p:?}");
    }

    #[test]
    fn fnv_and_splitmix_match_their_reference_values() {
        // FNV-1a 64 test vectors (Fowler/Noll/Vo reference): "" and "a".
        assert_eq!(fnv1a64(""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64("a"), 0xaf63dc4c8601ec8c);
        // SplitMix64 from seed 0: first outputs of the reference implementation.
        let mut s = NoiseStream {
            state: 0,
            spare: None,
        };
        assert_eq!(s.next_u64(), 0xe220a8397b1dcdaf);
        assert_eq!(s.next_u64(), 0x6e789e6aa1b965f4);
    }

    #[test]
    fn normals_have_unit_variance_and_are_reproducible() {
        let mut a = NoiseStream::from_seed_string("ansfl-quadrotor/Horizontal/path_1/1/0");
        let mut b = NoiseStream::from_seed_string("ansfl-quadrotor/Horizontal/path_1/1/0");
        let n = 200_000;
        let (mut s1, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let x = a.normal();
            assert_eq!(x, b.normal());
            s1 += x;
            s2 += x * x;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard errors: 1/√n = 0.0022 for the mean, √(2/n) = 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.015, "{var}");
        let mut c = NoiseStream::from_seed_string("ansfl-quadrotor/Horizontal/path_1/1/1");
        assert_ne!(
            c.normal(),
            NoiseStream::from_seed_string("ansfl-quadrotor/Horizontal/path_1/1/0").normal()
        );
    }

    #[test]
    fn interpolation() {
        let r = |t: f64, x: f64| RefSample {
            t,
            p_n: Vec3::new(x, 0.0, 0.0),
            att: None,
        };
        let refs = vec![r(0.0, 0.0), r(0.1, 1.0), r(0.2, 3.0)];
        assert!((interpolate_reference(&refs, 0.15).unwrap().x - 2.0).abs() < 1e-12);
        assert_eq!(interpolate_reference(&refs, 0.2).unwrap().x, 3.0);
        assert!(interpolate_reference(&refs, 0.3).is_none());
    }
}
