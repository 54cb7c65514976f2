//! Cleaning of raw IMU rows (time repairs, bad values) and linear resampling onto a uniform grid.
//!
//! The pipeline for one IMU file is: [`clean`] (repair the 32-bit µs wrap, drop repeated-time,
//! backward-time and bad-value rows, counting each in the [`LoadReport`]) → [`check_gaps`] (refuse
//! gaps that interpolation must not bridge) → [`resample`] (shift by the lag and interpolate onto
//! the grid `k / rate` of the reference clock).

use super::{DatasetError, LoadReport};
use crate::frames::{ImuSample, Vec3};
use std::path::Path;

/// 2^32 µs in seconds: the period of the Movella DOT's 32-bit microsecond counter (DATA.md pitfall 7).
pub const TIME_WRAP_S: f64 = 4294.967296;
/// Longest gap between consecutive kept rows that resampling may bridge, seconds. Longer gaps are
/// an error naming the file and time, never silently interpolated.
pub const MAX_GAP_S: f64 = 0.25;
/// Two times closer than this (1 µs, the DOT counter's resolution) count as equal.
const SAME_TIME_S: f64 = 1e-6;

/// Rows that survived cleaning, in time order (strictly increasing `t`).
#[derive(Debug, Clone, Default)]
pub(crate) struct Cleaned<const N: usize> {
    /// Time on the file's own clock, wraps repaired, seconds.
    pub t: Vec<f64>,
    pub v: Vec<[f64; N]>,
    /// 1-based data row (header not counted) of each kept sample.
    pub row: Vec<usize>,
}

/// Clean raw rows `(t, values)` given in file order.
///
/// * A row whose time is not finite, or whose values are not finite or fail `is_bad`, is dropped
///   (`bad_value_rows`).
/// * A backward jump of about −2^32 µs whose repaired step is in (0, 1] s is a counter wrap:
///   2^32 µs is added to that row and every later one (`time_wraps`).
/// * A row whose (repaired) time equals the last kept row's is dropped (`repeated_time_rows`);
///   one that goes back is dropped (`backward_time_rows`). Time checks come before value checks.
pub(crate) fn clean<const N: usize, I>(
    rows: I,
    is_bad: impl Fn(&[f64; N]) -> bool,
    report: &mut LoadReport,
) -> Cleaned<N>
where
    I: IntoIterator<Item = (f64, [f64; N])>,
{
    let mut out = Cleaned::<N>::default();
    let mut offset = 0.0;
    let mut last: Option<f64> = None;
    for (i, (t_raw, v)) in rows.into_iter().enumerate() {
        report.rows += 1;
        if !t_raw.is_finite() {
            report.bad_value_rows += 1;
            continue;
        }
        let mut t = t_raw + offset;
        if let Some(tl) = last {
            if t < tl - SAME_TIME_S {
                let tw = t + TIME_WRAP_S;
                let step = tw - tl;
                if step > SAME_TIME_S && step <= 1.0 {
                    offset += TIME_WRAP_S;
                    t = tw;
                    report.time_wraps += 1;
                }
            }
            if (t - tl).abs() <= SAME_TIME_S {
                report.repeated_time_rows += 1;
                continue;
            }
            if t < tl {
                report.backward_time_rows += 1;
                continue;
            }
        }
        if !v.iter().all(|x| x.is_finite()) || is_bad(&v) {
            report.bad_value_rows += 1;
            continue;
        }
        out.t.push(t);
        out.v.push(v);
        out.row.push(i + 1);
        last = Some(t);
    }
    out
}

/// Check that `c` has at least two rows and no gap longer than [`MAX_GAP_S`]; record the longest
/// gap in `report.max_gap_s`.
pub(crate) fn check_gaps<const N: usize>(
    file: &Path,
    c: &Cleaned<N>,
    report: &mut LoadReport,
) -> Result<(), DatasetError> {
    if c.t.len() < 2 {
        return Err(DatasetError::Format {
            file: file.to_path_buf(),
            msg: format!(
                "only {} usable row(s) of {} after cleaning",
                c.t.len(),
                report.rows
            ),
        });
    }
    let mut worst = (0.0, 0usize);
    for i in 1..c.t.len() {
        let g = c.t[i] - c.t[i - 1];
        if g > worst.0 {
            worst = (g, i);
        }
    }
    report.max_gap_s = worst.0;
    if worst.0 > MAX_GAP_S {
        let i = worst.1;
        return Err(DatasetError::Format {
            file: file.to_path_buf(),
            msg: format!(
                "gap of {:.3} s in the IMU time between t = {:.4} s (data row {}, 1-based) and \
                 t = {:.4} s (data row {}); gaps over {MAX_GAP_S} s are not interpolated",
                worst.0,
                c.t[i - 1],
                c.row[i - 1],
                c.t[i],
                c.row[i]
            ),
        });
    }
    Ok(())
}

/// Samples on a uniform grid.
#[derive(Debug, Clone, Default)]
pub(crate) struct Grid<const N: usize> {
    /// Grid times `k / rate`.
    pub t: Vec<f64>,
    pub v: Vec<[f64; N]>,
    /// Grid points that lie inside a gap (an interval between kept rows longer than 1.5 grid
    /// steps) and more than half a step from both of its ends: points made up by interpolation
    /// rather than merely re-timed. About one per missing sample.
    pub filled: usize,
}

impl<const N: usize> Grid<N> {
    /// The grid as IMU samples, for rows laid out `[f_x, f_y, f_z, ω_x, ω_y, ω_z, …]` (body FRD,
    /// SI: both loaders put the IMU's channels first; N ≥ 6).
    pub(crate) fn imu_samples(&self) -> Vec<ImuSample> {
        self.t
            .iter()
            .zip(&self.v)
            .map(|(&t, v)| ImuSample {
                t,
                f_b: Vec3::new(v[0], v[1], v[2]),
                w_b: Vec3::new(v[3], v[4], v[5]),
            })
            .collect()
    }
}

/// Resample `(t, v)` (strictly increasing `t`) onto the grid `k / rate` after moving every sample
/// to `t − shift`: the grid points inside `[t_0 − shift, t_n − shift]`, linear interpolation.
pub(crate) fn resample<const N: usize>(
    t: &[f64],
    v: &[[f64; N]],
    shift: f64,
    rate: f64,
) -> Grid<N> {
    let mut g = Grid::<N>::default();
    let n = t.len().min(v.len());
    if n == 0 || !(rate > 0.0) {
        return g;
    }
    let s = |i: usize| t[i] - shift;
    let (s0, s1) = (s(0), s(n - 1));
    let k0 = (s0 * rate - 1e-9).ceil() as i64;
    let k1 = (s1 * rate + 1e-9).floor() as i64;
    if k1 < k0 {
        return g;
    }
    let h = 1.0 / rate;
    let cap = (k1 - k0 + 1) as usize;
    g.t.reserve(cap);
    g.v.reserve(cap);
    let mut j = 0usize;
    for k in k0..=k1 {
        let tk = k as f64 / rate;
        let tq = tk.clamp(s0, s1);
        while j + 2 < n && s(j + 1) < tq {
            j += 1;
        }
        // Now s(j) <= tq <= s(j+1) (or n == 1).
        let val = if n == 1 {
            v[0]
        } else {
            let (a, b) = (s(j), s(j + 1));
            let w = if b > a {
                ((tq - a) / (b - a)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            if b - a > 1.5 * h && (tq - a) > 0.5 * h && (b - tq) > 0.5 * h {
                g.filled += 1;
            }
            let mut out = [0.0; N];
            for c in 0..N {
                out[c] = v[j][c] + w * (v[j + 1][c] - v[j][c]);
            }
            out
        };
        g.t.push(tk);
        g.v.push(val);
    }
    g
}

/// Unwrap an angle series in place (radians): consecutive differences are taken modulo 2π.
pub(crate) fn unwrap_in_place(a: &mut [f64]) {
    use std::f64::consts::TAU;
    for i in 1..a.len() {
        let d = a[i] - a[i - 1];
        let d = d - TAU * (d / TAU).round();
        a[i] = a[i - 1] + d;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(ts: &[f64]) -> Vec<(f64, [f64; 1])> {
        ts.iter().map(|&t| (t, [t * 10.0])).collect()
    }

    #[test]
    fn repeated_backward_bad_and_wrap_are_counted() {
        let mut r = LoadReport::default();
        let mut input = rows(&[0.0, 0.1, 0.1, 0.2, 0.15, 0.3]);
        input.push((0.4, [f64::NAN]));
        input.push((0.5 - TIME_WRAP_S, [5.0]));
        input.push((0.6 - TIME_WRAP_S, [6.0]));
        let c = clean(input, |v| v[0].abs() > 1e6, &mut r);
        assert_eq!(r.rows, 9);
        assert_eq!(r.repeated_time_rows, 1);
        assert_eq!(r.backward_time_rows, 1);
        assert_eq!(r.bad_value_rows, 1);
        assert_eq!(r.time_wraps, 1);
        let want = [0.0, 0.1, 0.2, 0.3, 0.5, 0.6];
        assert_eq!(c.t.len(), want.len());
        for (a, b) in c.t.iter().zip(want) {
            assert!((a - b).abs() < 1e-9, "{:?}", c.t);
        }
        assert_eq!(c.row, vec![1, 2, 4, 6, 8, 9]);
    }

    #[test]
    fn resample_interpolates_and_counts_filled() {
        // 120-Hz samples of a ramp with one sample missing (index 5), shifted by 0.004 s.
        let ts: Vec<f64> = (0..20)
            .filter(|&i| i != 5)
            .map(|i| i as f64 / 120.0)
            .collect();
        let vs: Vec<[f64; 1]> = ts.iter().map(|&t| [2.0 * t + 1.0]).collect();
        let g = resample(&ts, &vs, 0.004, 120.0);
        assert_eq!(g.filled, 1);
        for (t, v) in g.t.iter().zip(&g.v) {
            assert!((v[0] - (2.0 * (t + 0.004) + 1.0)).abs() < 1e-12);
            assert!(*t >= -0.004 - 1e-12 && *t <= 19.0 / 120.0 - 0.004 + 1e-12);
        }
        // The grid: k/120 for k = 0 ..= 18 (−0.004 rounds up to 0, 19/120 − 0.004 down to 18/120).
        assert_eq!(g.t.len(), 19);
        assert_eq!(g.t[0], 0.0);
    }

    #[test]
    fn gap_check_names_time_and_row() {
        let mut r = LoadReport::default();
        let c = clean(rows(&[0.0, 0.01, 0.5, 0.51]), |_| false, &mut r);
        let e = check_gaps(Path::new("x/IMU_9.csv"), &c, &mut r)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("x/IMU_9.csv") && e.contains("0.490 s") && e.contains("data row 3"),
            "{e}"
        );
    }

    #[test]
    fn unwrap_removes_jumps() {
        let mut a = vec![3.0, -3.0, -2.9, 3.1];
        unwrap_in_place(&mut a);
        assert!((a[1] - (2.0 * std::f64::consts::PI - 3.0)).abs() < 1e-12);
        assert!((a[2] - (2.0 * std::f64::consts::PI - 2.9)).abs() < 1e-12);
        assert!((a[3] - 3.1).abs() < 1e-12);
    }
}
