//! The IMU-to-receiver time shift of the smoothed labels (issue 12), in whole samples: the shift
//! under which the GNSS-aided filter explains the receiver's velocity best. One search for both
//! labellers: the dataset's (`eval::labels`, the simulated S7 receiver) and the tlog's
//! (`mavlink::flight_log`, the vehicle's own receiver, whose clock need not be the IMU's either).
//!
//! The score is the mean normalised innovation squared of the receiver's velocities over the
//! first [`SHIFT_SPAN_S`] of a flight (the position's 3 m and the barometer's noise hide a 0.1-s
//! shift; their NIS, pooled in, picked shifts of +0.2 to +0.3 s on Horizontal/path_5 where the
//! labels want −0.05 s). It uses nothing but the filter's own innovations (no reference).

use crate::frames::ImuSample;
use crate::nav::navigator::NavStats;

/// The farthest [`search`] looks, samples (0.3 s at 120 Hz: the quadrotor's training paths want
/// 0 to −0.15 s, `examples/label_error_diag.rs`).
pub const MAX_IMU_SHIFT: i64 = 36;

/// How much lower than unshifted the best shift's mean velocity NIS must be for [`search`] to
/// take it. The quadrotor's training paths: 0.55–0.85 for shifts of −3 to −12 samples (0.97–0.99
/// on Horizontal/path_8, whose best is +1); the RC car's missions h and k: 0.91–0.98 for shifts
/// of +11 to +22 samples that disagree between a mission's IMUs and made its heading-frame labels
/// worse (0.230 -> 0.262 m), so the car's stay unshifted.
pub const MIN_NIS_RATIO: f64 = 0.9;

/// The part of a flight the search looks at, s (a clock offset is a constant; the RC car's
/// missions last up to 20 min).
pub const SHIFT_SPAN_S: f64 = 240.0;

/// The shift with the lowest `mean_nis(shift)`: a coarse grid of 6 samples over
/// ±[`MAX_IMU_SHIFT`], then every sample within 3 of its best; 0 unless the best beats no shift
/// by [`MIN_NIS_RATIO`].
pub fn search<E>(mut mean_nis: impl FnMut(i64) -> Result<f64, E>) -> Result<i64, E> {
    let mut best = (f64::INFINITY, 0);
    let mut score = |m: i64, best: &mut (f64, i64)| -> Result<(), E> {
        let nis = mean_nis(m)?;
        if nis < best.0 {
            *best = (nis, m);
        }
        Ok(())
    };
    for m in (-MAX_IMU_SHIFT..=MAX_IMU_SHIFT).step_by(6) {
        score(m, &mut best)?;
    }
    let mut at0 = (f64::INFINITY, 0);
    score(0, &mut at0)?;
    let c = best.1;
    for m in (c - 3..=c + 3).filter(|m| *m != c && m.abs() <= MAX_IMU_SHIFT) {
        score(m, &mut best)?;
    }
    // A shift must explain the receiver clearly better than none.
    Ok(if best.0 < MIN_NIS_RATIO * at0.0 {
        best.1
    } else {
        0
    })
}

/// The score of one run: the mean velocity NIS of the receiver's velocities it tried.
pub fn mean_velocity_nis(nav: &NavStats) -> f64 {
    let n = nav.gnss_vel_fused + nav.gnss_vel_rejected;
    nav.gnss_vel_nis_sum / n.max(1) as f64
}

/// The stream's times `from..to`, each with the data of sample j − `shift` (sample k's specific
/// force and rate taken as measured at the time of sample k + `shift`; times whose data lies
/// beyond the stream are left out): the stream indices kept and the shifted samples.
pub fn shifted(
    all: &[ImuSample],
    from: usize,
    to: usize,
    shift: i64,
) -> (Vec<usize>, Vec<ImuSample>) {
    (from..to.min(all.len()))
        .filter_map(|j| {
            let k = usize::try_from(j as i64 - shift).ok()?;
            let s = all.get(k)?;
            Some((j, ImuSample { t: all[j].t, ..*s }))
        })
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::Vec3;

    #[test]
    fn the_search_finds_the_minimum_and_keeps_zero_unless_clearly_better() {
        // A bowl with its minimum at −7 (off the coarse grid): found by the refinement.
        let bowl = |c: i64, floor: f64| move |m: i64| Ok::<_, ()>(floor + ((m - c) as f64).powi(2));
        assert_eq!(search(bowl(-7, 1.0)), Ok(-7));
        // Every shift tried once at most (13 coarse, 0, 6 around the best).
        let mut tried = Vec::new();
        search(|m| {
            tried.push(m);
            Ok::<_, ()>(1.0)
        })
        .unwrap();
        assert!(tried.len() <= 20, "{tried:?}");
        // A minimum barely below no shift's (ratio 0.95 > 0.9): no shift.
        assert_eq!(
            search(|m| Ok::<_, ()>(if m == 12 { 0.95 } else { 1.0 })),
            Ok(0)
        );
        assert_eq!(
            search(|m| Ok::<_, ()>(if m == 12 { 0.5 } else { 1.0 })),
            Ok(12)
        );
        // An error stops the search.
        assert_eq!(search(|_| Err::<f64, _>("bad")), Err("bad"));
    }

    #[test]
    fn shifted_samples_keep_the_times_and_take_earlier_data() {
        let s: Vec<ImuSample> = (0..10)
            .map(|k| ImuSample {
                t: k as f64 * 0.1,
                f_b: Vec3::new(k as f64, 0.0, 0.0),
                w_b: Vec3::zeros(),
            })
            .collect();
        let (idx, out) = shifted(&s, 2, 10, 3);
        // Times 2..10 with the data of 2−3 (none) .. 9−3: the first kept is j = 3 (data of 0).
        assert_eq!(idx, (3..10).collect::<Vec<_>>());
        assert!(out
            .iter()
            .zip(&idx)
            .all(|(o, &j)| o.t == s[j].t && o.f_b.x == (j - 3) as f64));
        let (idx, _) = shifted(&s, 0, 10, -4);
        assert_eq!(idx, (0..6).collect::<Vec<_>>());
    }
}
