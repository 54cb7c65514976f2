//! The `frames` target: bytes off the link → framing → `Companion::handle_frame` with its timers,
//! transmissions, events and health.

use super::{check_health, check_outgoing, flight, frame, reseal_crcs, run_timers, Flight, Sent};
use crate::engine::Rng;
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::config::DaemonConfig;
use mqnav::mavlink::decode::ImuSource;
use mqnav::mavlink::tlog::{self, FrameError, FrameVersion};
use mqnav::mavlink::transmit::Signing;

fn frames_config(mode: u8) -> DaemonConfig {
    let mut c = DaemonConfig::default();
    c.autopilot.ekf_source_switching = true;
    match mode & 3 {
        1 => c.output.odometry = true,
        2 => c.input.imu_source = ImuSource::HighresImu,
        3 => {
            c.link.signing_key_file = Some("/nonexistent/key".into());
            c.link.require_signed = true;
        }
        _ => {}
    }
    c
}

/// Input: one mode byte (bits 0–1: configuration; bit 2: frame with the `mavlink` crate's own
/// reader instead of `tlog::parse_frame`), then the bytes of the link. With `parse_frame`, each
/// frame advances the host clock by 0.1 ms and each byte that is no frame by 5 ms, so that
/// mutations move the host clock too.
pub(super) fn run(data: &[u8]) -> Result<(), String> {
    frames_companion(data).map(|_| ())
}

/// [`run`], returning the companion at the end (the tests check that seeds reach the
/// navigator and its output).
pub fn frames_companion(data: &[u8]) -> Result<Option<Companion>, String> {
    let Some((&mode, body)) = data.split_first() else {
        return Ok(None);
    };
    let mut c = Companion::new(frames_config(mode), None);
    if mode & 3 == 3 {
        // The key the configuration names: what goes out is signed.
        c = c.with_signing(Signing {
            key: [0x5a; 32],
            link_id: 0,
        });
    }
    let mut now = 0.0f64;
    let mut fed = 0u64;
    let mut next_health = 1.0f64;
    let mut seq = 0u8;
    let mut step = |c: &mut Companion, now: f64, raw: Option<&mavlink::MAVLinkMessageRaw>| {
        if let Some(raw) = raw {
            c.handle_frame(now, raw);
        }
        run_timers(c, now)?;
        if now >= next_health {
            check_health(c, now)?;
            next_health = now + 1.0;
        }
        check_outgoing(c, &mut seq)
    };
    if mode & 4 == 0 {
        let mut i = 0;
        while i < body.len() {
            match tlog::parse_frame(&body[i..]) {
                Ok((f, n)) => {
                    ensure!(
                        n == f.bytes.len() && n <= tlog::MAX_FRAME_LEN,
                        "parse_frame length {n}"
                    );
                    ensure!(
                        body[i..i + n] == f.bytes[..],
                        "parse_frame bytes differ from the input"
                    );
                    i += n;
                    now += 1e-4;
                    fed += 1;
                    let raw = f.raw();
                    ensure!(
                        raw.message_id() == f.message_id && raw.sequence() == f.sequence,
                        "Frame::raw header differs: {:?}",
                        f
                    );
                    step(&mut c, now, Some(&raw))?;
                }
                Err(FrameError::Incomplete { .. }) if matches!(body[i], 0xFD | 0xFE) => {
                    // A torn frame at the end: a reader waits for more; nothing more comes.
                    i += 1;
                    now += 5e-3;
                    step(&mut c, now, None)?;
                }
                Err(_) => {
                    i += 1;
                    now += 5e-3;
                    step(&mut c, now, None)?;
                }
            }
        }
    } else {
        let mut reader = mavlink::MavlinkReader::new(body);
        let mut errors = 0;
        loop {
            match reader.read_any_raw_message::<MavMessage>() {
                Ok(raw) => {
                    now += 1e-3;
                    fed += 1;
                    step(&mut c, now, Some(&raw))?;
                }
                Err(mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => {
                    errors += 1;
                    ensure!(errors <= body.len() + 1, "the reader does not advance");
                }
            }
        }
    }
    ensure!(
        c.stats().frames == fed,
        "frames counted {} of {fed}",
        c.stats().frames
    );
    check_health(&mut c, now + 1.0)?;
    Ok(Some(c))
}

fn encode_link(mode: u8, msgs: &[Sent], v1_every: usize) -> Vec<u8> {
    let mut out = vec![mode];
    let mut host = 0.0;
    for (k, m) in msgs.iter().enumerate() {
        // Bytes that are no frame advance the host clock by 5 ms each.
        while host + 0.005 <= m.t {
            out.push(0);
            host += 0.005;
        }
        let v = if v1_every > 0 && k % v1_every == 0 {
            FrameVersion::V1
        } else {
            FrameVersion::V2
        };
        out.extend(frame(v, m));
    }
    out
}

pub fn seeds() -> Vec<Vec<u8>> {
    let f = Flight::default();
    let mut s = Vec::new();
    for mode in 0..4u8 {
        let fl = Flight {
            px4: mode == 2,
            ..f
        };
        s.push(encode_link(mode, &flight(&fl), 0));
    }
    // GNSS lost after 2 s, TIMESYNC requests, a reboot, MAVLink 1 frames among them.
    let lost = Flight {
        seconds: 6.0,
        gnss_until: Some(2.0),
        timesync_every: 33,
        ..f
    };
    s.push(encode_link(0, &flight(&lost), 0));
    let reboot = Flight {
        seconds: 4.0,
        reboot_at: Some(2.0),
        ..f
    };
    s.push(encode_link(1, &flight(&reboot), 0));
    s.push(encode_link(0, &flight(&f), 7));
    // The crate's reader path.
    s.push(encode_link(4, &flight(&f), 0));
    s
}

/// A flight whose fields are, here and there, NaN, ±∞, huge, zero or going backwards.
fn perturb(rng: &mut Rng, m: &mut MavMessage, last_us: &mut u64) {
    let p = 0.05;
    let nasty32 = |rng: &mut Rng, x: f32| rng.nasty(x as f64, p) as f32;
    let int = |rng: &mut Rng, x: i64| -> i64 {
        if rng.chance(p) {
            [
                0,
                -1,
                1,
                i32::MAX as i64,
                i32::MIN as i64,
                900_000_000,
                -900_000_000,
            ][rng.below(7)]
        } else {
            x
        }
    };
    let mut time = |rng: &mut Rng, t: u64| -> u64 {
        let t = if rng.chance(p) {
            match rng.below(5) {
                0 => t.saturating_sub(rng.below(5_000_000) as u64), // backwards
                1 => *last_us,                                      // repeated
                2 => u64::MAX >> rng.below(20),                     // huge
                3 => 0,
                _ => t + rng.below(60_000_000) as u64, // a gap
            }
        } else {
            t
        };
        *last_us = t;
        t
    };
    match m {
        MavMessage::RAW_IMU(r) => {
            r.time_usec = time(rng, r.time_usec);
            for v in [
                &mut r.xacc,
                &mut r.yacc,
                &mut r.zacc,
                &mut r.xgyro,
                &mut r.ygyro,
                &mut r.zgyro,
            ] {
                *v = int(rng, *v as i64) as i16;
            }
        }
        MavMessage::HIGHRES_IMU(r) => {
            r.time_usec = time(rng, r.time_usec);
            for v in [
                &mut r.xacc,
                &mut r.yacc,
                &mut r.zacc,
                &mut r.xgyro,
                &mut r.ygyro,
                &mut r.zgyro,
                &mut r.abs_pressure,
                &mut r.pressure_alt,
            ] {
                *v = nasty32(rng, *v);
            }
            if rng.chance(p) {
                r.fields_updated =
                    ap::HighresImuUpdatedFlags::from_bits_truncate(rng.below(1 << 13) as u16);
            }
        }
        MavMessage::SCALED_PRESSURE(b) => {
            b.press_abs = nasty32(rng, b.press_abs);
            b.time_boot_ms = int(rng, b.time_boot_ms as i64) as u32;
        }
        MavMessage::ATTITUDE(a) => {
            a.roll = nasty32(rng, a.roll);
            a.pitch = nasty32(rng, a.pitch);
            a.yaw = nasty32(rng, a.yaw);
        }
        MavMessage::GPS_RAW_INT(g) => {
            g.lat = int(rng, g.lat as i64) as i32;
            g.lon = int(rng, g.lon as i64) as i32;
            g.alt = int(rng, g.alt as i64) as i32;
            g.h_acc = int(rng, g.h_acc as i64) as u32;
            g.v_acc = int(rng, g.v_acc as i64) as u32;
            g.vel = int(rng, g.vel as i64) as u16;
            g.cog = int(rng, g.cog as i64) as u16;
            g.vel_acc = int(rng, g.vel_acc as i64) as u32;
            if rng.chance(p) {
                g.fix_type = ap::GpsFixType::GPS_FIX_TYPE_2D_FIX;
            }
        }
        MavMessage::GPS_GLOBAL_ORIGIN(o) => {
            o.latitude = int(rng, o.latitude as i64) as i32;
            o.longitude = int(rng, o.longitude as i64) as i32;
            o.altitude = int(rng, o.altitude as i64) as i32;
        }
        MavMessage::TIMESYNC(t) => {
            t.ts1 = int(rng, t.ts1);
        }
        _ => {}
    }
}

pub(super) fn generate(rng: &mut Rng) -> Vec<u8> {
    let f = Flight {
        seconds: rng.range(0.5, 6.0),
        gnss_until: rng.chance(0.3).then(|| rng.range(0.0, 4.0)),
        px4: rng.chance(0.3),
        timesync_every: if rng.chance(0.3) { 17 } else { 0 },
        reboot_at: rng.chance(0.2).then(|| rng.range(0.5, 4.0)),
        boot_s: if rng.chance(0.1) { 0.0 } else { 10.0 },
    };
    let mut msgs = flight(&f);
    let mut last = 0;
    for m in &mut msgs {
        perturb(rng, &mut m.msg, &mut last);
    }
    // Loss, duplication and reordering.
    if rng.chance(0.3) {
        let n = msgs.len();
        for _ in 0..rng.below(20) {
            let (a, b) = (rng.below(n), rng.below(n));
            let m = msgs[a].msg.clone();
            msgs[b].msg = m;
        }
    }
    let mode = if f.px4 { 2 } else { rng.below(8) as u8 & !2 };
    encode_link(mode, &msgs, if rng.chance(0.1) { 5 } else { 0 })
}

pub(super) fn fixup(b: &mut [u8]) {
    if b.len() > 1 {
        reseal_crcs(&mut b[1..]);
    }
}
