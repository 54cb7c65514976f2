//! The simulated GNSS receiver of PROTOCOL.md ("GNSS model"), shared by `mqnav eval` and the
//! replay harness.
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

use crate::dataset::{interpolate_reference, FlightPath};
use crate::frames::Vec3;
use crate::nav::aiding::gnss::{GnssFix, GnssModel};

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
            vel: None,
        });
    }
    fixes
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
}
