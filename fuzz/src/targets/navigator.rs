//! The `navigator` target: operation sequences → `Navigator` (IMU, fixes, headings, gaps,
//! network runs) and what `OutputBuilder` would send from it.

use super::{check_cov21, truth, SPEED, YAW};
use crate::engine::Rng;
use mqnav::earth::Origin;
use mqnav::frames::{Euler, ImuSample, Vec3};
use mqnav::mavlink::pose::{OutputBuilder, OutputConfig, Withheld};
use mqnav::mqn::model::{ModelError, Prediction};
use mqnav::mqn::window::WINDOW;
use mqnav::nav::aiding::gnss::GnssFix;
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::ekf::Ekf;
use mqnav::nav::ins::NavState;
use mqnav::nav::navigator::{NavigatorConfig, NetworkUse, PoseView, Regressor, UpdateModel};
use std::sync::{Arc, Mutex};

/// A stand-in network returning whatever the input last set (NaN, ∞ and all).
struct Stub(Arc<Mutex<Prediction>>);

impl Regressor for Stub {
    fn predict(&self, _: &[[f32; WINDOW]; 6], _: Option<u32>) -> Result<Prediction, ModelError> {
        let p = *self.0.lock().unwrap();
        if p.d == -1.0 {
            Err(ModelError::Onnx {
                file: "stub".into(),
                msg: "inference failed".into(),
            })
        } else {
            Ok(p)
        }
    }
}

/// Navigator inputs: a configuration byte, then operations, each a tag byte (mod 9) and f64s
/// (little-endian). Decoded with `arbitrary::Unstructured`.
#[derive(Debug, Clone, Copy)]
enum Op {
    Imu {
        dt: f64,
        f: [f64; 3],
        w: [f64; 3],
    },
    ImuAt {
        t: f64,
        f: [f64; 3],
        w: [f64; 3],
    },
    Gnss {
        dt: f64,
        p: [f64; 3],
        h: f64,
        v: f64,
    },
    Heading(f64),
    Gap(f64),
    RunNetwork,
    Predict {
        d: f64,
        dh: f64,
        disp: [f64; 3],
        var: [f64; 3],
    },
    RepeatImu,
    /// The autopilot's attitude taken as ours (after a silence).
    ResetAttitude([f64; 3]),
}

fn f64_of(u: &mut arbitrary::Unstructured) -> arbitrary::Result<f64> {
    let b: [u8; 8] = u.bytes(8)?.try_into().unwrap();
    Ok(f64::from_le_bytes(b))
}
fn f3(u: &mut arbitrary::Unstructured) -> arbitrary::Result<[f64; 3]> {
    Ok([f64_of(u)?, f64_of(u)?, f64_of(u)?])
}

impl<'a> arbitrary::Arbitrary<'a> for Op {
    fn arbitrary(u: &mut arbitrary::Unstructured<'a>) -> arbitrary::Result<Self> {
        Ok(match u.arbitrary::<u8>()? % 9 {
            0 => Op::Imu {
                dt: f64_of(u)?,
                f: f3(u)?,
                w: f3(u)?,
            },
            1 => Op::ImuAt {
                t: f64_of(u)?,
                f: f3(u)?,
                w: f3(u)?,
            },
            2 => Op::Gnss {
                dt: f64_of(u)?,
                p: f3(u)?,
                h: f64_of(u)?,
                v: f64_of(u)?,
            },
            3 => Op::Heading(f64_of(u)?),
            4 => Op::Gap(f64_of(u)?),
            5 => Op::RunNetwork,
            6 => Op::Predict {
                d: f64_of(u)?,
                dh: f64_of(u)?,
                disp: f3(u)?,
                var: f3(u)?,
            },
            7 => Op::RepeatImu,
            _ => Op::ResetAttitude(f3(u)?),
        })
    }
}

fn encode_op(op: &Op, out: &mut Vec<u8>) {
    let put = |out: &mut Vec<u8>, xs: &[f64]| {
        for x in xs {
            out.extend(x.to_le_bytes());
        }
    };
    match *op {
        Op::Imu { dt, f, w } => {
            out.push(0);
            put(out, &[dt, f[0], f[1], f[2], w[0], w[1], w[2]]);
        }
        Op::ImuAt { t, f, w } => {
            out.push(1);
            put(out, &[t, f[0], f[1], f[2], w[0], w[1], w[2]]);
        }
        Op::Gnss { dt, p, h, v } => {
            out.push(2);
            put(out, &[dt, p[0], p[1], p[2], h, v]);
        }
        Op::Heading(x) => {
            out.push(3);
            put(out, &[x]);
        }
        Op::Gap(x) => {
            out.push(4);
            put(out, &[x]);
        }
        Op::RunNetwork => out.push(5),
        Op::Predict { d, dh, disp, var } => {
            out.push(6);
            put(
                out,
                &[d, dh, disp[0], disp[1], disp[2], var[0], var[1], var[2]],
            );
        }
        Op::RepeatImu => out.push(7),
        Op::ResetAttitude(e) => {
            out.push(8);
            put(out, &e);
        }
    }
}

fn nav_start() -> NavState {
    let origin = Origin::protocol_default();
    NavState {
        t: 0.0,
        pos: origin.geo,
        v_n: Vec3::new(SPEED * YAW.cos(), SPEED * YAW.sin(), 0.0),
        q: Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: YAW,
        }
        .to_quat(),
        b_a: Vec3::zeros(),
        b_g: Vec3::zeros(),
    }
}

/// The specific force and rate of level flight at constant velocity.
fn level_imu() -> ([f64; 3], [f64; 3]) {
    let g = mqnav::earth::gravity(Origin::protocol_default().geo.lat, 0.0);
    let q = nav_start().q;
    let f = q.inverse() * Vec3::new(0.0, 0.0, -g);
    ([f.x, f.y, f.z], [0.0; 3])
}

/// A plausible flight with a weave (so the periodicity detector fires), fixes at 1 Hz until
/// `gnss_until`, headings, network predictions.
fn nav_flight(rng: &mut Rng, secs: f64, gnss_until: f64, p: f64) -> Vec<u8> {
    let cfg = rng.below(32) as u8;
    let mut out = vec![cfg];
    let (f0, _) = level_imu();
    let n = (secs * 120.0) as usize;
    for k in 1..=n {
        let t = k as f64 / 120.0;
        let weave = (2.0 * std::f64::consts::PI * t / 2.0).sin();
        let f = [
            rng.nasty(f0[0] + 0.05, p),
            rng.nasty(f0[1] + 1.5 * weave, p),
            rng.nasty(f0[2], p),
        ];
        let w = [0.0, 0.0, rng.nasty(0.3 * weave, p)];
        let op = if rng.chance(p) {
            Op::ImuAt {
                t: {
                    let back = rng.range(0.0, 2.0);
                    rng.nasty(t - back, 0.5)
                },
                f,
                w,
            }
        } else if rng.chance(p) {
            Op::RepeatImu
        } else {
            Op::Imu {
                dt: rng.nasty(1.0 / 120.0, p),
                f,
                w,
            }
        };
        encode_op(&op, &mut out);
        if k % 120 == 0 && t <= gnss_until {
            let tr = truth(t);
            encode_op(
                &Op::Gnss {
                    dt: rng.nasty(0.0, p),
                    p: [rng.nasty(tr.x, p), rng.nasty(tr.y, p), rng.nasty(0.0, p)],
                    h: rng.nasty(3.0, p),
                    v: rng.nasty(5.0, p),
                },
                &mut out,
            );
        }
        if k % 120 == 60 {
            encode_op(&Op::Heading(rng.nasty(YAW, p)), &mut out);
            let d = SPEED * (WINDOW - 1) as f64 / 120.0;
            encode_op(
                &Op::Predict {
                    d: rng.nasty(d, p),
                    dh: rng.nasty(0.0, p),
                    disp: [rng.nasty(d, p), rng.nasty(0.0, p), rng.nasty(0.0, p)],
                    var: [rng.nasty(0.04, p), rng.nasty(0.04, p), rng.nasty(0.04, p)],
                },
                &mut out,
            );
        }
        if rng.chance(p / 4.0) {
            let gap = rng.range(0.0, 30.0);
            encode_op(&Op::Gap(rng.nasty(gap, 0.3)), &mut out);
        }
        if rng.chance(p) {
            encode_op(&Op::RunNetwork, &mut out);
        }
        if rng.chance(p / 4.0) {
            let e = [
                rng.nasty(0.0, 0.3),
                rng.nasty(0.0, 0.3),
                rng.nasty(YAW, 0.3),
            ];
            encode_op(&Op::ResetAttitude(e), &mut out);
        }
    }
    out
}

pub fn seeds() -> Vec<Vec<u8>> {
    let mut rng = Rng::new(1);
    let mut s = Vec::new();
    for cfg in [0b1_0010u8, 0b1_0001, 0b1_0110, 0b0_0000, 0b1_1001] {
        let mut b = nav_flight(&mut rng, 6.0, 2.0, 0.0);
        b[0] = cfg;
        s.push(b);
    }
    s.push(nav_flight(&mut rng, 4.0, 4.0, 0.02));
    s
}

pub(super) fn generate(rng: &mut Rng) -> Vec<u8> {
    let secs = rng.range(0.1, 6.0);
    let gnss = rng.range(0.0, 6.0);
    let p = [0.0, 0.002, 0.01, 0.05][rng.below(4)];
    nav_flight(rng, secs, gnss, p)
}

/// Limits within which the filter must stay finite: what a real vehicle and IMU can produce.
const PHYS_DT: f64 = 60.0;
const PHYS_SPAN: f64 = 1e5;
const PHYS_POS: f64 = 1e6;
const PHYS_ACC: f64 = 1e4;

pub(super) fn run(data: &[u8]) -> Result<(), String> {
    let mut u = arbitrary::Unstructured::new(data);
    let cfg_byte: u8 = u.arbitrary().unwrap_or(0);
    let cfg = NavigatorConfig {
        network_use: match cfg_byte & 3 {
            0 => NetworkUse::Off,
            1 => NetworkUse::Outages,
            _ => NetworkUse::Always,
        },
        update_model: if cfg_byte & 4 != 0 {
            UpdateModel::Paper
        } else {
            UpdateModel::Displacement
        },
        require_periodic: Some(cfg_byte & 8 != 0),
        ..Default::default()
    };
    let pred = Arc::new(Mutex::new(Prediction {
        d: 3.0,
        dh: 0.0,
        disp_h: Some(Vec3::new(3.0, 0.0, 0.0)),
        var_h: Some(Vec3::repeat(0.04)),
    }));
    let reg: Option<Box<dyn Regressor>> =
        (cfg_byte & 16 != 0).then(|| Box::new(Stub(pred.clone())) as Box<dyn Regressor>);
    let origin = Origin::protocol_default();
    let mut nav = mqnav::nav::navigator::Navigator::new(
        cfg,
        EstimatorConfig::default(),
        origin,
        reg,
        Some(1),
    );
    let start = nav_start();
    nav.initialise(start);
    let mut out = OutputBuilder::new(OutputConfig::default());
    let mut last = ImuSample {
        t: 0.0,
        f_b: Vec3::from(level_imu().0),
        w_b: Vec3::zeros(),
    };
    let mut physical = true;
    let mut ops = 0usize;
    while !u.is_empty() {
        let Ok(op) = u.arbitrary::<Op>() else { break };
        ops += 1;
        let ok = |x: f64, lim: f64| x.is_finite() && x.abs() <= lim;
        let imu = |nav: &mut mqnav::nav::navigator::Navigator,
                   last: &mut ImuSample,
                   s: ImuSample,
                   physical: &mut bool| {
            let before = nav.ekf().map(|e| e.stats().imu_samples);
            let dt = s.t - last.t;
            nav.on_imu(&s);
            let accepted = nav.ekf().map(|e| e.stats().imu_samples) != before;
            if accepted {
                if !(dt <= PHYS_DT && s.t <= PHYS_SPAN && s.f_b.norm() <= PHYS_ACC) {
                    *physical = false;
                }
                *last = s;
            }
        };
        match op {
            Op::Imu { dt, f, w } => {
                let t = last.t + dt;
                imu(
                    &mut nav,
                    &mut last,
                    ImuSample {
                        t,
                        f_b: Vec3::from(f),
                        w_b: Vec3::from(w),
                    },
                    &mut physical,
                )
            }
            Op::ImuAt { t, f, w } => imu(
                &mut nav,
                &mut last,
                ImuSample {
                    t,
                    f_b: Vec3::from(f),
                    w_b: Vec3::from(w),
                },
                &mut physical,
            ),
            Op::RepeatImu => {
                let s = last;
                imu(&mut nav, &mut last, s, &mut physical)
            }
            Op::Gnss { dt, p, h, v } => {
                let fix = GnssFix {
                    t: last.t + dt,
                    p_n: Vec3::from(p),
                    h_acc: h,
                    v_acc: v,
                    vel: None,
                };
                // Fixes the navigator takes must be somewhere on earth, with a real accuracy.
                let fused = fix.h_acc.is_finite() && fix.h_acc <= nav_cfg_max_h_acc();
                if fused
                    && !(p.iter().all(|x| ok(*x, PHYS_POS)) && h > 1e-3 && ok(v, 1e4) && v > 1e-3)
                {
                    physical = false;
                }
                nav.on_gnss(&fix);
            }
            Op::Heading(psi) => nav.on_heading(last.t, psi),
            Op::Gap(s) => {
                // An IMU silence of `s` seconds: bridged up to the next sample, which follows.
                // The daemon bridges only real gaps; a huge one is no physical input.
                if !ok(s, PHYS_DT) {
                    physical = false;
                }
                let t = last.t + s;
                nav.bridge_gap(t);
                let next = ImuSample { t, ..last };
                imu(&mut nav, &mut last, next, &mut physical)
            }
            Op::ResetAttitude(e) => {
                // The daemon passes only finite attitudes (link.rs drops the others).
                if !e.iter().all(|x| ok(*x, 1e3)) {
                    physical = false;
                }
                nav.reset_attitude(Euler {
                    roll: e[0],
                    pitch: e[1],
                    yaw: e[2],
                })
            }
            Op::RunNetwork => nav.run_network(),
            Op::Predict { d, dh, disp, var } => {
                if !(ok(d, 1e3)
                    && ok(dh, 1e3)
                    && disp.iter().all(|x| ok(*x, 1e3))
                    && var.iter().all(|x| ok(*x, 1e6) && *x >= 0.0))
                {
                    physical = false;
                }
                *pred.lock().unwrap() = Prediction {
                    d,
                    dh,
                    disp_h: Some(Vec3::from(disp)),
                    var_h: Some(Vec3::from(var)),
                };
            }
        }
        let Some(ekf) = nav.ekf() else {
            return Err("the navigator lost its filter".into());
        };
        check_filter(ekf, physical).map_err(|e| format!("after op {ops} ({op:?}): {e}"))?;
        check_output(&mut out, ekf, &origin)
            .map_err(|e| format!("after op {ops} ({op:?}): {e}"))?;
    }
    Ok(())
}

fn nav_cfg_max_h_acc() -> f64 {
    NavigatorConfig::default().max_h_acc_m
}

/// The filter's invariants: a unit attitude always (when finite); finite, symmetric, non-negative
/// variances while the inputs stay physical.
pub fn check_filter(ekf: &Ekf, physical: bool) -> Result<(), String> {
    let st = ekf.state();
    let q = st.q.quaternion();
    if q.coords.iter().all(|x| x.is_finite()) {
        ensure!(
            (q.norm() - 1.0).abs() < 1e-6,
            "attitude quaternion norm {}",
            q.norm()
        );
    }
    if physical {
        let p = ekf.covariance();
        ensure!(p.iter().all(|x| x.is_finite()), "covariance not finite");
        ensure!(
            st.v_n.iter().all(|x| x.is_finite())
                && st.pos.lat.is_finite()
                && st.pos.lon.is_finite()
                && st.pos.h.is_finite(),
            "state not finite: {st:?}"
        );
        let scale = p.diagonal().max().max(1e-300);
        ensure!(
            (p - p.transpose()).abs().max() <= 1e-9 * scale,
            "covariance not symmetric"
        );
        ensure!(
            p.diagonal().iter().all(|x| *x >= 0.0),
            "negative variance: {:?}",
            p.diagonal()
        );
    }
    Ok(())
}

/// What the daemon would send from this filter: a finite pose with positive variances, or
/// nothing (and never a pose from a non-finite filter).
pub fn check_output(out: &mut OutputBuilder, ekf: &Ekf, origin: &Origin) -> Result<(), String> {
    let finite = ekf.covariance().iter().all(|x| x.is_finite());
    match out.build(&PoseView::of(ekf), origin) {
        Ok(p) => {
            ensure!(finite, "a pose from a non-finite covariance");
            ensure!(
                p.position.iter().all(|x| x.is_finite()),
                "pose position not finite: {:?}",
                p.position
            );
            ensure!(
                [p.attitude.roll, p.attitude.pitch, p.attitude.yaw]
                    .iter()
                    .all(|x| x.is_finite()),
                "pose attitude not finite"
            );
            check_cov21("pose", &p.covariance)?;
        }
        Err(Withheld::NotFinite) => {}
        Err(Withheld::TooUncertain { horizontal_sigma_m }) => {
            ensure!(!horizontal_sigma_m.is_nan(), "withheld with a NaN sigma")
        }
    }
    Ok(())
}
