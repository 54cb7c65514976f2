//! The sans-IO core's own cost: a simulated ArduPilot stream (RAW_IMU 120 Hz, ATTITUDE 10 Hz,
//! GPS_RAW_INT 5 Hz) fed as frames to `Companion::handle_frame`, with its timeouts run as the daemon runs them;
//! the time of each frame that produces a pose, until that pose is framed. `cargo run --release --example core_timing`.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader};
use mqnav::mavlink::companion::Companion;
use std::time::Instant;
fn frame(seq: u8, m: &MavMessage) -> MAVLinkMessageRaw {
    let mut r = MAVLinkV2MessageRaw::new();
    r.serialize_message(
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        },
        m,
    );
    MAVLinkMessageRaw::V2(r)
}
fn main() {
    let mut c = Companion::new(Default::default(), None);
    let hb = MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
        autopilot: ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        ..Default::default()
    });
    c.handle_frame(0.0, &frame(0, &hb));
    c.handle_frame(
        0.0,
        &frame(
            1,
            &MavMessage::GPS_GLOBAL_ORIGIN(ap::GPS_GLOBAL_ORIGIN_DATA {
                latitude: 327700000,
                longitude: 350200000,
                altitude: 0,
                time_usec: 0,
            }),
        ),
    );
    let mut times = vec![];
    for k in 0..12000u64 {
        let t_us = 1_000_000 + (k as f64 * 1e6 / 120.0).round() as u64;
        let mut msgs = vec![MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
            time_usec: t_us,
            zacc: -999,
            ..Default::default()
        })];
        if k % 12 == 0 {
            msgs.push(MavMessage::ATTITUDE(ap::ATTITUDE_DATA {
                time_boot_ms: (t_us / 1000) as u32,
                ..Default::default()
            }));
        }
        if k % 24 == 0 {
            msgs.push(MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
                lat: 327700000,
                lon: 350200000,
                fix_type: ap::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                h_acc: 1000,
                v_acc: 2000,
                eph: u16::MAX,
                epv: u16::MAX,
                ..Default::default()
            }));
        }
        for m in msgs.iter().rev() {
            let f = frame(k as u8, m);
            let now = k as f64 / 120.0;
            let t0 = Instant::now();
            c.handle_frame(now, &f);
            let mut pose = false;
            while let Some(t) = c.poll_transmit() {
                pose |= t.is_pose();
            }
            let dt = t0.elapsed().as_secs_f64() * 1e6;
            if pose {
                times.push(dt);
            }
            // The deferred network update and the periodic duties, off the pose's path.
            if c.poll_timeout().is_some_and(|t| t <= now) {
                c.handle_timeout(now);
            }
            while c.poll_transmit().is_some() {}
            while c.poll_event().is_some() {}
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{} poses; core time per pose-producing frame: median {:.1} µs p99 {:.1} µs",
        times.len(),
        times[times.len() / 2],
        times[times.len() * 99 / 100]
    );
}
