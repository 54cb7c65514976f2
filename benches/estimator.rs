//! Estimator cost per IMU sample (mechanization + covariance prediction), the navigator's whole
//! per-sample work (that, the measurement-time state history, the periodicity detector's window;
//! no network) and a GNSS update.
//! Run: `cargo bench --bench estimator`. Targets (issue 2): ≤ 5 µs per IMU sample, single thread.

use criterion::{criterion_group, criterion_main, Criterion};
use mqnav::earth::{Geodetic, Origin};
use mqnav::frames::{Euler, ImuSample, Vec3};
use mqnav::nav::aiding::{fuse, gnss::Position};
use mqnav::nav::ekf::{Ekf, InitialSigma};
use mqnav::nav::ins::NavState;
use std::hint::black_box;

fn filter() -> Ekf {
    let st = NavState {
        t: 0.0,
        pos: Geodetic::from_degrees(32.77, 35.02, 20.0),
        v_n: Vec3::new(3.0, -2.0, 0.1),
        q: Euler {
            roll: 0.1,
            pitch: -0.15,
            yaw: 2.0,
        }
        .to_quat(),
        b_a: Vec3::zeros(),
        b_g: Vec3::zeros(),
    };
    let sig = InitialSigma {
        pos: Vec3::repeat(1.0),
        vel: Vec3::repeat(0.3),
        att: Vec3::repeat(0.05),
        accel_bias: Vec3::repeat(0.5),
        gyro_bias: Vec3::repeat(0.02),
    };
    let noise = mqnav::nav::config::ImuSpec::default().process_noise();
    Ekf::new(st, &sig, noise)
}

/// Sample k of a gently manoeuvring flight at 120 Hz.
fn sample(k: u64) -> ImuSample {
    let t = k as f64 / 120.0;
    ImuSample {
        t,
        f_b: Vec3::new(0.3 * (t).sin(), -0.2, -9.8),
        w_b: Vec3::new(0.1 * (2.0 * t).sin(), 0.05, 0.2 * (0.5 * t).cos()),
    }
}

fn bench(c: &mut Criterion) {
    c.bench_function(
        "propagate (mechanization + predict), one 120-Hz sample",
        |b| {
            let mut ekf = filter();
            let mut k = 0u64;
            b.iter(|| {
                k += 1;
                black_box(ekf.propagate(black_box(&sample(k)))).ok();
            })
        },
    );
    c.bench_function(
        "navigator, one 120-Hz sample (propagate + state history + window; no network)",
        |b| {
            let mut nav = mqnav::nav::navigator::Navigator::new(
                Default::default(),
                Default::default(),
                Origin::protocol_default(),
                None,
                None,
            );
            nav.initialise(*filter().state());
            let mut k = 0u64;
            b.iter(|| {
                k += 1;
                nav.on_imu(black_box(&sample(k)));
            })
        },
    );
    c.bench_function("GNSS position update (3-D, Joseph form, gated)", |b| {
        let mut ekf = filter();
        let o = Origin::protocol_default();
        let r = nalgebra::Matrix3::from_diagonal(&Vec3::new(9.0, 9.0, 25.0));
        b.iter(|| {
            let z = o.to_geodetic(&Vec3::new(1.0, -1.0, 0.5));
            let m = Position {
                z: black_box(z),
                r,
                gate: Some(16.27),
            };
            black_box(fuse(&mut ekf, &m));
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
