//! The simulated autopilot's encoders against the companion's decoder.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mqnav::earth::Geodetic;
use mqnav::frames::Vec3;
use mqnav::mavlink::decode::{GnssReading, Input, InputConfig, InputDecoder};
use mqnav::mavlink::imu_stream::from_scaled_imu;
use mqnav_sim::encode::{gps_raw_int, scaled_pressure, to_scaled_imu};

fn autopilot_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
        autopilot: ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavtype: ap::MavType::MAV_TYPE_QUADROTOR,
        ..Default::default()
    })
}

#[test]
fn the_simulated_autopilots_encoders_invert_the_decoder() {
    let mut d = InputDecoder::new(InputConfig::default());
    d.on_message(1, 1, &autopilot_heartbeat());
    let r = GnssReading {
        pos: Geodetic::from_degrees(32.77, 35.02, 212.5),
        h_acc: 1.7,
        v_acc: 2.9,
        vel_n: Some(Vec3::new(-3.0, 4.0, 0.0)),
        vel_acc: Some(0.25),
    };
    match &d.on_message(1, 1, &gps_raw_int(0, &r))[..] {
        [Input::Gnss { fix: g, .. }] => {
            assert!((g.pos.lat - r.pos.lat).abs() < 1e-9 && (g.pos.h - r.pos.h).abs() < 1e-3);
            assert!((g.h_acc - 1.7).abs() < 1e-9 && (g.v_acc - 2.9).abs() < 1e-9);
            let v = g.vel_n.unwrap();
            assert!((v - Vec3::new(-3.0, 4.0, 0.0)).norm() < 0.01, "{v:?}");
            assert_eq!(g.vel_acc, Some(0.25));
        }
        other => panic!("{other:?}"),
    }
    let (f, w) = (Vec3::new(0.5, -0.2, -9.8), Vec3::new(0.1, -0.05, 0.3));
    let (a, g) = to_scaled_imu(&f, &w);
    let (f2, w2) = from_scaled_imu(a, g);
    assert!((f2 - f).norm() < 0.01 && (w2 - w).norm() < 0.001);
    assert_eq!(
        to_scaled_imu(&Vec3::repeat(1e9), &Vec3::zeros()).0,
        [i16::MAX; 3]
    );
}

#[test]
fn the_simulated_barometer_reads_back_as_its_pressure_altitude() {
    let mut d = InputDecoder::new(InputConfig::default());
    d.on_message(1, 1, &autopilot_heartbeat());
    for alt in [-50.0, 0.0, 212.5, 2500.0] {
        match &d.on_message(1, 1, &scaled_pressure(12_345, alt))[..] {
            // f32 hPa: 0.1 m at sea level.
            [Input::Baro { raw_t, alt_m }] => {
                assert!(
                    (raw_t - 12.345).abs() < 1e-9 && (alt_m - alt).abs() < 0.1,
                    "{alt_m}"
                )
            }
            other => panic!("{other:?}"),
        }
    }
}
