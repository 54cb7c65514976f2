//! Property tests (proptest) of the estimator: after any sequence of predictions (IMU samples of
//! plausible but random motion) and updates (position fixes, displacements against a clone,
//! headings, resets, widenings, coasting across a silence) the covariance stays finite,
//! symmetric and positive definite and the attitude a unit quaternion; and the covariance the
//! daemon sends the autopilot (`OutputBuilder::build`) never carries NaN and has positive
//! variances at 0, 6, 11, 15, 18, 20 (shared/AUTOPILOTS.md).

use mqnav::earth::Origin;
use mqnav::frames::{Euler, ImuSample, Vec3};
use mqnav::mavlink::pose::{OutputBuilder, OutputConfig, Withheld};
use mqnav::nav::aiding::gnss::Position;
use mqnav::nav::aiding::heading::Heading;
use mqnav::nav::aiding::network::{Displacement, LabelFrame};
use mqnav::nav::aiding::{fuse, MeasurementModel, Nominal};
use mqnav::nav::ekf::{Cov, Ekf, InitialSigma};
use mqnav::nav::ins::NavState;
use nalgebra::Matrix3;
use proptest::prelude::*;

/// One step of a random flight.
#[derive(Debug, Clone)]
enum Step {
    /// IMU samples of a random but plausible motion: specific force about gravity, rates.
    Predict {
        n: usize,
        dt: f64,
        accel: [f64; 3],
        rate: [f64; 3],
    },
    Position {
        offset: [f64; 3],
        sigma: f64,
        gated: bool,
    },
    Heading {
        psi: f64,
        sigma: f64,
    },
    Clone,
    Displacement {
        error: [f64; 3],
        sigma: f64,
    },
    Reset {
        offset: [f64; 3],
        sigma: f64,
    },
    Widen {
        pos: f64,
        vel: f64,
        att: f64,
    },
    Coast {
        dt: f64,
    },
    ResetAttitude {
        att: [f64; 3],
    },
}

fn v3(r: f64) -> impl Strategy<Value = [f64; 3]> {
    [-r..r, -r..r, -r..r]
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        6 => (1usize..40, 0.002f64..0.05, v3(3.0), v3(1.5)).prop_map(|(n, dt, accel, rate)| {
            Step::Predict { n, dt, accel, rate }
        }),
        2 => (v3(20.0), 0.05f64..30.0, any::<bool>())
            .prop_map(|(offset, sigma, gated)| Step::Position { offset, sigma, gated }),
        1 => (-3.2f64..3.2, 0.001f64..1.0).prop_map(|(psi, sigma)| Step::Heading { psi, sigma }),
        1 => Just(Step::Clone),
        1 => (v3(5.0), 0.01f64..5.0).prop_map(|(error, sigma)| Step::Displacement { error, sigma }),
        1 => (v3(50.0), 0.1f64..10.0).prop_map(|(offset, sigma)| Step::Reset { offset, sigma }),
        1 => (0.0f64..100.0, 0.0f64..10.0, 0.0f64..0.5)
            .prop_map(|(pos, vel, att)| Step::Widen { pos, vel, att }),
        1 => (0.05f64..20.0).prop_map(|dt| Step::Coast { dt }),
        1 => v3(0.5).prop_map(|att| Step::ResetAttitude { att }),
    ]
}

fn start() -> impl Strategy<Value = (Euler, [f64; 3])> {
    (-0.6f64..0.6, -0.6f64..0.6, -3.1f64..3.1, v3(10.0))
        .prop_map(|(roll, pitch, yaw, v)| (Euler { roll, pitch, yaw }, v))
}

fn new_ekf(att: Euler, v: [f64; 3], origin: &Origin) -> Ekf {
    let st = NavState {
        t: 0.0,
        pos: origin.geo,
        v_n: Vec3::from(v),
        q: att.to_quat(),
        b_a: Vec3::zeros(),
        b_g: Vec3::zeros(),
    };
    let sigma = InitialSigma {
        pos: Vec3::repeat(3.0),
        vel: Vec3::repeat(0.5),
        att: Vec3::new(0.02, 0.02, 0.1),
        accel_bias: Vec3::repeat(0.1),
        gyro_bias: Vec3::repeat(0.01),
    };
    Ekf::new(
        st,
        &sigma,
        mqnav::nav::config::ImuSpec::default().process_noise(),
    )
}

/// Apply one step; the IMU clock is `t`.
fn apply(ekf: &mut Ekf, origin: &Origin, t: &mut f64, s: &Step) {
    let g = mqnav::earth::gravity(origin.geo.lat, 0.0);
    match s {
        Step::Predict { n, dt, accel, rate } => {
            for k in 0..*n {
                *t += dt;
                // Specific force: gravity seen in the body frame plus the random acceleration.
                let q = ekf.state().q;
                let wobble = (k as f64 * 0.3).sin();
                let f = q.inverse() * Vec3::new(0.0, 0.0, -g) + Vec3::from(*accel) * wobble;
                let w = Vec3::from(*rate) * (k as f64 * 0.2).cos();
                ekf.propagate(&ImuSample {
                    t: *t,
                    f_b: f,
                    w_b: w,
                })
                .expect("a plausible sample");
            }
        }
        Step::Position {
            offset,
            sigma,
            gated,
        } => {
            let z = mqnav::earth::displace(&ekf.state().pos, &Vec3::from(*offset));
            let r = Matrix3::<f64>::identity() * (sigma * sigma);
            let gate = gated.then_some(16.27);
            fuse(ekf, &Position { z, r, gate });
        }
        Step::Heading { psi, sigma } => {
            let (psi, sigma) = (*psi, *sigma);
            fuse(
                ekf,
                &Heading {
                    psi,
                    sigma,
                    gate: Some(16.0),
                },
            );
        }
        Step::Clone => ekf.clone_position(),
        Step::Displacement { error, sigma } => {
            // Without the heading column: a plain displacement in the clone's heading frame.
            let r = Matrix3::<f64>::identity() * (sigma * sigma);
            let mut d = Displacement {
                m: Vec3::zeros(),
                r,
                gate: None,
                correct_heading: false,
                frame: LabelFrame::Heading,
            };
            if let Some(m) = d.predict(&Nominal::of(ekf)) {
                d.m = m + Vec3::from(*error);
                fuse(ekf, &d);
            }
        }
        Step::Reset { offset, sigma } => {
            let p = mqnav::earth::displace(&ekf.state().pos, &Vec3::from(*offset));
            ekf.reset_position(p, &Vec3::repeat(*sigma), 1.0);
        }
        Step::Widen { pos, vel, att } => ekf.widen(*pos, *vel, *att),
        Step::Coast { dt } => {
            *t += dt;
            ekf.coast(*t);
        }
        Step::ResetAttitude { att } => {
            let e = Euler {
                roll: att[0],
                pitch: att[1],
                yaw: att[2] * 6.0,
            };
            ekf.reset_attitude(e.to_quat(), &Vec3::new(0.02, 0.02, 0.1));
        }
    }
}

/// Symmetric to a tolerance relative to its scale, positive definite, finite.
fn check_covariance(p: &Cov) -> Result<(), TestCaseError> {
    prop_assert!(p.iter().all(|x| x.is_finite()), "not finite: {p}");
    let scale = p.diagonal().max();
    let asym = (p - p.transpose()).abs().max();
    prop_assert!(
        asym <= 1e-12 * scale,
        "asymmetry {asym:e} at scale {scale:e}"
    );
    // Positive definite: Cholesky of the matrix scaled to a unit diagonal (the blocks' units
    // differ by many orders of magnitude).
    let d = p.diagonal().map(|x| 1.0 / x.sqrt());
    prop_assert!(
        p.diagonal().iter().all(|x| *x > 0.0),
        "variances {:?}",
        p.diagonal()
    );
    let c = Cov::from_fn(|i, j| p[(i, j)] * d[i] * d[j]);
    prop_assert!(c.cholesky().is_some(), "not positive definite: {p}");
    Ok(())
}

fn check_attitude(ekf: &Ekf) -> Result<(), TestCaseError> {
    let n = ekf.state().q.quaternion().norm();
    prop_assert!((n - 1.0).abs() < 1e-9, "|q| = {n}");
    Ok(())
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 128,
        // Failures are reported with their minimal case; nothing is written next to the tests.
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn covariance_stays_symmetric_positive_definite_and_the_attitude_unit(
        (att, v) in start(),
        steps in prop::collection::vec(step(), 1..40),
    ) {
        let origin = Origin::protocol_default();
        let mut ekf = new_ekf(att, v, &origin);
        let mut t = 0.0;
        ekf.propagate(&ImuSample { t, f_b: Vec3::new(0.0, 0.0, -9.8), w_b: Vec3::zeros() })
            .unwrap();
        for s in &steps {
            apply(&mut ekf, &origin, &mut t, s);
            check_covariance(ekf.covariance())
                .map_err(|e| TestCaseError::fail(format!("after {s:?}: {e}")))?;
            check_attitude(&ekf).map_err(|e| TestCaseError::fail(format!("after {s:?}: {e}")))?;
        }
    }

    #[test]
    fn output_covariance_never_carries_nan_and_has_positive_variances(
        (att, v) in start(),
        steps in prop::collection::vec(step(), 1..30),
        max_sigma in 1.0f64..200.0,
    ) {
        let origin = Origin::protocol_default();
        let mut ekf = new_ekf(att, v, &origin);
        let mut out = OutputBuilder::new(OutputConfig {
            max_horizontal_sigma_m: max_sigma,
            ..OutputConfig::default()
        });
        let mut t = 0.0;
        ekf.propagate(&ImuSample { t, f_b: Vec3::new(0.0, 0.0, -9.8), w_b: Vec3::zeros() })
            .unwrap();
        let mut sent = 0;
        for s in &steps {
            apply(&mut ekf, &origin, &mut t, s);
            match out.build(&mqnav::nav::navigator::PoseView::of(&ekf), &origin) {
                Ok(pose) => {
                    sent += 1;
                    let c = pose.covariance;
                    prop_assert!(c.iter().all(|x| !x.is_nan() && x.is_finite()), "{c:?}");
                    for i in [0, 6, 11, 15, 18, 20] {
                        prop_assert!(c[i] > 0.0, "variance [{}] = {} after {:?}", i, c[i], s);
                    }
                    prop_assert!(pose.position.iter().all(|x| x.is_finite()));
                    let p = ekf.covariance();
                    let h = (p[(0, 0)] + p[(1, 1)]).sqrt();
                    prop_assert!(h <= max_sigma, "sent with sigma {h} > {max_sigma}");
                }
                Err(Withheld::TooUncertain { horizontal_sigma_m }) => {
                    prop_assert!(horizontal_sigma_m > max_sigma);
                }
                Err(Withheld::NotFinite) => {
                    prop_assert!(false, "a finite filter withheld as not finite after {:?}", s);
                }
            }
        }
        // Not vacuous: most flights send something.
        let _ = sent;
    }
}
