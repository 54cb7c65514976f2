//! The fuzz targets. Each returns `Err` for a broken invariant; a panic is caught by the engine.

use crate::engine::{Rng, Target};
use crate::sim::{self, Flight};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::config::Validate as _;
use mqnav::earth::Origin;
use mqnav::frames::{Euler, ImuSample, Vec3};
use mqnav::mavlink::companion::{Companion, Event};
use mqnav::mavlink::config::DaemonConfig;
use mqnav::mavlink::decode::ImuSource;
use mqnav::mavlink::health::Health;
use mqnav::mavlink::pose::{OutputBuilder, OutputConfig, Withheld};
use mqnav::mavlink::tlog::{self, FrameError, FrameVersion, TlogReader, TlogWriter};
use mqnav::mavlink::transmit::Signing;
use mqnav::mqn::model::Prediction;
use mqnav::mqn::window::WINDOW;
use mqnav::nav::aiding::gnss::GnssFix;
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::ekf::Ekf;
use mqnav::nav::ins::NavState;
use mqnav::nav::navigator::{NavigatorConfig, NetworkUse, PoseView, Regressor, UpdateModel};
use std::sync::{Arc, Mutex};

pub fn all() -> Vec<Target> {
    vec![
        Target {
            name: "frames",
            about: "bytes off the link → framing → Companion::handle_frame with poll_timeout/handle_timeout, poll_transmit, poll_event, health",
            run: run_frames,
            seeds: seeds_frames,
            generate: Some(generate_frames),
            fixup: Some(fixup_frames),
        },
        Target {
            name: "config",
            about: "YAML → config::from_yaml_str::<DaemonConfig> → validate (→ a short flight when valid)",
            run: run_config,
            seeds: seeds_config,
            generate: Some(generate_config),
            fixup: None,
        },
        Target {
            name: "model-metadata",
            about: "model metadata JSON → Model::load (parse and validate; the ONNX beside it is empty)",
            run: run_metadata,
            seeds: seeds_metadata,
            generate: Some(generate_metadata),
            fixup: None,
        },
        Target {
            name: "tlog",
            about: "bytes → TlogReader (whole and in random chunks)",
            run: run_tlog,
            seeds: seeds_tlog,
            generate: None,
            fixup: Some(fixup_tlog),
        },
        Target {
            name: "navigator",
            about: "op sequences → Navigator on_imu / on_gnss / on_heading / imu_gap / run_network (+ OutputBuilder)",
            run: run_navigator,
            seeds: seeds_navigator,
            generate: Some(generate_navigator),
            fixup: None,
        },
    ]
}

pub fn by_name(name: &str) -> Option<Target> {
    all().into_iter().find(|t| t.name == name)
}

macro_rules! ensure {
    ($cond:expr, $($fmt:tt)*) => {
        if !$cond {
            return Err(format!($($fmt)*));
        }
    };
}

// ---------------------------------------------------------------- outgoing messages (shared)

const DIAG: [usize; 6] = [0, 6, 11, 15, 18, 20];

/// The pose covariance as the autopilot reads it: finite, positive variances.
fn check_cov21(what: &str, c: &[f32; 21]) -> Result<(), String> {
    ensure!(
        c.iter().all(|x| x.is_finite()),
        "{what}: covariance not finite: {c:?}"
    );
    for i in DIAG {
        ensure!(c[i] > 0.0, "{what}: variance [{i}] = {} not positive", c[i]);
    }
    Ok(())
}

/// The duties due by `now`, as the daemon runs them: one call does all that is due.
fn run_timers(c: &mut Companion, now: f64) -> Result<(), String> {
    if let Some(t) = c.poll_timeout().filter(|t| *t <= now) {
        c.handle_timeout(now);
        let next = c.poll_timeout();
        ensure!(
            next.is_none_or(|n| n > now),
            "the timeout due at {t} is still due at {next:?} after handle_timeout({now})"
        );
    }
    Ok(())
}

/// What the daemon sends must be what the autopilot can use: whole MAVLink 2 frames from our
/// component, numbered in order, that read back; its events must be sound.
fn check_outgoing(c: &mut Companion, next_seq: &mut u8) -> Result<(), String> {
    while let Some(ev) = c.poll_event() {
        match ev {
            Event::Health(h) => check_health_line(&h)?,
            Event::LinkSilent { silent_s, .. } => {
                ensure!(
                    silent_s.is_finite() && silent_s >= 0.0,
                    "silent for {silent_s} s"
                )
            }
            _ => {}
        }
    }
    while let Some(t) = c.poll_transmit() {
        ensure!(
            t.sequence() == *next_seq,
            "sequence {} after {}",
            t.sequence(),
            next_seq.wrapping_sub(1)
        );
        *next_seq = next_seq.wrapping_add(1);
        let (f, n) =
            tlog::parse_frame(t.bytes()).map_err(|e| format!("{t:?} does not frame: {e:?}"))?;
        ensure!(
            n == t.bytes().len() && f.component_id == mqnav::mavlink::encode::COMPONENT_ID,
            "{t:?}: frame of {n} bytes from component {}",
            f.component_id
        );
        let m = t
            .decode()
            .map_err(|e| format!("{t:?} does not decode: {e}"))?;
        match &m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                ensure!(
                    [v.x, v.y, v.z, v.roll, v.pitch, v.yaw]
                        .iter()
                        .all(|x| x.is_finite()),
                    "VISION_POSITION_ESTIMATE not finite: {v:?}"
                );
                check_cov21("VISION_POSITION_ESTIMATE", &v.covariance)?;
            }
            MavMessage::ODOMETRY(o) => {
                ensure!(
                    [o.x, o.y, o.z, o.vx, o.vy, o.vz]
                        .iter()
                        .all(|x| x.is_finite())
                        && o.q.iter().all(|x| x.is_finite()),
                    "ODOMETRY not finite: {o:?}"
                );
                check_cov21("ODOMETRY pose", &o.pose_covariance)?;
                ensure!(
                    o.velocity_covariance.iter().all(|x| x.is_finite()),
                    "ODOMETRY velocity covariance not finite: {o:?}"
                );
            }
            MavMessage::COMMAND_LONG(k) => ensure!(
                [k.param1, k.param2].iter().all(|x| x.is_finite()),
                "COMMAND_LONG with non-finite parameters: {k:?}"
            ),
            _ => {}
        }
    }
    Ok(())
}

fn check_health(c: &mut Companion, now: f64) -> Result<(), String> {
    check_health_line(&c.health(now))
}

fn check_health_line(h: &Health) -> Result<(), String> {
    let line = h.to_string();
    ensure!(
        [h.imu_hz, h.gnss_hz, h.pose_hz]
            .iter()
            .all(|x| x.is_finite() && *x >= 0.0),
        "health rates: {line}"
    );
    ensure!(
        h.horizontal_sigma_m.is_none_or(|s| !s.is_nan() && s >= 0.0),
        "health sigma: {line}"
    );
    ensure!(h.nis.is_none_or(|x| !x.is_nan()), "health NIS: {line}");
    Ok(())
}

// ---------------------------------------------------------------- frames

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
fn run_frames(data: &[u8]) -> Result<(), String> {
    frames_companion(data).map(|_| ())
}

/// [`run_frames`], returning the companion at the end (the tests check that seeds reach the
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

fn encode_link(mode: u8, msgs: &[(f64, MavMessage)], v1_every: usize) -> Vec<u8> {
    let mut out = vec![mode];
    let mut host = 0.0;
    for (k, (t, m)) in msgs.iter().enumerate() {
        // Bytes that are no frame advance the host clock by 5 ms each.
        while host + 0.005 <= *t {
            out.push(0);
            host += 0.005;
        }
        let v = if v1_every > 0 && k % v1_every == 0 {
            FrameVersion::V1
        } else {
            FrameVersion::V2
        };
        out.extend(sim::frame(v, k as u8, m));
    }
    out
}

pub fn seeds_frames() -> Vec<Vec<u8>> {
    let f = Flight::default();
    let mut s = Vec::new();
    for mode in 0..4u8 {
        let fl = Flight {
            px4: mode == 2,
            ..f
        };
        s.push(encode_link(mode, &sim::messages(&fl), 0));
    }
    // GNSS lost after 2 s, TIMESYNC requests, a reboot, MAVLink 1 frames among them.
    let lost = Flight {
        seconds: 6.0,
        gnss_until: 2.0,
        timesync_every: 33,
        ..f
    };
    s.push(encode_link(0, &sim::messages(&lost), 0));
    let reboot = Flight {
        seconds: 4.0,
        reboot_at: Some(2.0),
        ..f
    };
    s.push(encode_link(1, &sim::messages(&reboot), 0));
    s.push(encode_link(0, &sim::messages(&f), 7));
    // The crate's reader path.
    s.push(encode_link(4, &sim::messages(&f), 0));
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
            ] {
                *v = nasty32(rng, *v);
            }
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

fn generate_frames(rng: &mut Rng) -> Vec<u8> {
    let f = Flight {
        seconds: rng.range(0.5, 6.0),
        gnss_until: if rng.chance(0.3) {
            rng.range(0.0, 4.0)
        } else {
            f64::INFINITY
        },
        px4: rng.chance(0.3),
        timesync_every: if rng.chance(0.3) { 17 } else { 0 },
        reboot_at: rng.chance(0.2).then(|| rng.range(0.5, 4.0)),
        boot_us: if rng.chance(0.1) { 0 } else { 10_000_000 },
    };
    let mut msgs = sim::messages(&f);
    let mut last = 0;
    for (_, m) in &mut msgs {
        perturb(rng, m, &mut last);
    }
    // Loss, duplication and reordering.
    if rng.chance(0.3) {
        let n = msgs.len();
        for _ in 0..rng.below(20) {
            let (a, b) = (rng.below(n), rng.below(n));
            let m = msgs[a].1.clone();
            msgs[b].1 = m;
        }
    }
    let mode = if f.px4 { 2 } else { rng.below(8) as u8 & !2 };
    encode_link(mode, &msgs, if rng.chance(0.1) { 5 } else { 0 })
}

fn fixup_frames(b: &mut Vec<u8>) {
    if b.len() > 1 {
        sim::reseal_crcs(&mut b[1..]);
    }
}

// ---------------------------------------------------------------- config

const CONFIGS: [(&str, &str); 4] = [
    ("default.yaml", include_str!("../../config/default.yaml")),
    (
        "ardupilot.yaml",
        include_str!("../../config/ardupilot.yaml"),
    ),
    ("px4.yaml", include_str!("../../config/px4.yaml")),
    (
        "estimator.yaml",
        include_str!("../../config/estimator.yaml"),
    ),
];

fn seeds_config() -> Vec<Vec<u8>> {
    CONFIGS.iter().map(|(_, t)| t.as_bytes().to_vec()).collect()
}

/// A config file with one value replaced by a nasty YAML scalar.
fn generate_config(rng: &mut Rng) -> Vec<u8> {
    let (_, text) = CONFIGS[rng.below(CONFIGS.len())];
    let lines: Vec<&str> = text.lines().collect();
    let values = [
        ".nan",
        ".inf",
        "-.inf",
        "1e308",
        "-1e308",
        "0",
        "-1",
        "1e-320",
        "\"\"",
        "[]",
        "{}",
        "~",
        "18446744073709551616",
        "-0.0",
        "true",
        "0x7fffffff",
        "!!binary AAAA",
        "*a",
        "&a 1",
        "'udpin:0.0.0.0:99999'",
        "serial::0",
        "\"\\u0000\"",
    ];
    let mut out = String::new();
    let n = 1 + rng.below(3);
    let picks: Vec<usize> = (0..n).map(|_| rng.below(lines.len().max(1))).collect();
    for (i, l) in lines.iter().enumerate() {
        if picks.contains(&i) {
            if let Some((k, _)) = l.split_once(':') {
                if !k.trim_start().starts_with('#') {
                    out.push_str(&format!("{k}: {}\n", values[rng.below(values.len())]));
                    continue;
                }
            }
        }
        out.push_str(l);
        out.push('\n');
    }
    out.into_bytes()
}

fn run_config(data: &[u8]) -> Result<(), String> {
    let text = String::from_utf8_lossy(data);
    let cfg = match mqnav::config::from_yaml_str::<DaemonConfig>(&text, "fuzz.yaml") {
        Ok(c) => c,
        Err(e) => {
            let msg = e.to_string();
            ensure!(
                msg.contains("fuzz.yaml"),
                "YAML error without the file: {msg}"
            );
            return Ok(());
        }
    };
    if let Err(e) = cfg.validate() {
        ensure!(!e.to_string().is_empty(), "empty validation error");
        return Ok(());
    }
    // A valid configuration reads back as itself …
    let yaml = serde_saphyr::to_string(&cfg).map_err(|e| format!("serialising: {e}"))?;
    match mqnav::config::from_yaml_str::<DaemonConfig>(&yaml, "again.yaml") {
        Ok(again) => ensure!(
            again == cfg,
            "a valid config does not read back as itself:\n{yaml}"
        ),
        Err(e) => return Err(format!("a valid config does not read back: {e}\n{yaml}")),
    }
    // … and flies: a short flight through a companion built from it keeps the output rules.
    let fl = Flight {
        seconds: 1.5,
        px4: cfg.input.imu_source == ImuSource::HighresImu,
        ..Flight::default()
    };
    let mut c = Companion::new(cfg, None);
    let mut seq = 0u8;
    for (t, m) in sim::messages(&fl) {
        c.handle_message(t, 1, 1, &m);
        run_timers(&mut c, t)?;
        check_outgoing(&mut c, &mut seq)?;
    }
    check_health(&mut c, fl.seconds)
}

// ---------------------------------------------------------------- model metadata

const MODELS: [&str; 2] = [
    include_str!("../../models/quadrotor-compact.json"),
    include_str!("../../models/rccar-compact.json"),
];

fn seeds_metadata() -> Vec<Vec<u8>> {
    MODELS.iter().map(|t| t.as_bytes().to_vec()).collect()
}

/// A metadata file with one number, string or array replaced.
fn generate_metadata(rng: &mut Rng) -> Vec<u8> {
    let mut v: serde_json::Value = serde_json::from_str(MODELS[rng.below(MODELS.len())]).unwrap();
    let repl = [
        serde_json::json!(null),
        serde_json::json!(0),
        serde_json::json!(-1),
        serde_json::json!(1e308),
        serde_json::json!(18446744073709551615u64),
        serde_json::json!(""),
        serde_json::json!([]),
        serde_json::json!([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        serde_json::json!({}),
        serde_json::json!(true),
        serde_json::json!("mqnav-model/1"),
        serde_json::json!([1, 6, 120]),
    ];
    for _ in 0..1 + rng.below(3) {
        // Walk to a random node: a path of keys and indices, then replace it.
        let mut node = &mut v;
        for _ in 0..rng.below(5) {
            let step = match &*node {
                serde_json::Value::Object(o) if !o.is_empty() => Some(serde_json::Value::String(
                    o.keys().nth(rng.below(o.len())).unwrap().clone(),
                )),
                serde_json::Value::Array(a) if !a.is_empty() => {
                    Some(serde_json::json!(rng.below(a.len())))
                }
                _ => None,
            };
            node = match step {
                Some(serde_json::Value::String(k)) => node.get_mut(k.as_str()).unwrap(),
                Some(i) => node.get_mut(i.as_u64().unwrap() as usize).unwrap(),
                None => break,
            };
        }
        *node = repl[rng.below(repl.len())].clone();
    }
    serde_json::to_vec(&v).unwrap()
}

struct ModelDir {
    dir: tempfile::TempDir,
}

thread_local! {
    static MODEL_DIR: ModelDir = {
        let dir = tempfile::tempdir().expect("a temporary directory");
        // An empty ONNX file: loading stops at its checksum, after the metadata is validated.
        std::fs::write(dir.path().join("m.onnx"), b"").expect("writing m.onnx");
        ModelDir { dir }
    };
}

fn run_metadata(data: &[u8]) -> Result<(), String> {
    MODEL_DIR.with(|d| {
        let onnx = d.dir.path().join("m.onnx");
        let json = d.dir.path().join("m.json");
        std::fs::write(&json, data).map_err(|e| format!("harness: {e}"))?;
        let err = match mqnav::mqn::model::Model::load(&onnx) {
            Ok(_) => return Err("an empty ONNX file loaded".into()),
            Err(e) => e,
        };
        let msg = err.to_string();
        ensure!(
            msg.contains("m.json") || msg.contains("m.onnx"),
            "error without the file: {msg}"
        );
        if msg.contains("does not match the metadata") {
            // The metadata passed validation: it must be what the runtime relies on.
            // As `Model::load` reads it: a JSON value first (the last of duplicate keys wins).
            let m: mqnav::mqn::model::Metadata = serde_json::from_slice(data)
                .and_then(serde_json::from_value)
                .map_err(|e| format!("validated metadata does not parse: {e}"))?;
            ensure!(
                m.format == mqnav::mqn::model::FORMAT,
                "format {:?}",
                m.format
            );
            ensure!(m.window == WINDOW, "window {}", m.window);
            ensure!(m.input.shape == [1, 6, WINDOW], "shape {:?}", m.input.shape);
            let norms =
                std::iter::once(&m.normalisation.default).chain(m.normalisation.per_imu.values());
            for n in norms {
                ensure!(
                    n.mean.len() == 6
                        && n.std.len() == 6
                        && n.mean.iter().all(|x| x.is_finite())
                        && n.std.iter().all(|x| x.is_finite() && *x > 0.0),
                    "validated normaliser {n:?}"
                );
            }
            ensure!(
                m.output.shape.len() == 2 && m.output.shape[1] == m.output.names.len(),
                "output {:?}",
                m.output
            );
        }
        Ok(())
    })
}

// ---------------------------------------------------------------- tlog

fn seeds_tlog() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for (k, f) in [
        Flight {
            seconds: 1.0,
            ..Flight::default()
        },
        Flight {
            seconds: 1.0,
            px4: true,
            timesync_every: 10,
            ..Flight::default()
        },
    ]
    .iter()
    .enumerate()
    {
        let mut w = TlogWriter::new(Vec::new());
        let t0 = 1_700_000_000_000_000u64;
        for (i, (t, m)) in sim::messages(f).iter().enumerate() {
            let v = if k == 1 && i % 5 == 0 {
                FrameVersion::V1
            } else {
                FrameVersion::V2
            };
            let header = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: i as u8,
            };
            w.write_message(t0 + (t * 1e6) as u64, v, header, m)
                .expect("writing to memory");
        }
        out.push(w.into_inner());
    }
    out
}

fn fixup_tlog(b: &mut Vec<u8>) {
    sim::reseal_crcs(b);
}

/// A reader over a slice in pieces of varying size (exercises the reader's buffering).
struct Chunked<'a> {
    data: &'a [u8],
    rng: Rng,
}

impl std::io::Read for Chunked<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.rng.chance(0.05) {
            return Err(std::io::ErrorKind::Interrupted.into());
        }
        let n = (1 + self.rng.below(300))
            .min(buf.len())
            .min(self.data.len());
        buf[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        Ok(n)
    }
}

fn read_all<R: std::io::Read>(
    r: R,
    len: usize,
) -> Result<(Vec<(u64, u64, Vec<u8>)>, Vec<String>, tlog::TlogStats), String> {
    let mut reader = TlogReader::new(r);
    let (mut recs, mut errs) = (Vec::new(), Vec::new());
    let mut items = 0usize;
    for item in reader.by_ref() {
        items += 1;
        ensure!(items <= len + 2, "the reader yields more items than bytes");
        match item {
            Ok(r) => {
                let _ = r.frame.payload();
                let _ = r.frame.header();
                let _ = r.frame.raw();
                recs.push((r.offset, r.timestamp_us, r.frame.bytes.clone()));
            }
            Err(e) => errs.push(e.to_string()),
        }
    }
    Ok((recs, errs, *reader.stats()))
}

fn run_tlog(data: &[u8]) -> Result<(), String> {
    let (recs, errs, stats) = read_all(data, data.len())?;
    ensure!(
        stats.records == recs.len() as u64,
        "stats.records {} for {} records",
        stats.records,
        recs.len()
    );
    ensure!(
        stats.skipped_bytes <= data.len() as u64,
        "skipped {} of {} bytes",
        stats.skipped_bytes,
        data.len()
    );
    let mut prev_end = 0u64;
    for (off, ts, bytes) in &recs {
        let o = *off as usize;
        ensure!(
            *off >= prev_end,
            "record at {off} overlaps the previous one"
        );
        ensure!(
            o + 8 + bytes.len() <= data.len(),
            "record at {off} past the end"
        );
        ensure!(
            u64::from_be_bytes(data[o..o + 8].try_into().unwrap()) == *ts,
            "timestamp at {off} is not the file's"
        );
        ensure!(
            data[o + 8..o + 8 + bytes.len()] == bytes[..],
            "frame at {off} is not the file's bytes"
        );
        let (f, n) = tlog::parse_frame(bytes).map_err(|e| format!("record frame: {e}"))?;
        ensure!(
            n == bytes.len() && f.bytes == *bytes,
            "record frame reparse"
        );
        prev_end = off + 8 + bytes.len() as u64;
    }
    // The same records whatever the sizes the source hands out.
    let chunked = Chunked {
        data,
        rng: Rng::new(crate::engine::fnv(data)),
    };
    let (recs2, errs2, _) = read_all(chunked, data.len())?;
    ensure!(
        recs2 == recs && errs2.len() == errs.len(),
        "chunked reading differs: {} records / {} errors vs {} / {}",
        recs2.len(),
        errs2.len(),
        recs.len(),
        errs.len()
    );
    Ok(())
}

// ---------------------------------------------------------------- navigator

/// A stand-in network returning whatever the input last set (NaN, ∞ and all).
struct Stub(Arc<Mutex<Prediction>>);

impl Regressor for Stub {
    fn predict(&self, _: &[[f32; WINDOW]; 6], _: Option<u32>) -> Result<Prediction, String> {
        let p = *self.0.lock().unwrap();
        if p.d == -1.0 {
            Err("stub: inference failed".into())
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
        v_n: Vec3::new(
            sim::SPEED * sim::YAW.cos(),
            sim::SPEED * sim::YAW.sin(),
            0.0,
        ),
        q: Euler {
            roll: 0.0,
            pitch: 0.0,
            yaw: sim::YAW,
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
            let tr = sim::truth(t);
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
            encode_op(&Op::Heading(rng.nasty(sim::YAW, p)), &mut out);
            let d = sim::SPEED * (WINDOW - 1) as f64 / 120.0;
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
                rng.nasty(sim::YAW, 0.3),
            ];
            encode_op(&Op::ResetAttitude(e), &mut out);
        }
    }
    out
}

pub fn seeds_navigator() -> Vec<Vec<u8>> {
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

fn generate_navigator(rng: &mut Rng) -> Vec<u8> {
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

fn run_navigator(data: &[u8]) -> Result<(), String> {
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
        require_periodic: cfg_byte & 8 != 0,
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
