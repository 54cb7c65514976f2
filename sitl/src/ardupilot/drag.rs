//! The rotor-drag coefficient of the simulated copter, fitted on a flight's own truth: SITL's
//! multicopter pushes its thrust along body z, so the horizontal body specific force is its drag
//! alone ([`mqnav::nav::aiding::drag`]: f_xy ≈ −k·v_xy). SIMSTATE gives the noise-free specific
//! force and attitude; the velocity is the central difference of its positions. The same least
//! squares as `examples/fit_drag.rs` (one intercept per axis) on 0.1-s means, the constraint's
//! update interval at its 10 Hz, so the residual is what one update sees.

use super::record::Truth;
use mqnav::earth::{Geodetic, Origin};
use mqnav::frames::{Euler, Vec3};
use serde::Serialize;

/// The fits: f_xy = −k·v_xy + c (k: the slope), f_xy = −k₀·v_xy (k₀: the ratio at the speeds
/// flown, what the constraint needs where the drag is not linear: it reads v = −f/k), and
/// f = −a·v − b·v|v| for how far the drag is from linear.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DragFit {
    pub k_per_s: f64,
    /// k₀ (no intercept: the truth's specific force has no bias), and the residual 1-σ of
    /// f + k₀·v, m/s².
    pub k0_per_s: f64,
    pub k0_residual_m_s2: f64,
    /// Residual 1-σ of the 0.1-s means, m/s².
    pub residual_m_s2: f64,
    pub r2: f64,
    /// RMS of the body velocity's horizontal axes, m/s.
    pub sigma_v_m_s: f64,
    /// The linear and quadratic coefficients (1/s, 1/m) of the fit without intercept.
    pub linear_per_s: f64,
    pub quadratic_per_m: f64,
    pub intervals: usize,
}

/// 0.1-s points between `from` and `to`: (body velocity xy, mean specific force xy).
fn points(truth: &[Truth], from: f64, to: f64) -> Vec<([f64; 2], [f64; 2])> {
    let Some(o) = truth
        .first()
        .map(|t| Origin::new(Geodetic::from_degrees(t.lat_deg, t.lon_deg, 0.0)))
    else {
        return Vec::new();
    };
    let p: Vec<Vec3> = truth
        .iter()
        .map(|t| o.to_ned(&Geodetic::from_degrees(t.lat_deg, t.lon_deg, 0.0)))
        .collect();
    let mut out = Vec::new();
    let mut i = 5;
    while i + 5 < truth.len() {
        let (a, b) = (i - 5, i + 5);
        let dt = truth[b].t - truth[a].t;
        // SIMSTATE at 50 Hz: 10 periods apart; a gap in the stream is skipped.
        if truth[i].t >= from && truth[i].t <= to && (0.15..0.3).contains(&dt) {
            let mut v_n = (p[b] - p[a]) / dt;
            // Level flight: SIMSTATE has no altitude; the box is flown at a constant one.
            v_n.z = 0.0;
            let r = truth[i].rpy;
            let e = Euler {
                roll: r[0] as f64,
                pitch: r[1] as f64,
                yaw: r[2] as f64,
            };
            let v_b = e.to_quat().inverse() * v_n;
            let mut f = [0.0; 2];
            for s in &truth[i - 2..=i + 2] {
                f[0] += s.f_b[0] as f64 / 5.0;
                f[1] += s.f_b[1] as f64 / 5.0;
            }
            out.push(([v_b.x, v_b.y], f));
        }
        i += 5;
    }
    out
}

/// Fit k on the truth between `from` and `to` (flight clock, s); None with under 50 intervals.
pub fn fit(truth: &[Truth], from: f64, to: f64) -> Option<DragFit> {
    let pts = points(truth, from, to);
    let n = pts.len();
    if n < 50 {
        return None;
    }
    let (mut svf, mut svv, mut sff) = (0.0, 0.0, 0.0);
    let (mut rvf, mut rvv, mut rff) = (0.0, 0.0, 0.0);
    // Normal equations of f = −a v − b v|v| (no intercept), both axes pooled.
    let (mut s11, mut s12, mut s22, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for axis in 0..2 {
        let mv = pts.iter().map(|q| q.0[axis]).sum::<f64>() / n as f64;
        let mf = pts.iter().map(|q| q.1[axis]).sum::<f64>() / n as f64;
        for (v, f) in &pts {
            let (dv, df) = (v[axis] - mv, f[axis] - mf);
            svf += dv * df;
            svv += dv * dv;
            sff += df * df;
            rvf += v[axis] * f[axis];
            rvv += v[axis] * v[axis];
            rff += f[axis] * f[axis];
            let (x1, x2) = (-v[axis], -v[axis] * v[axis].abs());
            s11 += x1 * x1;
            s12 += x1 * x2;
            s22 += x2 * x2;
            r1 += x1 * f[axis];
            r2 += x2 * f[axis];
        }
    }
    let k = -svf / svv;
    let res = (sff - svf * svf / svv) / (2 * n) as f64;
    let det = s11 * s22 - s12 * s12;
    let k0 = -rvf / rvv;
    Some(DragFit {
        k_per_s: k,
        k0_per_s: k0,
        k0_residual_m_s2: ((rff - rvf * rvf / rvv) / (2 * n) as f64).max(0.0).sqrt(),
        residual_m_s2: res.sqrt(),
        r2: 1.0 - res * (2 * n) as f64 / sff,
        sigma_v_m_s: (svv / (2 * n) as f64).sqrt(),
        linear_per_s: (s22 * r1 - s12 * r2) / det,
        quadratic_per_m: (s11 * r2 - s12 * r1) / det,
        intervals: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A copter flying a circle at 5 m/s with its nose held 30° east of north, with drag
    /// f = −0.3 v − 0.02 v|v| per body axis: the fit recovers both coefficients. Each body axis
    /// sees v = 5 cos θ, symmetric about 0: the slope is the ratio, 0.3 + 0.02·E|v|³/E v² =
    /// 0.385. (In SITL's box the nose follows the track: the slope is the drag's derivative at
    /// cruise, 0.57, the ratio 0.45.)
    #[test]
    fn the_fit_recovers_the_simulated_drag() {
        let o = Origin::new(Geodetic::from_degrees(32.8, 35.0, 0.0));
        let (radius, speed) = (40.0, 5.0);
        let w = speed / radius;
        let mut truth = Vec::new();
        for k in 0..5000 {
            let t = k as f64 * 0.02;
            let (s, c) = (w * t).sin_cos();
            let p = Vec3::new(radius * s, radius * (1.0 - c), 0.0);
            let v_n = Vec3::new(speed * c, speed * s, 0.0);
            let yaw = 30f64.to_radians();
            let e = Euler {
                roll: 0.0,
                pitch: 0.0,
                yaw,
            };
            let v_b = e.to_quat().inverse() * v_n;
            let drag = |v: f64| -0.3 * v - 0.02 * v * v.abs();
            let g = o.to_geodetic(&p);
            truth.push(Truth {
                t,
                lat_deg: g.lat.to_degrees(),
                lon_deg: g.lon.to_degrees(),
                rpy: [0.0, 0.0, mqnav::frames::wrap_pi(yaw) as f32],
                f_b: [drag(v_b.x) as f32, drag(v_b.y) as f32, -9.8],
            });
        }
        let f = fit(&truth, 1.0, 99.0).expect("a fit");
        assert!((f.linear_per_s - 0.3).abs() < 0.01, "{f:?}");
        assert!((f.quadratic_per_m - 0.02).abs() < 0.002, "{f:?}");
        let ratio = 0.3 + 0.02 * 5.0 * (4.0 / (3.0 * std::f64::consts::PI)) / 0.5;
        assert!((f.k0_per_s - ratio).abs() < 0.005, "{f:?}");
        assert!((f.k_per_s - ratio).abs() < 0.005, "{f:?}");
        assert!(f.r2 > 0.95, "{f:?}");
    }
}
