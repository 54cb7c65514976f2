//! Estimation of the IMU-vs-reference lag L (reference time = IMU time − L; DATA.md pitfall 9).
//!
//! Both estimators search L over [−[`LAG_MAX_S`], +[`LAG_MAX_S`]] in steps of [`LAG_STEP_S`],
//! evaluating a fit score on one fixed set of reference rows (those whose time + L lies inside the
//! IMU span for every candidate L, so that scores of different L are comparable), keep the best,
//! and refine it below the step by a parabola through the best score and its two neighbours.
//! They return `None`, never panic, when the input is unusable (too short an overlap, unsorted
//! times, mismatched lengths, constant signals).

use super::resample::resample;

/// Half-width of the lag search, seconds.
pub const LAG_MAX_S: f64 = 3.0;
/// Step of the lag search, seconds.
pub const LAG_STEP_S: f64 = 0.01;
/// Fewest reference rows a score is computed on.
const MIN_ROWS: usize = 10;
/// Cut-off of the low-pass applied to the IMU's z rate before correlating it with the course rate.
const COURSE_LP_HZ: f64 = 1.0;
/// Reference rows slower than this (m/s) have no usable course and are left out of the correlation.
const MIN_SPEED_MPS: f64 = 0.2;

/// Lag from attitude: regress the reference roll and pitch on the IMU's roll and pitch sampled at
/// reference time + L (one linear fit with intercept and slope per angle), and keep the L whose
/// joint R² = 1 − (SS_res,roll + SS_res,pitch) / (SS_tot,roll + SS_tot,pitch) is largest.
///
/// * `ref_t`, `ref_roll`, `ref_pitch`: reference time (s) and attitude (any angle unit).
/// * `imu_t`, `imu_roll`, `imu_pitch`: IMU time (s, its own clock, strictly increasing) and the
///   IMU's own roll and pitch in the reference's sign convention (for the DOT: Euler_X and
///   −Euler_Y). The IMU is interpolated linearly.
///
/// Returns `(L, R²)`, L in seconds refined below the search step, R² at the best search step.
/// The fit uses the reference rows inside the IMU span for every candidate L (i.e. at least 3 s
/// from either end); a recording too short to leave 20 such rows uses, for each L, the rows it
/// can (at least 10).
pub fn lag_from_attitude(
    ref_t: &[f64],
    ref_roll: &[f64],
    ref_pitch: &[f64],
    imu_t: &[f64],
    imu_roll: &[f64],
    imu_pitch: &[f64],
) -> Option<(f64, f64)> {
    if ref_roll.len() != ref_t.len() || ref_pitch.len() != ref_t.len() {
        return None;
    }
    let imu = Uniform::new(imu_t, &[imu_roll, imu_pitch])?;
    let rows: Vec<usize> = (0..ref_t.len())
        .filter(|&i| ref_t[i].is_finite() && ref_roll[i].is_finite() && ref_pitch[i].is_finite())
        .collect();
    search(
        ref_t,
        &rows,
        &imu,
        |pairs: &mut dyn Iterator<Item = (usize, [f64; 2])>| {
            let mut sr = Fit::default();
            let mut sp = Fit::default();
            for (i, x) in pairs {
                sr.add(x[0], ref_roll[i]);
                sp.add(x[1], ref_pitch[i]);
            }
            let tot = sr.ss_tot() + sp.ss_tot();
            // A constant IMU angle has no slope to fit: no score rather than R² = 0 everywhere.
            if sr.n < MIN_ROWS as f64 || !(tot > 0.0) || !(sr.cxx() > 0.0) || !(sp.cxx() > 0.0) {
                return f64::NAN;
            }
            1.0 - (sr.ss_res() + sp.ss_res()) / tot
        },
    )
}

/// Lag from the course rate (ground vehicles): correlate the IMU's z rate, low-passed at 1 Hz
/// (zero-phase), sampled at reference time + L, with the reference course rate
/// −d/dt atan2(v_N, v_E) = d/dt atan2(v_E, v_N) (clockwise positive, as FRD w_z is on right turns;
/// velocities by central differences of the positions), and keep the L with the largest Pearson
/// correlation. Reference rows slower than 0.2 m/s are left out.
///
/// * `ref_t`, `ref_north`, `ref_east`: reference time (s) and position (m).
/// * `imu_t`, `imu_wz`: IMU time (s, its own clock, strictly increasing) and z rate (FRD, any unit).
///
/// Returns `(L, r)`: L in seconds refined below the search step, r the correlation at the best
/// step (positive when the signs agree).
pub fn lag_from_course_rate(
    ref_t: &[f64],
    ref_north: &[f64],
    ref_east: &[f64],
    imu_t: &[f64],
    imu_wz: &[f64],
) -> Option<(f64, f64)> {
    let n = ref_t.len();
    if ref_north.len() != n || ref_east.len() != n || n < 3 {
        return None;
    }
    let mut imu = Uniform::new(imu_t, &[imu_wz])?;
    imu.low_pass(0, COURSE_LP_HZ);
    let imu = imu;

    // Course (clockwise from north, unwrapped) and its rate, by central differences.
    let mut course = vec![f64::NAN; n];
    let mut speed = vec![0.0; n];
    for i in 1..n - 1 {
        let dt = ref_t[i + 1] - ref_t[i - 1];
        if !(dt > 0.0) {
            return None;
        }
        let vn = (ref_north[i + 1] - ref_north[i - 1]) / dt;
        let ve = (ref_east[i + 1] - ref_east[i - 1]) / dt;
        speed[i] = vn.hypot(ve);
        course[i] = ve.atan2(vn);
    }
    let mut prev: Option<f64> = None;
    for c in course.iter_mut() {
        if !c.is_finite() {
            continue;
        }
        if let Some(p) = prev {
            let d = *c - p;
            *c = p + d - std::f64::consts::TAU * (d / std::f64::consts::TAU).round();
        }
        prev = Some(*c);
    }
    let mut rate = vec![f64::NAN; n];
    for i in 2..n.saturating_sub(2) {
        let usable = speed[i - 1] >= MIN_SPEED_MPS
            && speed[i] >= MIN_SPEED_MPS
            && speed[i + 1] >= MIN_SPEED_MPS;
        if usable {
            rate[i] = (course[i + 1] - course[i - 1]) / (ref_t[i + 1] - ref_t[i - 1]);
        }
    }
    let rows: Vec<usize> = (0..n)
        .filter(|&i| rate[i].is_finite() && ref_t[i].is_finite())
        .collect();
    search(
        ref_t,
        &rows,
        &imu,
        |pairs: &mut dyn Iterator<Item = (usize, [f64; 1])>| {
            let mut f = Fit::default();
            for (i, x) in pairs {
                f.add(x[0], rate[i]);
            }
            if f.n < MIN_ROWS as f64 {
                return f64::NAN;
            }
            f.corr()
        },
    )
}

/// Running sums for a simple linear regression y = a + b·x.
#[derive(Default)]
struct Fit {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    syy: f64,
    sxy: f64,
}

impl Fit {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.sx += x;
        self.sy += y;
        self.sxx += x * x;
        self.syy += y * y;
        self.sxy += x * y;
    }
    fn cxx(&self) -> f64 {
        (self.sxx - self.sx * self.sx / self.n).max(0.0)
    }
    fn cxy(&self) -> f64 {
        self.sxy - self.sx * self.sy / self.n
    }
    fn ss_tot(&self) -> f64 {
        if self.n == 0.0 {
            return 0.0;
        }
        (self.syy - self.sy * self.sy / self.n).max(0.0)
    }
    fn ss_res(&self) -> f64 {
        let cxx = self.cxx();
        let tot = self.ss_tot();
        if cxx > 0.0 {
            (tot - self.cxy() * self.cxy() / cxx).max(0.0)
        } else {
            tot
        }
    }
    fn corr(&self) -> f64 {
        let d = (self.cxx() * self.ss_tot()).sqrt();
        if d > 0.0 {
            self.cxy() / d
        } else {
            f64::NAN
        }
    }
}

/// An IMU series resampled onto a uniform grid of its own clock, for O(1) interpolation.
struct Uniform<const N: usize> {
    t0: f64,
    rate: f64,
    v: Vec<[f64; N]>,
}

impl<const N: usize> Uniform<N> {
    fn new(t: &[f64], ch: &[&[f64]; N]) -> Option<Self> {
        let n = t.len();
        if n < 2 || ch.iter().any(|c| c.len() != n) {
            return None;
        }
        if !t.iter().all(|x| x.is_finite()) || t.windows(2).any(|w| !(w[1] > w[0])) {
            return None;
        }
        let mut steps: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
        steps.sort_by(f64::total_cmp);
        let step = steps[steps.len() / 2];
        if !(step > 0.0) {
            return None;
        }
        // Bound the grid (irregular input with a tiny median step): about one point per sample.
        let span = t[n - 1] - t[0];
        let rate = if span / step > 4.0 * n as f64 {
            (n - 1) as f64 / span
        } else {
            1.0 / step
        };
        let v: Vec<[f64; N]> = (0..n)
            .map(|i| {
                let mut r = [0.0; N];
                for c in 0..N {
                    r[c] = ch[c][i];
                }
                r
            })
            .collect();
        if v.iter().any(|r| r.iter().any(|x| !x.is_finite())) {
            return None;
        }
        let g = resample(t, &v, 0.0, rate);
        let t0 = *g.t.first()?;
        Some(Self { t0, rate, v: g.v })
    }

    fn span(&self) -> (f64, f64) {
        (
            self.t0,
            self.t0 + (self.v.len().saturating_sub(1)) as f64 / self.rate,
        )
    }

    /// Linear interpolation at `t`; None outside the span.
    fn at(&self, t: f64) -> Option<[f64; N]> {
        let x = (t - self.t0) * self.rate;
        let last = self.v.len().checked_sub(1)?;
        if !(x >= -1e-9) || x > last as f64 + 1e-9 {
            return None;
        }
        let x = x.clamp(0.0, last as f64);
        let i = (x.floor() as usize).min(last.saturating_sub(1));
        let w = x - i as f64;
        if last == 0 {
            return Some(self.v[0]);
        }
        let (a, b) = (&self.v[i], &self.v[i + 1]);
        let mut r = [0.0; N];
        for c in 0..N {
            r[c] = a[c] + w * (b[c] - a[c]);
        }
        Some(r)
    }

    /// Zero-phase (forward-backward) 2nd-order Butterworth low-pass of channel `c`.
    fn low_pass(&mut self, c: usize, fc: f64) {
        let mut x: Vec<f64> = self.v.iter().map(|r| r[c]).collect();
        butter2_filtfilt(&mut x, fc, self.rate);
        for (r, y) in self.v.iter_mut().zip(x) {
            r[c] = y;
        }
    }
}

/// Zero-phase low-pass: a 2nd-order Butterworth biquad (bilinear transform) run forward then
/// backward, each pass started in the steady state of its first input (no start-up transient).
fn butter2_filtfilt(x: &mut [f64], fc: f64, fs: f64) {
    if x.is_empty() || !(fc > 0.0) || !(fs > 2.0 * fc) {
        return;
    }
    let k = (std::f64::consts::PI * fc / fs).tan();
    let s2 = std::f64::consts::SQRT_2;
    let norm = 1.0 / (1.0 + s2 * k + k * k);
    let b0 = k * k * norm;
    let (b1, b2) = (2.0 * b0, b0);
    let a1 = 2.0 * (k * k - 1.0) * norm;
    let a2 = (1.0 - s2 * k + k * k) * norm;
    let pass = |x: &mut dyn Iterator<Item = &mut f64>| {
        let mut started = false;
        let (mut z1, mut z2) = (0.0, 0.0);
        for xi in x {
            let u = *xi;
            if !started {
                z1 = u * (1.0 - b0);
                z2 = u * (b2 - a2);
                started = true;
            }
            let y = b0 * u + z1;
            z1 = b1 * u - a1 * y + z2;
            z2 = b2 * u - a2 * y;
            *xi = y;
        }
    };
    pass(&mut x.iter_mut());
    pass(&mut x.iter_mut().rev());
}

/// Evaluate `score` for every candidate lag on a fixed set of reference rows and return the best
/// `(L, score)`, L refined by a parabola through the best score and its neighbours.
fn search<const N: usize>(
    ref_t: &[f64],
    rows: &[usize],
    imu: &Uniform<N>,
    score: impl Fn(&mut dyn Iterator<Item = (usize, [f64; N])>) -> f64,
) -> Option<(f64, f64)> {
    let steps = (LAG_MAX_S / LAG_STEP_S).round() as i64;
    let lags: Vec<f64> = (-steps..=steps).map(|i| i as f64 * LAG_STEP_S).collect();
    let (a, b) = imu.span();
    // Rows usable at every lag; if too few (short recordings), each lag uses the rows it can.
    let fixed: Vec<usize> = rows
        .iter()
        .copied()
        .filter(|&i| ref_t[i] - LAG_MAX_S >= a - 1e-9 && ref_t[i] + LAG_MAX_S <= b + 1e-9)
        .collect();
    let use_fixed = fixed.len() >= 2 * MIN_ROWS;
    let set: &[usize] = if use_fixed { &fixed } else { rows };
    let scores: Vec<f64> = lags
        .iter()
        .map(|&l| {
            let mut it = set
                .iter()
                .filter_map(|&i| imu.at(ref_t[i] + l).map(|x| (i, x)));
            score(&mut it)
        })
        .collect();
    let best = (0..scores.len())
        .filter(|&i| scores[i].is_finite())
        .max_by(|&i, &j| scores[i].total_cmp(&scores[j]))?;
    let mut lag = lags[best];
    if best > 0 && best + 1 < scores.len() {
        let (sm, s0, sp) = (scores[best - 1], scores[best], scores[best + 1]);
        let den = sm - 2.0 * s0 + sp;
        if sm.is_finite() && sp.is_finite() && den < 0.0 {
            let d = (0.5 * (sm - sp) / den).clamp(-0.5, 0.5);
            lag += d * LAG_STEP_S;
        }
    }
    Some((lag, scores[best]))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth, non-periodic test signal.
    fn sig(t: f64, k: f64) -> f64 {
        10.0 * (0.7 * t + k).sin() + 4.0 * (1.9 * t + 2.0 * k).sin() + 2.0 * (3.3 * t - k).cos()
    }

    #[test]
    fn attitude_lag_is_recovered() {
        // Off-grid lags: the parabola must refine below the 0.01-s search step.
        for &lag in &[0.37, 0.3737, -0.6149, 0.0, 1.2345] {
            // Reference at 10 Hz, 30 s; IMU at 120 Hz (step 0.008333 s as the DOT's), late by lag,
            // with a scale, an offset and a little noise-like ripple.
            let ref_t: Vec<f64> = (0..300).map(|i| i as f64 * 0.1).collect();
            let rr: Vec<f64> = ref_t.iter().map(|&t| sig(t, 0.0)).collect();
            let rp: Vec<f64> = ref_t.iter().map(|&t| sig(t, 1.0)).collect();
            let imu_t: Vec<f64> = (0..3600).map(|i| i as f64 * 0.008333).collect();
            let ir: Vec<f64> = imu_t
                .iter()
                .map(|&t| 1.02 * sig(t - lag, 0.0) + 0.5 + 0.05 * (37.0 * t).sin())
                .collect();
            let ip: Vec<f64> = imu_t
                .iter()
                .map(|&t| 0.97 * sig(t - lag, 1.0) - 1.0)
                .collect();
            let (l, r2) = lag_from_attitude(&ref_t, &rr, &rp, &imu_t, &ir, &ip).unwrap();
            assert!((l - lag).abs() < 0.003, "lag {lag}: found {l}");
            assert!(r2 > 0.99, "{r2}");
        }
    }

    #[test]
    fn course_rate_lag_is_recovered_with_positive_correlation() {
        let lag = -0.18;
        // A car slithering east at ~1 m/s: course χ(t) clockwise from north, w_z = dχ/dt.
        let chi = |t: f64| 1.2 + 0.6 * (0.9 * t).sin() + 0.3 * (0.35 * t).sin();
        let chid = |t: f64| 0.54 * (0.9 * t).cos() + 0.105 * (0.35 * t).cos();
        let dt = 0.001;
        let (mut n, mut e) = (0.0, 0.0);
        let mut ref_t = vec![];
        let (mut rn, mut re) = (vec![], vec![]);
        for i in 0..=60_000 {
            let t = i as f64 * dt;
            if i % 100 == 0 {
                ref_t.push(t);
                rn.push(n);
                re.push(e);
            }
            n += chi(t).cos() * dt;
            e += chi(t).sin() * dt;
        }
        let imu_t: Vec<f64> = (0..(60 * 120)).map(|j| j as f64 / 120.0).collect();
        let wz: Vec<f64> = imu_t
            .iter()
            .map(|&t| chid(t - lag) + 0.2 * (50.0 * t).sin())
            .collect();
        let (l, r) = lag_from_course_rate(&ref_t, &rn, &re, &imu_t, &wz).unwrap();
        assert!((l - lag).abs() < 0.01, "found {l}");
        assert!(r > 0.95, "{r}");
        // Negated w_z (the wrong sign convention) must not produce the true lag.
        let neg: Vec<f64> = wz.iter().map(|x| -x).collect();
        let (ln, _) = lag_from_course_rate(&ref_t, &rn, &re, &imu_t, &neg).unwrap();
        assert!((ln - lag).abs() > 0.1, "{ln}");
    }

    #[test]
    fn unusable_input_gives_none() {
        let t = [0.0, 0.1, 0.2];
        assert!(lag_from_attitude(&t, &[1.0; 3], &[1.0; 3], &t, &[1.0; 3], &[1.0; 3]).is_none());
        assert!(lag_from_attitude(&t, &[1.0; 2], &[1.0; 3], &t, &[1.0; 3], &[1.0; 3]).is_none());
        let back = [0.0, 0.2, 0.1];
        assert!(
            lag_from_attitude(&t, &[1.0, 2.0, 3.0], &[1.0; 3], &back, &[1.0; 3], &[1.0; 3])
                .is_none()
        );
        assert!(lag_from_course_rate(&[], &[], &[], &[], &[]).is_none());
    }

    #[test]
    fn low_pass_keeps_dc_and_removes_fast_ripple() {
        let mut x: Vec<f64> = (0..1200).map(|i| 2.0 + (i as f64 * 0.5).sin()).collect();
        butter2_filtfilt(&mut x, 1.0, 120.0);
        for v in &x[100..1100] {
            assert!((v - 2.0).abs() < 0.01, "{v}");
        }
    }
}
