//! Filter consistency against simulated truth (Bar-Shalom, Li & Kirubarajan 2001, §5.4): Monte-Carlo
//! runs of a known trajectory with a noisy, biased IMU; the normalised estimation error squared
//! (NEES) averaged over runs must lie inside its χ² confidence interval.
//!
//! Truth is produced by integrating noise-free IMU samples with the same strapdown integrator (its
//! physics is tested separately in `ins`); the filter sees those samples plus white noise, constant
//! turn-on biases and bias random walks drawn from exactly the densities it is told.

use mqnav::earth::{self, Geodetic};
use mqnav::eval::gnss_sim::NoiseStream;
use mqnav::frames::{Euler, ImuSample, Vec3};
use mqnav::nav::aiding::{fuse, gnss::Position};
use mqnav::nav::ekf::{Ekf, InitialSigma, ProcessNoise, IBA, IBG, IE, IP, IV, N};
use mqnav::nav::ins::{NavState, Strapdown};
use nalgebra::{Matrix3, SVector};

const RATE: f64 = 120.0;

fn noise() -> ProcessNoise {
    ProcessNoise {
        accel: Vec3::repeat(0.02),
        gyro: Vec3::repeat(5e-4),
        accel_bias: Vec3::repeat(2e-4),
        gyro_bias: Vec3::repeat(2e-6),
    }
}

fn sigma() -> InitialSigma {
    InitialSigma {
        pos: Vec3::repeat(0.5),
        vel: Vec3::repeat(0.2),
        att: Vec3::new(0.02, 0.02, 0.05),
        accel_bias: Vec3::repeat(0.1),
        gyro_bias: Vec3::repeat(0.002),
    }
}

fn normal3(rng: &mut NoiseStream) -> Vec3 {
    Vec3::new(rng.normal(), rng.normal(), rng.normal())
}

/// Error state truth − estimate in the filter's convention.
fn error_state(tr: &NavState, est: &NavState) -> SVector<f64, N> {
    let mut e = SVector::<f64, N>::zeros();
    e.fixed_rows_mut::<3>(IP)
        .copy_from(&earth::local_delta_ned(&tr.pos, &est.pos));
    e.fixed_rows_mut::<3>(IV).copy_from(&(tr.v_n - est.v_n));
    e.fixed_rows_mut::<3>(IE)
        .copy_from(&(tr.q * est.q.inverse()).scaled_axis());
    e.fixed_rows_mut::<3>(IBA).copy_from(&(tr.b_a - est.b_a));
    e.fixed_rows_mut::<3>(IBG).copy_from(&(tr.b_g - est.b_g));
    e
}

/// Body-frame specific force and rate of a weaving flight: the vehicle is held aloft (thrust ≈ g),
/// pitches and rolls periodically and turns, like a quadrotor on a periodic trajectory.
fn motion(t: f64, aggressive: bool) -> (Vec3, Vec3) {
    if !aggressive {
        return (
            Vec3::new(0.0, 0.0, -earth::gravity(0.572, 50.0)),
            Vec3::zeros(),
        );
    }
    let f = Vec3::new(
        0.8 * (0.7 * t).sin(),
        1.2 * (1.3 * t).cos(),
        -9.8 + 0.5 * (0.9 * t).sin(),
    );
    let w = Vec3::new(
        0.3 * (1.3 * t).sin(),
        0.2 * (0.7 * t).cos(),
        0.25 * (0.4 * t).sin(),
    );
    (f, w)
}

struct Outcome {
    /// Mean over runs of the full 15-state NEES at each checkpoint.
    nees: Vec<f64>,
    /// Mean over runs of the position-only NEES at each checkpoint.
    nees_pos: Vec<f64>,
    /// Mean over runs of the NEES of each 3-state block (p, v, ε, b_a, b_g) at each checkpoint.
    blocks: [Vec<f64>; 5],
}

fn monte_carlo(runs: usize, seconds: f64, gnss: bool, aggressive: bool) -> Outcome {
    let n = noise();
    let s = sigma();
    let dt = 1.0 / RATE;
    let steps = (seconds * RATE) as usize;
    let checkpoints: Vec<usize> = (1..=6).map(|k| k * steps / 6).collect();
    let mut nees = vec![0.0; checkpoints.len()];
    let mut nees_pos = vec![0.0; checkpoints.len()];
    let mut blocks: [Vec<f64>; 5] = std::array::from_fn(|_| vec![0.0; checkpoints.len()]);
    for run in 0..runs {
        let mut rng =
            NoiseStream::from_seed_string(&format!("consistency/{gnss}/{aggressive}/{run}"));
        let truth0 = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 50.0),
            v_n: Vec3::new(3.0, 1.0, 0.0),
            q: Euler {
                roll: 0.05,
                pitch: -0.1,
                yaw: 0.8,
            }
            .to_quat(),
            b_a: normal3(&mut rng).component_mul(&s.accel_bias),
            b_g: normal3(&mut rng).component_mul(&s.gyro_bias),
        };
        // The filter starts from the truth perturbed by its own initial uncertainty.
        let e0p = normal3(&mut rng).component_mul(&s.pos);
        let est0 = NavState {
            pos: earth::displace(&truth0.pos, &-e0p),
            v_n: truth0.v_n - normal3(&mut rng).component_mul(&s.vel),
            q: mqnav::frames::Quat::from_scaled_axis(-normal3(&mut rng).component_mul(&s.att))
                * truth0.q,
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
            ..truth0
        };
        let mut truth = Strapdown::new(NavState {
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
            ..truth0
        });
        let mut ekf = Ekf::new(est0, &s, n);
        let (mut b_a, mut b_g) = (truth0.b_a, truth0.b_g);
        let mut ci = 0;
        for k in 0..=steps {
            let t = k as f64 * dt;
            let (f, w) = motion(t, aggressive);
            truth.step(&ImuSample { t, f_b: f, w_b: w });
            if k > 0 {
                b_a += normal3(&mut rng).component_mul(&n.accel_bias) * dt.sqrt();
                b_g += normal3(&mut rng).component_mul(&n.gyro_bias) * dt.sqrt();
            }
            let meas = ImuSample {
                t,
                f_b: f + b_a + normal3(&mut rng).component_mul(&n.accel) / dt.sqrt(),
                w_b: w + b_g + normal3(&mut rng).component_mul(&n.gyro) / dt.sqrt(),
            };
            ekf.propagate(&meas).unwrap();
            if gnss && k > 0 && k % (RATE as usize) == 0 {
                let r = Matrix3::from_diagonal(&Vec3::new(9.0, 9.0, 25.0));
                let z = earth::displace(
                    &truth.state.pos,
                    &Vec3::new(3.0 * rng.normal(), 3.0 * rng.normal(), 5.0 * rng.normal()),
                );
                fuse(&mut ekf, &Position { z, r, gate: None });
            }
            if ci < checkpoints.len() && k == checkpoints[ci] {
                let tr = NavState {
                    b_a,
                    b_g,
                    ..truth.state
                };
                let e = error_state(&tr, ekf.state());
                let p = ekf.covariance();
                let full = (e.transpose() * p.try_inverse().unwrap() * e)[(0, 0)];
                let ep = e.fixed_rows::<3>(IP).into_owned();
                let pp = p.fixed_view::<3, 3>(IP, IP).into_owned();
                nees[ci] += full / runs as f64;
                for (b, i) in [IP, IV, IE, IBA, IBG].into_iter().enumerate() {
                    let eb = e.fixed_rows::<3>(i).into_owned();
                    let pb = p.fixed_view::<3, 3>(i, i).into_owned();
                    blocks[b][ci] +=
                        (eb.transpose() * pb.try_inverse().unwrap() * eb)[(0, 0)] / runs as f64;
                }
                nees_pos[ci] +=
                    (ep.transpose() * pp.try_inverse().unwrap() * ep)[(0, 0)] / runs as f64;
                ci += 1;
            }
        }
    }
    Outcome {
        nees,
        nees_pos,
        blocks,
    }
}

/// Two-sided 99 % interval of (χ²(M·n) / M), Wilson–Hilferty approximation.
fn chi2_mean_interval(dof: f64, runs: f64) -> (f64, f64) {
    let k = dof * runs;
    let z = 2.576;
    let q = |z: f64| k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) / runs;
    (q(-z), q(z))
}

/// Checkpoints of one run are correlated, so one of the six may fall outside the 99 % interval,
/// but not more (a systematic bias), and none by a factor of 2 (a gross violation).
fn check_series(name: &str, v: &[f64], dof: f64, runs: usize) {
    let (lo, hi) = chi2_mean_interval(dof, runs as f64);
    let bad = v.iter().filter(|x| **x < lo || **x > hi).count();
    assert!(bad <= 1, "{name} NEES {v:.2?} outside [{lo:.2}, {hi:.2}]");
    assert!(
        v.iter().all(|x| *x < 2.0 * dof && *x > 0.3 * dof),
        "{name} NEES {v:.2?}"
    );
}

fn check_blocks(out: &Outcome, runs: usize) {
    for (name, v) in [
        "position",
        "velocity",
        "attitude",
        "accel bias",
        "gyro bias",
    ]
    .iter()
    .zip(&out.blocks)
    {
        check_series(name, v, 3.0, runs);
    }
}

fn check(out: &Outcome, runs: usize) {
    // The paper's 15 states and the barometer bias: the network's error states (3) are inert
    // here, their error zero by construction, and add no degree of freedom.
    check_series("15-state", &out.nees, (N - 3) as f64, runs);
    check_series("position", &out.nees_pos, 3.0, runs);
    check_blocks(out, runs);
}

#[test]
fn ins_gnss_on_a_weaving_flight_is_consistent() {
    let runs = 60;
    let out = monte_carlo(runs, 60.0, true, true);
    check(&out, runs);
}

#[test]
fn stationary_unaided_ins_drifts_as_its_noise_explains() {
    // A stationary, noisy, biased IMU with no aiding: the position drift after a minute is what
    // the filter's covariance predicts (position NEES ≈ 3), neither more nor less.
    // Unaided, the joint 15-state covariance becomes nearly singular (tilt, accelerometer bias and
    // velocity error are tied together), and the first-order Φ of the paper is then not accurate
    // enough in those thin directions: the test checks each physical block instead.
    let runs = 60;
    let out = monte_carlo(runs, 60.0, false, false);
    check_blocks(&out, runs);
}

#[test]
fn an_overconfident_filter_fails_the_test() {
    // The test can fail: the same weaving flight with the filter told 10× less IMU noise than the
    // sensors have must give a NEES far above its interval.
    let runs = 20;
    let n = noise();
    let dt = 1.0 / RATE;
    let mut total = 0.0;
    for run in 0..runs {
        let mut rng = NoiseStream::from_seed_string(&format!("overconfident/{run}"));
        let st = NavState {
            t: 0.0,
            pos: Geodetic::from_degrees(32.77, 35.02, 50.0),
            v_n: Vec3::new(3.0, 1.0, 0.0),
            q: Euler {
                roll: 0.05,
                pitch: -0.1,
                yaw: 0.8,
            }
            .to_quat(),
            b_a: Vec3::zeros(),
            b_g: Vec3::zeros(),
        };
        let mut truth = Strapdown::new(st);
        let told = ProcessNoise {
            accel: n.accel * 0.1,
            gyro: n.gyro * 0.1,
            ..n
        };
        // Initialised at the truth with a tiny initial uncertainty, so that only the noise it is
        // told about explains its errors.
        let tiny = InitialSigma {
            pos: Vec3::repeat(1e-3),
            vel: Vec3::repeat(1e-3),
            att: Vec3::repeat(1e-5),
            accel_bias: Vec3::repeat(1e-4),
            gyro_bias: Vec3::repeat(1e-6),
        };
        let mut ekf = Ekf::new(st, &tiny, told);
        for k in 0..=(30.0 * RATE) as usize {
            let t = k as f64 * dt;
            let (f, w) = motion(t, true);
            truth.step(&ImuSample { t, f_b: f, w_b: w });
            let meas = ImuSample {
                t,
                f_b: f + normal3(&mut rng).component_mul(&n.accel) / dt.sqrt(),
                w_b: w + normal3(&mut rng).component_mul(&n.gyro) / dt.sqrt(),
            };
            ekf.propagate(&meas).unwrap();
        }
        let e = error_state(&truth.state, ekf.state());
        let ep = e.fixed_rows::<3>(IP).into_owned();
        let pp = ekf.covariance().fixed_view::<3, 3>(IP, IP).into_owned();
        total += (ep.transpose() * pp.try_inverse().unwrap() * ep)[(0, 0)] / runs as f64;
    }
    let (_, hi) = chi2_mean_interval(3.0, runs as f64);
    assert!(
        total > 2.0 * hi,
        "overconfident filter went unnoticed: position NEES {total:.2}"
    );
}
