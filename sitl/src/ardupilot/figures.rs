//! The figures of a flight (issue 13's targets), from the record: truth is the simulator's
//! SIMSTATE, interpolated at each estimate's time; horizontal errors on a local tangent plane
//! about ArduPilot's EKF origin ([`mqnav::earth::Origin`]).

use super::flight::Flown;
use super::record::{Pose, Truth};
use mqnav::earth::{Geodetic, Origin};
use mqnav::frames::Vec3;
use serde::Serialize;

/// Truth interpolated at `t` (None outside the record or across a gap of more than 0.2 s).
fn truth_at(truth: &[Truth], t: f64) -> Option<(f64, f64, [f32; 3])> {
    let i = truth.partition_point(|x| x.t < t);
    if i == 0 || i >= truth.len() {
        return None;
    }
    let (a, b) = (&truth[i - 1], &truth[i]);
    let dt = b.t - a.t;
    if dt > 0.2 {
        return None;
    }
    let w = if dt > 0.0 { (t - a.t) / dt } else { 0.0 };
    let rpy = [0, 1, 2].map(|i| a.rpy[i] + w as f32 * wrap(b.rpy[i] - a.rpy[i]));
    Some((
        a.lat_deg + w * (b.lat_deg - a.lat_deg),
        a.lon_deg + w * (b.lon_deg - a.lon_deg),
        rpy,
    ))
}

fn wrap(a: f32) -> f32 {
    let pi = std::f32::consts::PI;
    (a + pi).rem_euclid(2.0 * pi) - pi
}

fn ned(o: &Origin, lat: f64, lon: f64) -> Vec3 {
    o.to_ned(&Geodetic::from_degrees(lat, lon, o.geo.h))
}

/// ArduPilot's horizontal error at each of its fixes, shifted by `lag` s (its estimate compared
/// with the truth `lag` earlier): (t, error m).
pub fn ap_errors(f: &Flown, lag: f64) -> Vec<(f64, f64)> {
    let Some(o) = f.record.origin.map(Origin::new) else {
        return Vec::new();
    };
    f.record
        .ap
        .iter()
        .filter_map(|a| {
            let (lat, lon, _) = truth_at(&f.record.truth, a.t - lag)?;
            let e = ned(&o, a.lat_deg, a.lon_deg) - ned(&o, lat, lon);
            Some((a.t, e.x.hypot(e.y)))
        })
        .collect()
}

/// The error nearest to `t` (within 0.5 s).
fn at(series: &[(f64, f64)], t: f64) -> Option<f64> {
    series
        .iter()
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .filter(|x| (x.0 - t).abs() <= 0.5)
        .map(|x| x.1)
}

/// The samples from `from` to `to` (the cut: its figures never take one from after the restore).
fn in_cut(series: &[(f64, f64)], from: f64, to: f64) -> Vec<(f64, f64)> {
    series
        .iter()
        .filter(|x| x.0 >= from && x.0 <= to)
        .copied()
        .collect()
}

fn rmse(series: &[(f64, f64)], from: f64, to: f64) -> Option<f64> {
    let v: Vec<f64> = series
        .iter()
        .filter(|x| x.0 >= from && x.0 <= to)
        .map(|x| x.1 * x.1)
        .collect();
    (!v.is_empty()).then(|| (v.iter().sum::<f64>() / v.len() as f64).sqrt())
}

/// The mean of each component (None: empty).
fn mean3(v: &[[f64; 3]]) -> Option<[f64; 3]> {
    (!v.is_empty()).then(|| [0, 1, 2].map(|i| v.iter().map(|x| x[i]).sum::<f64>() / v.len() as f64))
}

/// One pose scored against the truth.
#[derive(Debug, Clone, Copy)]
pub struct ScoredPose {
    pub t: f64,
    pub err_ne: [f64; 2],
    pub nees_h: f64,
    pub sigma_h: f64,
    pub sigma_ne: [f64; 2],
    /// Roll, pitch, yaw error, deg.
    pub att_err_deg: [f64; 3],
}

pub fn score_poses(f: &Flown, poses: &[Pose]) -> Vec<ScoredPose> {
    let Some(o) = f.record.origin.map(Origin::new) else {
        return Vec::new();
    };
    poses
        .iter()
        .filter_map(|p| {
            let (lat, lon, rpy) = truth_at(&f.record.truth, p.t)?;
            let r = ned(&o, lat, lon);
            let e = [p.p[0] - r.x, p.p[1] - r.y];
            let [nn, ne, ee, _] = p.cov;
            let det = nn * ee - ne * ne;
            let nees = if det > 0.0 {
                (ee * e[0] * e[0] - 2.0 * ne * e[0] * e[1] + nn * e[1] * e[1]) / det
            } else {
                f64::INFINITY
            };
            Some(ScoredPose {
                t: p.t,
                err_ne: e,
                nees_h: nees,
                sigma_h: (nn + ee).max(0.0).sqrt(),
                sigma_ne: [nn.max(0.0).sqrt(), ee.max(0.0).sqrt()],
                att_err_deg: [0, 1, 2].map(|i| (wrap(p.rpy[i] - rpy[i]) as f64).to_degrees()),
            })
        })
        .collect()
}

/// Issue 13's figures of one flight. Times in s of the flight clock; `None`: not measurable
/// (no cut, no companion, the estimate ended).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Figures {
    pub speedup: f64,
    /// ArduPilot's horizontal error at +10/+30/+60 s of the cut, m.
    pub ap_err_cut_10: Option<f64>,
    pub ap_err_cut_30: Option<f64>,
    pub ap_err_cut_60: Option<f64>,
    pub ap_max_err_cut: Option<f64>,
    /// ArduPilot's horizontal RMSE over the box before the cut (or all of it), m; and with its
    /// lag removed (the lag in 10-ms steps that minimises it).
    pub ap_rmse_box: Option<f64>,
    pub ap_rmse_box_lag_removed: Option<f64>,
    pub ap_lag_s: Option<f64>,
    /// ArduPilot's mean roll, pitch, yaw error (ATTITUDE against SIMSTATE) in the box before
    /// the cut, deg.
    pub ap_att_err_box_deg: Option<[f64; 3]>,
    /// mqnavd's own horizontal error at +10/+30/+60 s of the cut, m.
    pub ours_err_cut_10: Option<f64>,
    pub ours_err_cut_30: Option<f64>,
    pub ours_err_cut_60: Option<f64>,
    /// mqnavd's horizontal RMSE in the box before the cut, m, and its mean yaw error, deg.
    pub ours_rmse_aided: Option<f64>,
    /// mqnavd's mean roll, pitch, yaw error in the box before the cut, deg.
    pub ours_att_err_aided_deg: Option<[f64; 3]>,
    /// Mean horizontal NEES of what mqnavd sent (2 for an honest covariance): in flight, in the
    /// cut.
    pub ours_nees_h: Option<f64>,
    pub ours_nees_h_cut: Option<f64>,
    /// Poses sent, and consecutive pairs stepping beyond the harness's jump rule.
    pub poses: usize,
    /// Poses per second of autopilot time from the first to the last, and the longest gap
    /// between two (withheld stretches included), s: whether mqnavd keeps up at the speed-up.
    pub pose_rate_hz: Option<f64>,
    pub max_pose_gap_s: Option<f64>,
    pub pose_steps_beyond_rule: usize,
    pub worst_step_ratio: f64,
    /// EKF failsafe (ArduCopter to LAND in flight): when, after the cut.
    pub ekf_failsafe_after_cut_s: Option<f64>,
    pub ekf_failsafe: bool,
    /// mqnavd's EKF source-set commands relative to the cut and the restore, s.
    pub set2_after_cut_s: Option<f64>,
    pub set1_after_restore_s: Option<f64>,
    pub source_set_changes: usize,
    /// ArduPilot's error 5 s after the restore and its largest from then to the end, m.
    pub ap_err_restore_5: Option<f64>,
    pub ap_max_err_after_restore_5: Option<f64>,
    /// The first HEARTBEAT to the first pose after each autopilot boot, wall s.
    pub poses_after_boot_wall_s: Vec<Option<f64>>,
    /// The autopilot's first report of its EKF origin to the first pose after each boot, wall s
    /// (poses wait for that report and `autopilot.origin_hold_s`).
    pub poses_after_origin_wall_s: Vec<Option<f64>>,
    /// ArduPilot's largest horizontal error from mqnavd's first pose after the reboot to the
    /// end, m: an EKF core put far from its origin by an early pose (issue 13 defect 6, "GPS and
    /// AHRS differ by 5225098 m") shows here whether or not a pre-arm report said so.
    pub ap_max_err_after_reboot: Option<f64>,
    /// mqnavd in the cut, one row a second: seconds after the cut, its north and east error
    /// (m), its σ_N and σ_E (m), its roll/pitch/yaw error (deg): where the drift comes from.
    pub ours_cut_series: Vec<[f64; 8]>,
    /// From the take-off to the cut (or the end), one row every 2 s: flight time, mqnavd's
    /// roll/pitch/yaw error, ArduPilot's (ATTITUDE), deg, and the true yaw, deg: where an
    /// attitude error the cut carries was taken.
    pub att_series: Vec<[f64; 8]>,
    /// The largest difference between the flight clock of a pose as our link heard it
    /// (forwarded by the autopilot) and as mqnavd's tlog gives it, s: the two clocks agree.
    pub clock_disagreement_s: Option<f64>,
    /// The simulated copter's rotor drag, fitted on the box's truth (cut included).
    pub drag: Option<super::drag::DragFit>,
    pub statustexts: Vec<String>,
    pub daemon_texts: Vec<String>,
}

impl Figures {
    pub fn of(f: &Flown) -> Self {
        let mut g = Figures {
            speedup: f.speedup,
            ..Default::default()
        };
        let ap = ap_errors(f, 0.0);
        let box_end = f.cut_t.unwrap_or(f.end_t);
        // Skip the first 5 s of the box: the climb's end and the first corner's transient.
        // No box flown (a flight that stopped on the ground): no box figures.
        let box_from = if f.box_start_t > 0.0 {
            f.box_start_t + 5.0
        } else {
            f64::INFINITY
        };
        g.ap_rmse_box = rmse(&ap, box_from, box_end);
        let mut best: Option<(f64, f64)> = None;
        for k in -50..=50 {
            let lag = k as f64 * 0.01;
            if let Some(r) = rmse(&ap_errors(f, lag), box_from, box_end) {
                if best.is_none_or(|b| r < b.1) {
                    best = Some((lag, r));
                }
            }
        }
        let ap_att: Vec<[f64; 3]> = f
            .record
            .ap_att
            .iter()
            .filter(|y| y.0 >= box_from && y.0 <= box_end)
            .filter_map(|y| {
                let (_, _, truth) = truth_at(&f.record.truth, y.0)?;
                Some([0, 1, 2].map(|i| (wrap(y.1[i] - truth[i]) as f64).to_degrees()))
            })
            .collect();
        g.ap_att_err_box_deg = mean3(&ap_att);
        g.drag = super::drag::fit(&f.record.truth, box_from, f.end_t);
        g.ap_lag_s = best.map(|b| b.0);
        g.ap_rmse_box_lag_removed = best.map(|b| b.1);
        if let Some(c) = f.cut_t {
            let end = f.restore_t.unwrap_or(f.end_t);
            let cut = in_cut(&ap, c, end);
            g.ap_err_cut_10 = at(&cut, c + 10.0);
            g.ap_err_cut_30 = at(&cut, c + 30.0);
            g.ap_err_cut_60 = at(&cut, c + 60.0);
            g.ap_max_err_cut = ap
                .iter()
                .filter(|x| x.0 >= c && x.0 <= end)
                .map(|x| x.1)
                .reduce(f64::max);
        }
        if let Some(r) = f.restore_t {
            g.ap_err_restore_5 = at(&ap, r + 5.0);
            g.ap_max_err_after_restore_5 = ap
                .iter()
                .filter(|x| x.0 >= r + 5.0)
                .map(|x| x.1)
                .reduce(f64::max);
        }
        // EKF failsafe: ArduCopter switched itself to LAND while flying the box.
        g.ekf_failsafe = f.record.said("EKF Failsafe")
            || f.record
                .modes
                .iter()
                .any(|m| m.0 > f.box_start_t && m.1 == super::record::mode::LAND);
        if let (Some(c), true) = (f.cut_t, g.ekf_failsafe) {
            g.ekf_failsafe_after_cut_s = f
                .record
                .modes
                .iter()
                .find(|m| m.0 > f.box_start_t && m.1 == super::record::mode::LAND)
                .map(|m| m.0 - c);
        }
        g.statustexts = f
            .record
            .statustexts
            .iter()
            .map(|s| format!("{:7.2} {}", s.0, s.2))
            .collect();
        if let Some(d) = &f.daemon {
            g.daemon_texts = d
                .texts
                .iter()
                .map(|s| format!("{:7.2} {}", s.0, s.1))
                .collect();
            let sc = score_poses(f, &d.poses);
            let flying: Vec<&ScoredPose> = sc
                .iter()
                .filter(|p| f.takeoff_t > 0.0 && p.t >= f.takeoff_t)
                .collect();
            let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
            g.ours_nees_h = mean(&flying.iter().map(|p| p.nees_h).collect::<Vec<_>>());
            let series: Vec<(f64, f64)> = sc
                .iter()
                .map(|p| (p.t, p.err_ne[0].hypot(p.err_ne[1])))
                .collect();
            g.ours_rmse_aided = rmse(&series, box_from, box_end);
            g.ours_att_err_aided_deg = mean3(
                &sc.iter()
                    .filter(|p| p.t >= box_from && p.t <= box_end)
                    .map(|p| p.att_err_deg)
                    .collect::<Vec<_>>(),
            );
            if let Some(c) = f.cut_t {
                let end = f.restore_t.unwrap_or(f.end_t);
                g.ours_nees_h_cut = mean(
                    &sc.iter()
                        .filter(|p| p.t >= c && p.t <= end)
                        .map(|p| p.nees_h)
                        .collect::<Vec<_>>(),
                );
                let mut next = c;
                for p in sc.iter().filter(|p| p.t >= c && p.t <= end) {
                    if p.t >= next {
                        let [n, e] = p.err_ne;
                        let [r, pi, y] = p.att_err_deg;
                        g.ours_cut_series.push([
                            p.t - c,
                            n,
                            e,
                            p.sigma_ne[0],
                            p.sigma_ne[1],
                            r,
                            pi,
                            y,
                        ]);
                        next += 1.0;
                    }
                }
                // Only poses of the cut: none while withheld.
                let cut = in_cut(&series, c, end);
                g.ours_err_cut_10 = at(&cut, c + 10.0);
                g.ours_err_cut_30 = at(&cut, c + 30.0);
                g.ours_err_cut_60 = at(&cut, c + 60.0);
            }
            let ap_att = |t: f64| {
                let i = f.record.ap_att.partition_point(|a| a.0 < t);
                let a = f.record.ap_att.get(i).filter(|a| a.0 - t < 0.2)?;
                let (_, _, truth) = truth_at(&f.record.truth, a.0)?;
                Some([0, 1, 2].map(|i| (wrap(a.1[i] - truth[i]) as f64).to_degrees()))
            };
            let mut next = f.takeoff_t;
            for p in sc.iter().filter(|p| f.takeoff_t > 0.0 && p.t <= box_end) {
                if p.t >= next {
                    let (Some(a), Some((_, _, truth))) =
                        (ap_att(p.t), truth_at(&f.record.truth, p.t))
                    else {
                        continue;
                    };
                    let [r, pi, y] = p.att_err_deg;
                    let yaw = (truth[2] as f64).to_degrees();
                    g.att_series.push([p.t, r, pi, y, a[0], a[1], a[2], yaw]);
                    next += 2.0;
                }
            }
            g.poses = d.poses.len();
            if let (Some(a), Some(b)) = (d.poses.first(), d.poses.last()) {
                g.pose_rate_hz = (b.t > a.t).then(|| (d.poses.len() - 1) as f64 / (b.t - a.t));
            }
            g.max_pose_gap_s = d.poses.windows(2).map(|w| w[1].t - w[0].t).reduce(f64::max);
            g.clock_disagreement_s = clock_disagreement(&f.record.poses, &d.poses);
            let (n, worst) = steps_beyond_rule(f, &d.poses);
            g.pose_steps_beyond_rule = n;
            g.worst_step_ratio = worst;
            let sw = d.switches();
            g.source_set_changes = sw.len();
            if let Some(c) = f.cut_t {
                g.set2_after_cut_s = sw.iter().find(|s| s.0 >= c && s.1 == 2).map(|s| s.0 - c);
            }
            if let Some(r) = f.restore_t {
                g.set1_after_restore_s = sw.iter().find(|s| s.0 >= r && s.1 == 1).map(|s| s.0 - r);
            }
            g.poses_after_boot_wall_s = d
                .boots
                .iter()
                .map(|b| b.first_pose_s.map(|p| p - b.first_heartbeat_s))
                .collect();
            g.poses_after_origin_wall_s = d
                .boots
                .iter()
                .map(|b| b.first_pose_s.zip(b.first_origin_s).map(|(p, o)| p - o))
                .collect();
            if let Some(r) = f.reboot_t {
                if let Some(p) = d.poses.iter().find(|p| p.t > r) {
                    g.ap_max_err_after_reboot = ap
                        .iter()
                        .filter(|x| x.0 >= p.t)
                        .map(|x| x.1)
                        .reduce(f64::max);
                }
            }
        }
        g
    }

    /// A plain-text table.
    pub fn print(&self) -> String {
        let m = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.2}"));
        let m3 = |x: Option<[f64; 3]>| {
            x.map_or("-".into(), |v| {
                format!("{:+.2}/{:+.2}/{:+.2}", v[0], v[1], v[2])
            })
        };
        let mut s = String::new();
        s += &format!("speedup {}\n", self.speedup);
        s += &format!(
            "ArduPilot horizontal error at +10/+30/+60 s of the cut: {} / {} / {} m (max {})\n",
            m(self.ap_err_cut_10),
            m(self.ap_err_cut_30),
            m(self.ap_err_cut_60),
            m(self.ap_max_err_cut)
        );
        s += &format!(
            "ArduPilot horizontal RMSE in the box: {} m; lag removed {} m (lag {} s); mean roll/pitch/yaw error {} deg\n",
            m(self.ap_rmse_box),
            m(self.ap_rmse_box_lag_removed),
            m(self.ap_lag_s),
            m3(self.ap_att_err_box_deg)
        );
        s += &format!(
            "ArduPilot after the restore: {} m at +5 s, max {} m from then on\n",
            m(self.ap_err_restore_5),
            m(self.ap_max_err_after_restore_5)
        );
        s += &format!(
            "EKF failsafe: {}{}\n",
            self.ekf_failsafe,
            self.ekf_failsafe_after_cut_s
                .map_or(String::new(), |t| format!(
                    " (LAND at +{t:.1} s of the cut)"
                ))
        );
        s += &format!(
            "mqnavd: {} poses ({} Hz of autopilot time, longest gap {} s), {} steps beyond the jump rule (worst ratio {:.2}); horizontal error at +10/+30/+60 s: {} / {} / {} m; aided RMSE {} m, mean roll/pitch/yaw error {} deg\n",
            self.poses,
            m(self.pose_rate_hz),
            m(self.max_pose_gap_s),
            self.pose_steps_beyond_rule,
            self.worst_step_ratio,
            m(self.ours_err_cut_10),
            m(self.ours_err_cut_30),
            m(self.ours_err_cut_60),
            m(self.ours_rmse_aided),
            m3(self.ours_att_err_aided_deg)
        );
        s += &format!(
            "mqnavd mean horizontal NEES: {} in flight, {} in the cut\n",
            m(self.ours_nees_h),
            m(self.ours_nees_h_cut)
        );
        s += &format!(
            "source set 2 at +{} s of the cut, set 1 at +{} s of the restore ({} changes)\n",
            m(self.set2_after_cut_s),
            m(self.set1_after_restore_s),
            self.source_set_changes
        );
        if !self.poses_after_boot_wall_s.is_empty() {
            s += &format!(
                "first pose after each autopilot boot's first HEARTBEAT (wall s): {:?}\n",
                self.poses_after_boot_wall_s
            );
            s += &format!(
                "first pose after each boot's first GPS_GLOBAL_ORIGIN (wall s): {:?}\n",
                self.poses_after_origin_wall_s
            );
            if self.ap_max_err_after_reboot.is_some() {
                s += &format!(
                    "ArduPilot's largest horizontal error from the first pose after the reboot: {} m\n",
                    m(self.ap_max_err_after_reboot)
                );
            }
        }
        s += &format!(
            "a pose's flight time, our link against mqnavd's tlog: {} s apart at most\n",
            m(self.clock_disagreement_s)
        );
        if let Some(d) = &self.drag {
            s += &format!(
                "rotor drag (truth, 0.1-s means): slope k = {:.3} 1/s, residual {:.3} m/s², R² {:.3} over σ_v {:.2} m/s; ratio k0 = {:.3} 1/s, residual {:.3} m/s²; f = −{:.3}·v − {:.4}·v|v| ({} intervals)\n",
                d.k_per_s, d.residual_m_s2, d.r2, d.sigma_v_m_s, d.k0_per_s, d.k0_residual_m_s2, d.linear_per_s, d.quadratic_per_m, d.intervals
            );
        }
        s += "ArduPilot said:\n";
        for t in &self.statustexts {
            s += &format!("  {t}\n");
        }
        s += "mqnavd said:\n";
        for t in &self.daemon_texts {
            s += &format!("  {t}\n");
        }
        s
    }
}

/// The largest |t_ours − t_tlog| over the poses both have (the same sample time and position,
/// in the order sent).
fn clock_disagreement(ours: &[Pose], tlog: &[Pose]) -> Option<f64> {
    let mut j = 0;
    let mut worst: Option<f64> = None;
    for p in ours {
        let same = |q: &Pose| q.p == p.p && q.reset_counter == p.reset_counter;
        // Poses the autopilot forwarded are a subset of those sent, in order.
        let Some(k) = tlog[j..].iter().take(300).position(same) else {
            continue;
        };
        j += k;
        let d = (p.t - tlog[j].t).abs();
        worst = Some(worst.map_or(d, |w| w.max(d)));
    }
    worst
}

/// Consecutive poses (same reset_counter) that step beyond the harness's rule
/// ([`crate::score::jump_allowance`]), the speed from the truth; and the worst step/allowance.
fn steps_beyond_rule(f: &Flown, poses: &[Pose]) -> (usize, f64) {
    let Some(o) = f.record.origin.map(Origin::new) else {
        return (0, 0.0);
    };
    let speed = |a: f64, b: f64| {
        let (Some(x), Some(y)) = (truth_at(&f.record.truth, a), truth_at(&f.record.truth, b))
        else {
            return 15.0;
        };
        let d = ned(&o, y.0, y.1) - ned(&o, x.0, x.1);
        if b - a > 1e-3 {
            d.x.hypot(d.y) / (b - a)
        } else {
            15.0
        }
    };
    let (mut n, mut worst) = (0, 0.0f64);
    for w in poses.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if a.reset_counter != b.reset_counter {
            continue;
        }
        let dt = (b.t - a.t).max(0.0);
        let v = speed(a.t - 0.5, b.t + 0.5);
        let var = |p: &Pose| [p.cov[0], p.cov[2], p.cov[3]];
        let allowed = crate::score::jump_allowance(&var(a), &var(b), v, dt);
        let step = (0..3)
            .map(|i| (b.p[i] - a.p[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        worst = worst.max(step / allowed);
        if step > allowed {
            n += 1;
        }
    }
    (n, worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ardupilot::record::{ApFix, Record};

    /// Truth flying north at 4.5 m/s from the origin; ArduPilot's estimate the truth of 0.2 s
    /// earlier, 3 m east of it; mqnavd's poses 1 m north of the truth with σ_N = 1 m.
    fn flight() -> Flown {
        let o = Origin::new(Geodetic::from_degrees(32.8, 35.0, 10.0));
        let geo = |n: f64, e: f64| o.to_geodetic(&Vec3::new(n, e, 0.0));
        let mut r = Record::default();
        r.origin = Some(o.geo);
        let mut poses = Vec::new();
        for k in 0..3000 {
            let t = k as f64 * 0.02;
            let g = geo(4.5 * t, 0.0);
            r.truth.push(Truth {
                t,
                lat_deg: g.lat.to_degrees(),
                lon_deg: g.lon.to_degrees(),
                rpy: [0.0; 3],
                f_b: [0.0, 0.0, -9.8],
            });
            let a = geo(4.5 * (t - 0.2), 3.0);
            r.ap.push(ApFix {
                t,
                lat_deg: a.lat.to_degrees(),
                lon_deg: a.lon.to_degrees(),
                rel_alt_m: 10.0,
            });
            poses.push(Pose {
                t,
                p: [4.5 * t + 1.0, 0.0, -10.0],
                cov: [1.0, 0.0, 4.0, 1.0],
                rpy: [0.0, 0.0, 0.01],
                reset_counter: 0,
            });
        }
        Flown {
            record: r,
            daemon: Some(crate::ardupilot::tlog::DaemonLog {
                poses,
                ..Default::default()
            }),
            daemon_log: None,
            reboot_t: None,
            takeoff_t: 1.0,
            box_start_t: 2.0,
            cut_t: Some(20.0),
            restore_t: Some(50.0),
            end_t: 60.0,
            speedup: 1.0,
        }
    }

    #[test]
    fn errors_nees_and_the_lag_against_the_truth() {
        let g = Figures::of(&flight());
        // ArduPilot: √(3² + 0.9²) off at any time; with its 0.2-s lag removed, 3 m.
        let raw = 3.0f64.hypot(0.9);
        assert!((g.ap_err_cut_30.unwrap() - raw).abs() < 0.01);
        assert!((g.ap_rmse_box.unwrap() - raw).abs() < 0.01);
        assert!((g.ap_lag_s.unwrap() - 0.2).abs() < 0.011);
        assert!((g.ap_rmse_box_lag_removed.unwrap() - 3.0).abs() < 0.01);
        // mqnavd: 1 m north with σ_N 1 m: NEES 1, error 1 m, yaw 0.57°.
        assert!((g.ours_nees_h.unwrap() - 1.0).abs() < 1e-3);
        assert!((g.ours_err_cut_10.unwrap() - 1.0).abs() < 1e-3);
        assert!((g.ours_att_err_aided_deg.unwrap()[2] - 0.573).abs() < 1e-2);
        // Steady 4.5 m/s motion, 20 ms apart: no step beyond the jump rule, poses at 50 Hz.
        assert_eq!(g.pose_steps_beyond_rule, 0);
        assert!((g.pose_rate_hz.unwrap() - 50.0).abs() < 1e-6);
    }

    #[test]
    fn a_pose_step_beyond_the_rule_is_counted() {
        let mut f = flight();
        let d = f.daemon.as_mut().unwrap();
        for p in d.poses.iter_mut().skip(1500) {
            p.p[1] += 30.0;
        }
        assert_eq!(Figures::of(&f).pose_steps_beyond_rule, 1);
    }
}
