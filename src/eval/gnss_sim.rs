//! The simulated GNSS receiver of PROTOCOL.md ("GNSS model") and the S7 sensors ("The product's
//! outage (S7)"): the receiver's velocity and a barometer; shared by `mqnav eval` and the replay
//! harness.
//!
//! Simulation: 1-Hz fixes at whole seconds of the reference, reference position plus white Gaussian
//! noise with σ_N = σ_E = 3 m, σ_D = 5 m, independent per epoch. Draw `d` of path `P`, IMU `k` of a
//! dataset is seeded from the string `"{dataset}/{P}/{k}/{d}"`, e.g. `"ansfl-quadrotor/Horizontal/path_1/1/0"`.
//!
//! S7 adds, each from its own stream ([`Stream`]: the seed string with `/vel` or `/baro`
//! appended):
//! * the receiver's velocity at the fix epochs: the reference velocity by central differences of
//!   the reference positions one reference sample spacing either side (one-sided at the ends),
//!   plus white noise σ_vN = σ_vE = 0.10 m/s, σ_vD = 0.20 m/s: per epoch the next three normals;
//! * a barometer at 10 Hz (whole multiples of 0.1 s): reference height (up) + bias + white noise
//!   σ = 0.30 m. The first normal of the stream draws the initial bias, N(0, (2 m)²); then per
//!   epoch, in order of time, one normal for the bias's random-walk step since the previous epoch
//!   (0.01 m/√s; none at the first epoch) and one for the white noise.
//!
//! Generator (chosen so any tool, in any language, draws the same noise in ten lines):
//! * seed = FNV-1a 64-bit hash of the UTF-8 seed string (offset 0xcbf29ce484222325, prime 0x100000001b3);
//! * uniform stream = SplitMix64 from that seed (Steele et al. 2014): state += 0x9e3779b97f4a7c15,
//!   z = (state ^ state>>30)·0xbf58476d1ce4e5b9, z = (z ^ z>>27)·0x94d049bb133111eb, out = z ^ z>>31;
//!   a uniform u ∈ (0, 1) is ((out >> 11) + 0.5) / 2⁵³;
//! * normals by Box–Muller, both outputs used: n₁ = √(−2 ln u₁) cos 2πu₂, n₂ = √(−2 ln u₁) sin 2πu₂;
//! * per epoch, in order of time, the N, E, D noise are the next three normals of the stream.

use crate::dataset::{interpolate_reference, FlightPath};
use crate::frames::{RefSample, Vec3};
use crate::nav::aiding::baro::BaroSample;
use crate::nav::aiding::gnss::{GnssFix, GnssModel, GnssVelocity};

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

/// The independent noise streams of one path, IMU and draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// The fixes' position noise (S1, S5, S6, S7).
    Position,
    /// The receiver's velocity noise (S7).
    Velocity,
    /// The barometer's bias and noise (S7).
    Baro,
}

impl Stream {
    fn suffix(self) -> &'static str {
        match self {
            Stream::Position => "",
            Stream::Velocity => "/vel",
            Stream::Baro => "/baro",
        }
    }

    /// The seeded generator of this stream for a path, IMU and draw.
    pub fn of(self, path: &FlightPath, imu: u32, draw: u32) -> NoiseStream {
        NoiseStream::from_seed_string(&format!(
            "{}{}",
            seed_string(&path.dataset, &path.name, imu, draw),
            self.suffix()
        ))
    }
}

/// The times k/rate inside (t_start, t_end] (t_start is where the filter is initialised from
/// the reference, so nothing is measured there).
fn epochs(rate_hz: f64, t_start: f64, t_end: f64) -> impl Iterator<Item = f64> {
    let period = 1.0 / rate_hz;
    let first = (t_start / period).floor() as i64 + 1;
    (first..)
        .map(move |k| k as f64 * period)
        .take_while(move |t| *t <= t_end + 1e-9)
}

/// PROTOCOL.md's S7 sensors beyond the position fixes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldSensors {
    /// Receiver velocity noise, 1-σ, m/s.
    pub vel_sigma_ne: f64,
    pub vel_sigma_d: f64,
    pub baro_rate_hz: f64,
    /// Barometer white noise, initial bias and bias random walk: m, m, m/√s.
    pub baro_sigma_m: f64,
    pub baro_bias_sigma_m: f64,
    pub baro_bias_walk: f64,
}

impl FieldSensors {
    pub const PROTOCOL: Self = Self {
        vel_sigma_ne: 0.10,
        vel_sigma_d: 0.20,
        baro_rate_hz: 10.0,
        baro_sigma_m: 0.30,
        baro_bias_sigma_m: 2.0,
        baro_bias_walk: 0.01,
    };
}

/// Simulated position fixes (S1, S5, S6) for one path, IMU and draw: at every whole multiple of
/// 1/rate inside (t_start, t_end].
pub fn simulate(
    model: &GnssModel,
    path: &FlightPath,
    imu: u32,
    draw: u32,
    t_start: f64,
    t_end: f64,
) -> Vec<GnssFix> {
    simulate_receiver(model, None, path, imu, draw, t_start, t_end)
}

/// [`simulate`], with the receiver's velocity when `velocity` is given (S7); the positions are
/// the same either way.
pub fn simulate_receiver(
    model: &GnssModel,
    velocity: Option<&FieldSensors>,
    path: &FlightPath,
    imu: u32,
    draw: u32,
    t_start: f64,
    t_end: f64,
) -> Vec<GnssFix> {
    let mut rng = Stream::Position.of(path, imu, draw);
    let r = &path.reference;
    let Some(last) = r.last() else {
        return Vec::new();
    };
    let mut fixes: Vec<GnssFix> = epochs(model.rate_hz, t_start, t_end.min(last.t))
        .filter_map(|t| {
            let p = interpolate_reference(r, t)?;
            let noise = Vec3::new(
                rng.normal() * model.sigma_h_m,
                rng.normal() * model.sigma_h_m,
                rng.normal() * model.sigma_v_m,
            );
            Some(GnssFix {
                t,
                p_n: p + noise,
                h_acc: model.sigma_h_m,
                v_acc: model.sigma_v_m,
                vel: None,
            })
        })
        .collect();
    if let Some(f) = velocity {
        add_receiver_velocity(f, &mut fixes, Stream::Velocity.of(path, imu, draw), |t| {
            reference_velocity(r, t)
        });
    }
    fixes
}

/// The reference velocity at t by central differences of the reference positions one reference
/// sample spacing either side (one-sided at the ends); None outside the reference.
pub fn reference_velocity(r: &[RefSample], t: f64) -> Option<Vec3> {
    let (first, last) = (r.first()?.t, r.last()?.t);
    let h = r.get(1).map_or(0.1, |b| b.t - r[0].t).max(1e-3);
    let (ta, tb) = ((t - h).max(first), (t + h).min(last));
    if tb <= ta {
        return None;
    }
    Some((interpolate_reference(r, tb)? - interpolate_reference(r, ta)?) / (tb - ta))
}

/// The S7 receiver's velocity on existing fixes: `velocity(t)` (the truth) plus white noise, the
/// next three normals (N, E, D) of `rng` per fix in time order. The vertical part is drawn
/// (so the stream matches a receiver that reports it) though GPS_RAW_INT cannot carry it.
/// Shared by `eval` and the replay harness, whose joined soak flights have no [`FlightPath`].
pub fn add_receiver_velocity(
    f: &FieldSensors,
    fixes: &mut [GnssFix],
    mut rng: NoiseStream,
    velocity: impl Fn(f64) -> Option<Vec3>,
) {
    for x in fixes {
        let n = Vec3::new(
            rng.normal() * f.vel_sigma_ne,
            rng.normal() * f.vel_sigma_ne,
            rng.normal() * f.vel_sigma_d,
        );
        x.vel = velocity(x.t).map(|v| GnssVelocity {
            v_n: v + n,
            sigma_ne: f.vel_sigma_ne,
            sigma_d: Some(f.vel_sigma_d),
        });
    }
}

/// The S7 barometer for one path, IMU and draw: pressure altitude (the origin is at height 0, so
/// the ISA altitude of the reference height is that height) at every 1/rate inside
/// (t_start, t_end].
pub fn simulate_baro(
    f: &FieldSensors,
    path: &FlightPath,
    imu: u32,
    draw: u32,
    t_start: f64,
    t_end: f64,
) -> Vec<BaroSample> {
    let r = &path.reference;
    let t_end = t_end.min(r.last().map_or(t_start, |x| x.t));
    barometer(f, Stream::Baro.of(path, imu, draw), t_start, t_end, |t| {
        interpolate_reference(r, t).map(|p| -p.z)
    })
}

/// The S7 barometer from the truth's height (m, up) `height(t)`, at every 1/rate inside
/// (t_start, t_end] where it is known: height + bias + white noise. The first normal of `rng` is
/// the initial bias; then per epoch one normal for the bias's random-walk step since the previous
/// epoch (none at the first) and one for the white noise. Shared by `eval` and the replay harness.
pub fn barometer(
    f: &FieldSensors,
    mut rng: NoiseStream,
    t_start: f64,
    t_end: f64,
    height: impl Fn(f64) -> Option<f64>,
) -> Vec<BaroSample> {
    let mut bias = rng.normal() * f.baro_bias_sigma_m;
    let mut prev: Option<f64> = None;
    epochs(f.baro_rate_hz, t_start, t_end)
        .filter_map(|t| {
            let h = height(t)?;
            if let Some(tp) = prev {
                bias += rng.normal() * f.baro_bias_walk * (t - tp).sqrt();
            }
            prev = Some(t);
            Some(BaroSample {
                t,
                alt_m: h + bias + rng.normal() * f.baro_sigma_m,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// A straight climb at constant velocity (2, −1, −0.5) m/s NED for 600 s, 10-Hz reference.
    fn climb() -> (FlightPath, Vec3) {
        let v = Vec3::new(2.0, -1.0, -0.5);
        let reference = (0..=6000)
            .map(|i| {
                let t = i as f64 / 10.0;
                crate::frames::RefSample {
                    t,
                    p_n: v * t,
                    att: None,
                }
            })
            .collect();
        let path = FlightPath {
            dataset: "test".into(),
            platform: crate::dataset::Platform::Quadrotor,
            name: "climb".into(),
            session: None,
            trajectory: crate::dataset::Trajectory::StraightLine,
            reference,
            imus: Vec::new(),
            lag_s: 0.0,
        };
        (path, v)
    }

    fn mean_sd(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let m = v.iter().sum::<f64>() / n;
        (
            m,
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
        )
    }

    #[test]
    fn the_s7_receiver_reports_the_reference_velocity_with_protocol_noise() {
        let (path, v) = climb();
        let f = FieldSensors::PROTOCOL;
        let model = GnssModel::default();
        let plain = simulate(&model, &path, 1, 0, 0.0, 600.0);
        let with = simulate_receiver(&model, Some(&f), &path, 1, 0, 0.0, 600.0);
        // The positions are the S1–S6 ones, draw for draw; S1–S6 fixes carry no velocity.
        assert_eq!(plain.len(), 600);
        assert!(plain
            .iter()
            .zip(&with)
            .all(|(a, b)| a.p_n == b.p_n && a.t == b.t));
        assert!(plain.iter().all(|x| x.vel.is_none()));
        let e: Vec<Vec3> = with.iter().map(|x| x.vel.unwrap().v_n - v).collect();
        // 600 epochs: sd of a mean 0.1/√600 = 0.004 m/s, of an sd about 3 %.
        for (axis, sigma) in [(0, 0.10), (1, 0.10), (2, 0.20)] {
            let (m, sd) = mean_sd(&e.iter().map(|x| x[axis]).collect::<Vec<_>>());
            assert!(
                m.abs() < 4.0 * sigma / 600f64.sqrt(),
                "axis {axis}: mean {m}"
            );
            assert!((sd / sigma - 1.0).abs() < 0.12, "axis {axis}: sd {sd}");
        }
        let g = with[0].vel.unwrap();
        assert_eq!((g.sigma_ne, g.sigma_d), (0.10, Some(0.20)));
        // Its own stream: the velocity noise is not the position noise.
        let pos_noise = with[0].p_n - v * with[0].t;
        assert!((pos_noise.x / 3.0 - e[0].x / 0.10).abs() > 1e-6);
    }

    #[test]
    fn the_s7_barometer_is_the_height_plus_a_drifting_bias_and_white_noise() {
        let (path, v) = climb();
        let f = FieldSensors::PROTOCOL;
        let draws: Vec<Vec<BaroSample>> = (0..200)
            .map(|d| simulate_baro(&f, &path, 1, d, 0.0, 600.0))
            .collect();
        assert_eq!(draws[0].len(), 6000);
        assert!((draws[0][0].t - 0.1).abs() < 1e-9 && (draws[0][5999].t - 600.0).abs() < 1e-9);
        let err = |s: &BaroSample| s.alt_m - (-v.z * s.t);
        // Initial bias over draws: N(0, 2²) (200 draws: sd known to about 5 %).
        let (m0, sd0) = mean_sd(&draws.iter().map(|d| err(&d[0])).collect::<Vec<_>>());
        assert!(
            m0.abs() < 0.6 && (sd0 / 2.0 - 1.0).abs() < 0.2,
            "{m0} {sd0}"
        );
        // Within a draw, the change over 600 s is the random walk, 0.01·√600 = 0.245 m, plus
        // two white noises: sd √(0.245² + 2·0.3²) = 0.49 m.
        let drift: Vec<f64> = draws.iter().map(|d| err(&d[5999]) - err(&d[0])).collect();
        let (_, sdd) = mean_sd(&drift);
        let want = (0.01f64.powi(2) * 600.0 + 2.0 * 0.09).sqrt();
        assert!((sdd / want - 1.0).abs() < 0.2, "{sdd} vs {want}");
        // Successive samples 0.1 s apart differ by the white noise: sd 0.3·√2.
        let d = &draws[0];
        let steps: Vec<f64> = d.windows(2).map(|w| err(&w[1]) - err(&w[0])).collect();
        let (_, sds) = mean_sd(&steps);
        assert!((sds / (0.3 * 2f64.sqrt()) - 1.0).abs() < 0.05, "{sds}");
    }
}
