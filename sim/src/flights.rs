//! Synthetic flights for tests (of this crate, the harness and the library).

use mqnav::dataset::{FlightPath, ImuStream, LoadReport, Platform, Trajectory};
use mqnav::frames::{Euler, ImuSample, RefSample, Vec3};

/// A synthetic path: 20 s flying north at 2 m/s, level, heading 30°; IMU at rest-like values.
pub fn synthetic_path(with_attitude: bool) -> FlightPath {
    let att = with_attitude.then_some(Euler {
        roll: 0.0,
        pitch: 0.0,
        yaw: 30f64.to_radians(),
    });
    let reference = (0..=200)
        .map(|i| RefSample {
            t: i as f64 * 0.1,
            p_n: Vec3::new(2.0 * i as f64 * 0.1, 0.0, 0.0),
            att,
        })
        .collect();
    let n = 20 * 120 + 1;
    let samples = (0..n)
        .map(|k| ImuSample {
            t: k as f64 / 120.0,
            f_b: Vec3::new(0.01, -0.02, -9.8),
            w_b: Vec3::new(0.0, 0.0, 0.01),
        })
        .collect();
    FlightPath {
        dataset: "synthetic".into(),
        platform: Platform::Quadrotor,
        name: "Horizontal/path_0".into(),
        session: None,
        trajectory: Trajectory::Pts,
        reference,
        imus: vec![ImuStream {
            id: 1,
            file: "IMU_1.csv".into(),
            samples,
            ahrs_yaw: with_attitude.then(|| vec![0.5; n]),
            lag_s: 0.0,
            lag_score: 1.0,
            report: LoadReport::default(),
        }],
        lag_s: 0.0,
    }
}

/// Level flight at constant velocity (`speed` m/s towards `yaw`, rad from north, 2 m up) for
/// `secs` s, with an IMU that measures exactly that motion: gravity in the body frame, no turn
/// (earth rate and transport rate, below 1e-4 rad/s, are left out). Reference attitude and an
/// AHRS yaw are given. The sample rate is the networks' (120 Hz), the reference at 10 Hz.
pub fn level_flight(speed: f64, yaw: f64, secs: f64) -> FlightPath {
    let origin = mqnav::earth::Origin::protocol_default();
    let g = mqnav::earth::gravity(origin.geo.lat, 2.0);
    let att = Euler {
        roll: 0.0,
        pitch: 0.0,
        yaw,
    };
    let f_b = att.to_quat().inverse() * Vec3::new(0.0, 0.0, -g);
    let v = Vec3::new(speed * yaw.cos(), speed * yaw.sin(), 0.0);
    let reference = (0..=(secs * 10.0).round() as usize)
        .map(|i| {
            let t = i as f64 * 0.1;
            RefSample {
                t,
                p_n: v * t + Vec3::new(0.0, 0.0, -2.0),
                att: Some(att),
            }
        })
        .collect();
    let rate = mqnav::mqn::window::RATE_HZ;
    let n = (secs * rate).round() as usize + 1;
    let samples = (0..n)
        .map(|k| ImuSample {
            t: k as f64 / rate,
            f_b,
            w_b: Vec3::zeros(),
        })
        .collect();
    FlightPath {
        dataset: "synthetic".into(),
        platform: Platform::Quadrotor,
        name: "StraightLine/level".into(),
        session: None,
        trajectory: Trajectory::StraightLine,
        reference,
        imus: vec![ImuStream {
            id: 1,
            file: "IMU_1.csv".into(),
            samples,
            ahrs_yaw: Some(vec![yaw; n]),
            lag_s: 0.0,
            lag_score: 1.0,
            report: LoadReport::default(),
        }],
        lag_s: 0.0,
    }
}

/// [`level_flight`] at 3 m/s towards 0.6 rad as a recording with a 5-Hz receiver of PROTOCOL.md's
/// noise (draw 0): what a flight controller streams to a companion, for the benches and tests.
pub fn level_recording(secs: f64) -> crate::recording::Recording {
    let gnss = mqnav::nav::aiding::gnss::GnssModel {
        rate_hz: 5.0,
        ..Default::default()
    };
    crate::recording::Recording::new(&level_flight(3.0, 0.6, secs), 0, &gnss, 0)
        .expect("a level flight is a valid recording")
}

/// [`level_flight`] as a replay with a receiver at 5 Hz that states 1 m horizontally and 2 m
/// vertically but reports exact positions, so that tolerances measure the companion, not one
/// draw of the receiver's noise.
pub fn exact_level_flight(speed: f64, yaw: f64, secs: f64) -> crate::recording::Recording {
    let gnss = mqnav::nav::aiding::gnss::GnssModel {
        rate_hz: 5.0,
        sigma_h_m: 1.0,
        sigma_v_m: 2.0,
    };
    let mut rec = crate::recording::Recording::new(&level_flight(speed, yaw, secs), 0, &gnss, 0)
        .expect("a level flight is replayable");
    for i in 0..rec.fixes.len() {
        rec.fixes[i].p_n = rec
            .position(rec.fixes[i].t)
            .expect("fixes lie inside the reference");
    }
    rec
}
