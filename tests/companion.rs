//! The companion core against the simulated autopilot, in one process (mqnav-sim's `Pair`):
//! stream requests and initialisation, GNSS loss and recovery, reboots, the autopilot's clock,
//! the frames on the link, silences and the timers. What is checked is typed: the companion's
//! stats and events, what the autopilot saw (its stats), and the messages the companion sent.
//! The flights are `level_flight`: 3 m/s towards a yaw of 0.6 rad, 2 m up, from t0 = 0.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::{MavHeader, MessageData};
use mqnav::frames::Vec3;
use mqnav::mavlink::companion::{Companion, Event};
use mqnav::mavlink::config::DaemonConfig;
use mqnav::mavlink::decode::AutopilotKind;
use mqnav::mavlink::decode::{BaroSource, ImuSource};
use mqnav::mavlink::health::Health;
use mqnav::mavlink::tlog::{Frame, FrameVersion};
use mqnav::mavlink::transmit::{Signing, Transmit};
use mqnav::nav::navigator::Mode;
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig, ImuMessage};
use mqnav_sim::flights::exact_level_flight;
use mqnav_sim::pair::Pair;
use mqnav_sim::recording::Recording;
use mqnav_sim::scenario::Scenario;

const SPEED: f64 = 3.0;
const YAW: f64 = 0.6;

fn recording(secs: f64) -> Recording {
    exact_level_flight(SPEED, YAW, secs)
}

fn config() -> DaemonConfig {
    let mut c = DaemonConfig::default();
    c.autopilot.ekf_source_switching = true;
    c
}

fn tcp_config() -> DaemonConfig {
    let mut c = config();
    c.link.connection = "tcpout:127.0.0.1:5760".into();
    c
}

/// GNSS throughout (the default scenario loses it after 10 s).
fn gnss_throughout() -> Scenario {
    Scenario::clean()
}

/// An ArduPilot and a companion, keeping what the companion sends.
fn pair<'a>(
    rec: &'a Recording,
    sc: &'a Scenario,
    autopilot: AutopilotConfig,
    cfg: DaemonConfig,
) -> Pair<'a> {
    Pair::new(
        Autopilot::new(autopilot, rec, sc),
        Companion::new(cfg, None),
    )
    .keep_sent()
}

fn within(t: f64, (from, to): (f64, f64)) -> bool {
    t >= from && t < to
}

/// The poses sent in replay time [from, to).
fn poses(p: &Pair, span: (f64, f64)) -> Vec<ap::VISION_POSITION_ESTIMATE_DATA> {
    p.sent
        .iter()
        .filter(|(t, _)| within(*t, span))
        .filter_map(|(_, m)| match m {
            MavMessage::VISION_POSITION_ESTIMATE(v) => Some(v.clone()),
            _ => None,
        })
        .collect()
}

/// The status texts sent in [from, to).
fn texts<'p>(p: &'p Pair, span: (f64, f64)) -> Vec<&'p str> {
    p.observed
        .statustexts
        .iter()
        .filter(|(t, _)| within(*t, span))
        .map(|(_, s)| s.as_str())
        .collect()
}

/// The commands the autopilot received in [from, to): name and first parameter.
fn commands(p: &Pair, span: (f64, f64)) -> Vec<(String, f32)> {
    p.autopilot
        .stats()
        .commands
        .iter()
        .filter(|c| within(c.t, span))
        .map(|c| (c.command.clone(), c.params[0]))
        .collect()
}

fn asked(cmds: &[(String, f32)], command: &str, param1: f32) -> bool {
    cmds.iter().any(|(c, p)| c == command && *p == param1)
}

/// The EKF source sets the autopilot switched to in [from, to).
fn ekf_source_sets(p: &Pair, span: (f64, f64)) -> Vec<u8> {
    let sets = &p.autopilot.stats().ekf_source_sets;
    sets.iter()
        .filter(|(t, _)| within(*t, span))
        .map(|(_, s)| *s)
        .collect()
}

fn events<'p>(p: &'p Pair) -> Vec<&'p Event> {
    p.events.iter().map(|(_, e)| e).collect()
}

/// The link silences reported: (replay time, silent_s, reopen).
fn silences(p: &Pair) -> Vec<(f64, f64, bool)> {
    p.events
        .iter()
        .filter_map(|(t, e)| match e {
            Event::LinkSilent { silent_s, reopen } => Some((*t, *silent_s, *reopen)),
            _ => None,
        })
        .collect()
}

/// A pose's position error against the flight's truth at the sample time it refers to.
fn error(
    p: &Pair,
    rec: &Recording,
    v: &ap::VISION_POSITION_ESTIMATE_DATA,
    received_t: f64,
) -> Vec3 {
    let t = p.autopilot.dataset_time(v.usec, received_t).unwrap();
    Vec3::new(v.x as f64, v.y as f64, v.z as f64) - rec.position(t).unwrap()
}

#[test]
fn asks_for_streams_initialises_and_sends_poses_at_30_hz_on_the_imu_clock() {
    let rec = recording(12.0);
    let sc = gnss_throughout();
    // The autopilot's EKF has no origin for the first second.
    let autopilot = AutopilotConfig {
        origin_after_s: 1.0,
        ..Default::default()
    };
    let mut p = pair(&rec, &sc, autopilot, config());
    // Before the origin: streams and the origin are requested, nothing is estimated.
    p.run_until(0.99);
    let cmds = commands(&p, (0.0, 1.0));
    for id in [27.0, 24.0, 30.0] {
        assert!(asked(&cmds, "MAV_CMD_SET_MESSAGE_INTERVAL", id), "{cmds:?}");
    }
    assert!(asked(&cmds, "MAV_CMD_REQUEST_MESSAGE", 49.0), "{cmds:?}");
    assert!(poses(&p, (0.0, 1.0)).is_empty() && p.companion.navigator().is_none());
    assert_eq!(
        p.autopilot.stats().received.get("HEARTBEAT"),
        Some(&1),
        "one HEARTBEAT a second"
    );
    p.run_until(11.0);
    assert_eq!(p.companion.stats().initialisations, 1);
    assert_eq!(p.texts(), vec!["mqnav: initialised, GNSS-aided"]);
    let ev = events(&p);
    assert!(
        matches!(
            ev[0],
            Event::AutopilotFound {
                system_id: 1,
                component_id: 1,
                kind: AutopilotKind::ArduPilot
            }
        ),
        "{ev:?}"
    );
    assert!(
        ev.iter().any(|e| matches!(
            e,
            Event::ModeChanged {
                from: Mode::Initialising,
                to: Mode::GnssAided,
                ..
            }
        )),
        "{ev:?}"
    );
    let ps = poses(&p, (1.0, 11.0));
    // 9 s at 30 Hz: the first second after the origin is held (`origin_hold_s`, issue 13).
    assert!((ps.len() as i64 - 270).abs() <= 2, "{} poses", ps.len());
    for w in ps.windows(2) {
        let dt = w[1].usec - w[0].usec;
        assert!((33_000..=34_000).contains(&dt), "{dt} µs between poses");
    }
    let last = ps.last().unwrap();
    let err = error(&p, &rec, last, 11.0);
    assert!(err.norm() < 1.0, "{err:?}");
    // Covariance from the filter: GNSS-aided position ~ the fixes' 1 m, never zero or NaN.
    assert!(last.covariance.iter().all(|x| x.is_finite()));
    assert!(
        last.covariance[0] > 0.01 && last.covariance[0] < 4.0,
        "{:?}",
        last.covariance
    );
    assert_eq!(last.reset_counter, 0);
}

#[test]
fn gnss_loss_and_recovery_tell_the_pilot_and_switch_the_ekf_source() {
    let rec = recording(16.0);
    let sc = Scenario {
        outages: vec!["10+5".parse().unwrap()],
        ..Scenario::default()
    };
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run_until(15.0);
    assert_eq!(p.companion.mode(), Mode::DeadReckoning);
    let lost = (10.0, 15.0);
    assert_eq!(
        texts(&p, lost),
        vec!["mqnav: GNSS lost: inertial dead reckoning"]
    );
    assert!(
        ekf_source_sets(&p, lost).contains(&2),
        "{:?}",
        p.autopilot.stats()
    );
    let modes: Vec<_> = p
        .events
        .iter()
        .filter_map(|(t, e)| match e {
            Event::ModeChanged { from, to, reason } => Some((*t, *from, *to, reason.clone())),
            _ => None,
        })
        .collect();
    let dr_t = match &modes[..] {
        [.., (t, Mode::GnssAided, Mode::DeadReckoning, reason)] => {
            assert!(!reason.is_empty());
            *t
        }
        other => panic!("{other:?}"),
    };
    assert!(
        !poses(&p, (dr_t, 15.0)).is_empty(),
        "poses keep coming in dead reckoning"
    );
    p.run();
    assert_eq!(p.companion.mode(), Mode::GnssAided);
    let back = (15.0, f64::INFINITY);
    assert_eq!(texts(&p, back), vec!["mqnav: GNSS recovered: GNSS-aided"]);
    assert!(
        ekf_source_sets(&p, back).contains(&1),
        "{:?}",
        p.autopilot.stats()
    );
}

#[test]
fn an_autopilot_reboot_keeps_the_state_and_restamps_on_the_new_clock() {
    let rec = recording(15.0);
    // The autopilot reboots at 10 s and is back 2 s later, streaming as it does from boot.
    let sc = Scenario {
        reboots: vec!["10+2".parse().unwrap()],
        ..Scenario::clean()
    };
    let autopilot = AutopilotConfig {
        streams_at_boot: true,
        ..Default::default()
    };
    let mut p = pair(&rec, &sc, autopilot, config());
    p.run();
    let s = p.companion.stats();
    assert_eq!(s.clock_restarts, 1);
    assert_eq!(s.initialisations, 1, "no re-initialisation");
    let restarts: Vec<f64> = events(&p)
        .into_iter()
        .filter_map(|e| match e {
            Event::ClockRestarted { gap_s } => Some(*gap_s),
            _ => None,
        })
        .collect();
    assert!(
        restarts.len() == 1 && (restarts[0] - 2.0).abs() < 0.02,
        "{restarts:?}"
    );
    // Back at 12 s; the rebooted EKF's origin is held for a second: about 2 s of poses at 30 Hz.
    let after = poses(&p, (12.0, f64::INFINITY));
    assert!(after.len() > 55, "{}", after.len());
    assert!(
        p.companion.stats().poses_held >= 29,
        "{:?}",
        p.companion.stats()
    );
    // The new clock started at the reboot and ran 2 s while the autopilot was down, then the
    // rebooted EKF's origin was held 1 s: within 0.2 s of 3 s (the old clock read 33 s).
    assert!(
        (3_000_000..3_200_000).contains(&after[0].usec),
        "stamped with the new clock: {}",
        after[0].usec
    );
    // The origin and the streams are asked for again.
    let cmds = commands(&p, (12.0, f64::INFINITY));
    assert!(asked(&cmds, "MAV_CMD_REQUEST_MESSAGE", 49.0), "{cmds:?}");
    let err = error(&p, &rec, after.last().unwrap(), p.now());
    assert!(err.norm() < 3.0, "{err:?}");
}

#[test]
fn odometry_is_sent_in_the_frames_ardupilot_accepts() {
    let rec = recording(6.0);
    let sc = gnss_throughout();
    let mut cfg = config();
    cfg.output.odometry = true;
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), cfg);
    p.run();
    let odo: Vec<_> = p
        .sent
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::ODOMETRY(o) => Some(o),
            _ => None,
        })
        .collect();
    let all = (f64::NEG_INFINITY, f64::INFINITY);
    assert_eq!(odo.len(), poses(&p, all).len(), "one ODOMETRY per pose");
    let o = odo.last().unwrap();
    assert_eq!(o.frame_id, ap::MavFrame::MAV_FRAME_LOCAL_FRD);
    assert_eq!(o.child_frame_id, ap::MavFrame::MAV_FRAME_BODY_FRD);
    // Flying along the nose at 3 m/s: body velocity ≈ (3, 0, 0); attitude quaternion of yaw 0.6.
    assert!(
        (o.vx as f64 - SPEED).abs() < 0.3 && (o.vy as f64).abs() < 0.3,
        "{o:?}"
    );
    assert!(
        (o.q[0] as f64 - (YAW / 2.0).cos()).abs() < 0.01,
        "{:?}",
        o.q
    );
    assert!(
        (o.q[3] as f64 - (YAW / 2.0).sin()).abs() < 0.01,
        "{:?}",
        o.q
    );
    for i in [0, 6, 11, 15, 18, 20] {
        assert!(
            o.pose_covariance[i] > 0.0 && o.velocity_covariance[i] > 0.0,
            "{o:?}"
        );
    }
    assert!(o.velocity_covariance.iter().all(|x| x.is_finite()));
    assert!(o.quality > 50, "{}", o.quality);
}

#[test]
fn a_silent_imu_stream_is_requested_again() {
    let rec = recording(6.0);
    // The IMU stream stops at 3 s; HEARTBEAT (1 Hz) and ATTITUDE go on.
    let sc = Scenario {
        imu_gaps: vec!["3".parse().unwrap()],
        ..Scenario::clean()
    };
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run();
    // The heartbeat at 3 s still follows IMU; the one at 4 s is the first after a whole period
    // without: it brings the requests, without waiting for our request timer (5 s).
    let imu_asked: Vec<f64> = p
        .autopilot
        .stats()
        .commands
        .iter()
        .filter(|c| c.t > 0.5 && c.command == "MAV_CMD_SET_MESSAGE_INTERVAL" && c.params[0] == 27.0)
        .map(|c| c.t)
        .collect();
    assert!(
        imu_asked.first().is_some_and(|t| (t - 4.0).abs() < 0.01),
        "{imu_asked:?}"
    );
}

#[test]
fn an_imu_clock_far_ahead_of_real_time_is_rebased_not_bridged() {
    let rec = recording(6.0);
    let sc = gnss_throughout();
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run_until(5.0);
    // One timestamp 285 years ahead (2^53 µs), 5 ms after the last one on the host's clock.
    let t = p.now() + 0.005;
    let jump = MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
        time_usec: 1 << 53,
        zacc: -999,
        ..Default::default()
    });
    p.inject(t, &jump);
    assert_eq!(p.companion.stats().clock_restarts, 1);
    let sigma = p.companion.health(t).horizontal_sigma_m.unwrap();
    assert!(
        sigma < 5.0,
        "bridged as a tiny gap, not years: σ_h {sigma} m"
    );
    assert_eq!(p.companion.stats().initialisations, 1);
}

#[test]
fn timesync_is_answered_on_the_autopilot_clock() {
    let rec = recording(2.0);
    let sc = gnss_throughout();
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run_until(0.5);
    let last_imu = rec.samples.iter().rfind(|s| s.t <= p.now()).unwrap().t;
    let t = p.now() + 0.005;
    let request = |tc1| {
        MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
            tc1,
            ts1: 42,
            ..Default::default()
        })
    };
    let n = p.sent.len();
    p.inject(t, &request(0));
    match &p.sent[n..] {
        [(_, MavMessage::TIMESYNC(r))] => {
            assert_eq!(r.ts1, 42);
            // The autopilot's clock at the last IMU sample, plus the 5 ms since it arrived.
            let want = p.autopilot.clock_us(last_imu) as f64 * 1e-6 + (t - last_imu);
            assert!(
                (r.tc1 as f64 * 1e-9 - want).abs() < 1e-6,
                "{} vs {want}",
                r.tc1
            );
        }
        other => panic!("{other:?}"),
    }
    // A reply to somebody else's request (tc1 ≠ 0) is not answered.
    let n = p.sent.len();
    p.inject(t, &request(5));
    assert!(p.sent[n..].is_empty(), "{:?}", &p.sent[n..]);
}

#[test]
fn lost_and_reordered_frames_are_counted_from_sequence_numbers() {
    let rec = recording(2.0);
    let sc = gnss_throughout();
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    let hb = p.autopilot.heartbeat();
    for sequence in [250u8, 251, 255, 0, 3, 2] {
        let header = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence,
        };
        p.inject_frame(0.0, &Frame::encode(FrameVersion::V2, header, &hb));
    }
    let s = p.companion.stats();
    // 252–254 and 1–2 missing; 2 then arrives late.
    assert_eq!((s.frames_lost, s.frames_out_of_order), (5, 1), "{s:?}");
    assert_eq!(p.companion.autopilot(), Some(AutopilotKind::ArduPilot));
}

#[test]
fn unsigned_frames_are_refused_when_signing_is_required() {
    let rec = recording(3.0);
    let sc = gnss_throughout();
    let mut cfg = config();
    cfg.link.signing_key_file = Some("/etc/mqnav/key".into());
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), cfg);
    p.run_until(2.0);
    let n = p.stats().frames_to_companion;
    assert!(n > 0);
    assert_eq!(
        p.companion.stats().unsigned_rejected,
        n,
        "every frame refused"
    );
    let v1 = Frame::encode(
        FrameVersion::V1,
        MavHeader::default(),
        &p.autopilot.heartbeat(),
    );
    p.inject_frame(p.now(), &v1);
    assert_eq!(
        p.companion.stats().unsigned_rejected,
        n + 1,
        "MAVLink 1 too"
    );
    assert_eq!(p.companion.autopilot(), None, "nothing of them was used");
    assert!(p.autopilot.stats().commands.is_empty());
}

/// A companion signing with `KEY` (and requiring signatures), and an autopilot signing with
/// `autopilot_key` on its link 2.
fn signed_pair<'a>(rec: &'a Recording, sc: &'a Scenario, autopilot_key: [u8; 32]) -> Pair<'a> {
    const KEY: [u8; 32] = [0x5a; 32];
    let mut cfg = config();
    cfg.link.signing_key_file = Some("/etc/mqnav/key".into());
    let companion = Companion::new(cfg, None).with_signing(Signing {
        key: KEY,
        link_id: 0,
    });
    Pair::new(
        Autopilot::new(AutopilotConfig::default(), rec, sc),
        companion,
    )
    .signed_with(Signing {
        key: autopilot_key,
        link_id: 2,
    })
    .keep_sent()
}

#[test]
fn signed_frames_are_verified_and_a_wrong_key_or_a_replay_is_refused_and_counted() {
    let rec = recording(3.0);
    let sc = gnss_throughout();
    // The right key: everything taken, the flight estimated.
    let mut p = signed_pair(&rec, &sc, [0x5a; 32]);
    p.run_until(2.0);
    let s = *p.companion.stats();
    assert!(
        s.frames > 0 && s.frames == p.stats().frames_to_companion,
        "{s:?}"
    );
    let refused = (
        s.unsigned_rejected,
        s.bad_signature_rejected,
        s.replayed_rejected,
    );
    assert_eq!(refused, (0, 0, 0), "{s:?}");
    assert_eq!(p.companion.autopilot(), Some(AutopilotKind::ArduPilot));
    assert!(!poses(&p, (0.0, 2.0)).is_empty(), "{s:?}");

    // A replayed frame: the same bytes twice. Taken once (a TIMESYNC answered), then refused.
    let ts = MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
        tc1: 0,
        ts1: 42,
        ..Default::default()
    });
    let frame = p.frame(p.now(), &ts);
    p.inject_frame(p.now(), &frame);
    assert_eq!(
        p.companion.stats().timesync_answered,
        s.timesync_answered + 1
    );
    p.inject_frame(p.now(), &frame);
    let r = *p.companion.stats();
    assert_eq!(r.replayed_rejected, 1, "{r:?}");
    assert_eq!(
        r.timesync_answered,
        s.timesync_answered + 1,
        "not answered again"
    );
    assert_eq!(r.bad_signature_rejected, 0, "{r:?}");

    // A wrong key: every frame refused as such, nothing of them used.
    let mut w = signed_pair(&rec, &sc, [0x33; 32]);
    w.run_until(2.0);
    let n = w.stats().frames_to_companion;
    let s = *w.companion.stats();
    assert!(n > 0);
    assert_eq!(s.bad_signature_rejected, n, "every frame refused: {s:?}");
    assert_eq!((s.unsigned_rejected, s.replayed_rejected), (0, 0), "{s:?}");
    assert_eq!(w.companion.autopilot(), None, "nothing of them was used");
    assert!(w.autopilot.stats().commands.is_empty());
    let line = w.companion.health(w.now()).to_string();
    assert!(
        line.contains(&format!("bad_signature_rejected={n} ")),
        "{line}"
    );
}

#[test]
fn the_autopilots_origin_moving_is_a_reset() {
    let rec = recording(5.0);
    let sc = gnss_throughout();
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run_until(3.0);
    let moved_at = p.now();
    p.autopilot.move_origin(&Vec3::new(10.0, 0.0, 0.0));
    p.run_until(4.0);
    let (b, a) = (
        poses(&p, (f64::NEG_INFINITY, moved_at + 1e-9)),
        poses(&p, (moved_at + 1e-9, f64::INFINITY)),
    );
    assert_eq!(b.last().unwrap().reset_counter + 1, a[0].reset_counter);
    // The same place, 10 m further south of the new origin.
    let t = p.autopilot.dataset_time(a[0].usec, p.now()).unwrap();
    let expect = rec.position(t).unwrap().x - 10.0;
    assert!(
        (a[0].x as f64 - expect).abs() < 1.0,
        "{} vs {expect}",
        a[0].x
    );
}

#[test]
fn health_line_reports_rates_and_mode() {
    let rec = recording(11.0);
    let sc = gnss_throughout();
    let mut cfg = config();
    cfg.health.interval_s = 5.0;
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), cfg);
    p.run();
    let health: Vec<&Health> = events(&p)
        .into_iter()
        .filter_map(|e| match e {
            Event::Health(h) => Some(h),
            _ => None,
        })
        .collect();
    // The snapshot at 10 s, over 5–10 s: the IMU at the 120 Hz the autopilot streams.
    let h = health.get(1).expect("health at 5 and 10 s");
    assert!((h.imu_hz - 120.0).abs() < 1.0, "{h:?}");
    assert!(
        (h.gnss_hz - 5.0).abs() < 0.3 && (h.pose_hz - 30.0).abs() < 0.5,
        "{h:?}"
    );
    let line = h.to_string();
    assert!(
        line.starts_with("mode=GNSS-aided ap=ardupilot imu=120Hz"),
        "{line}"
    );
}

/// A regression: after a TCP link was re-opened for a silence, the old last-heard time made the
/// new link silent at once, and it was dropped again within a millisecond, for ever.
#[test]
fn a_reopened_link_counts_its_silence_from_the_reconnect() {
    let rec = recording(10.0);
    // The autopilot goes quiet at 1 s (a reboot) and is heard again at 8.5 s.
    let sc = Scenario {
        reboots: vec!["1+7.5".parse().unwrap()],
        ..Scenario::clean()
    };
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), tcp_config());
    p.run_until(1.5);
    let last_heard = p.now() - p.companion.silent_for(p.now()).unwrap();
    assert!(last_heard < 1.0, "{last_heard}");
    // Silent from the last frame heard: due silence_timeout_s (3 s) later.
    p.run_until(last_heard + 2.99);
    assert!(silences(&p).is_empty(), "not silent yet");
    p.run_until(4.5);
    let s = silences(&p);
    assert!(
        s.len() == 1
            && s[0].2
            && (s[0].1 - 3.0).abs() < 1e-6
            && (s[0].0 - last_heard - 3.0).abs() < 1e-6,
        "{s:?}"
    );
    // The shell re-opens the link at 5 s; the autopilot (rebooting) is still quiet.
    p.run_until(5.0);
    let reopened = p.now();
    p.companion.handle_reconnected(reopened);
    p.run_until(reopened + 2.99);
    assert_eq!(silences(&p).len(), 1, "the new link is not silent at once");
    p.run_until(reopened + 3.1);
    let s = silences(&p);
    assert!(
        s.len() == 2 && (s[1].0 - reopened - 3.0).abs() < 1e-6,
        "silent again after a timeout: {s:?}"
    );
    // Heard again.
    p.run_until(9.0);
    let later: Vec<&Event> = p
        .events
        .iter()
        .filter(|(t, _)| *t > s[1].0)
        .map(|(_, e)| e)
        .collect();
    assert!(matches!(later[..], [Event::LinkHeard]), "{later:?}");
}

#[test]
fn a_udp_link_is_reported_silent_but_not_reopened() {
    let rec = recording(20.0);
    // Quiet from 0.1 s to the end of the flight.
    let sc = Scenario {
        reboots: vec!["0.1+30".parse().unwrap()],
        ..Scenario::clean()
    };
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run();
    // Once, silence_timeout_s (3 s) after the last frame heard, and not to be re-opened.
    let s = silences(&p);
    assert!(
        s.len() == 1 && (s[0].1 - 3.0).abs() < 1e-6 && !s[0].2,
        "reported once: {s:?}"
    );
}

/// The simulated ArduPilot's HEARTBEAT, for the tests that drive the core by hand.
fn ardupilot_heartbeat() -> MavMessage {
    let rec = recording(1.0);
    let sc = Scenario::default();
    Autopilot::new(AutopilotConfig::default(), &rec, &sc).heartbeat()
}

/// Everything the companion has to send, decoded.
fn drain_sent(c: &mut Companion) -> Vec<MavMessage> {
    std::iter::from_fn(|| c.poll_transmit())
        .map(|t| t.decode().expect("a frame we sent decodes"))
        .collect()
}

fn drain_events(c: &mut Companion) -> Vec<Event> {
    std::iter::from_fn(|| c.poll_event()).collect()
}

/// The duties due by `now`, as a driver runs them.
fn run_timers(c: &mut Companion, now: f64) {
    while c.poll_timeout().is_some_and(|t| t <= now) {
        c.handle_timeout(now);
        assert!(
            c.poll_timeout().is_none_or(|t| t > now),
            "a timer stayed due"
        );
    }
}

/// The timers alone: an autopilot heard once, that never streams.
#[test]
fn timeouts_drive_heartbeat_requests_and_health() {
    let mut cfg = config();
    cfg.health.interval_s = 2.0;
    let mut c = Companion::new(cfg, None);
    assert!(
        c.poll_timeout().is_some_and(|t| t <= 0.0),
        "a HEARTBEAT at once"
    );
    run_timers(&mut c, 0.0);
    assert!(matches!(drain_sent(&mut c)[..], [MavMessage::HEARTBEAT(_)]));
    assert_eq!(c.poll_timeout(), Some(1.0));
    c.handle_message(0.5, 1, 1, &ardupilot_heartbeat());
    let first: Vec<_> = drain_sent(&mut c)
        .into_iter()
        .filter(|m| matches!(m, MavMessage::COMMAND_LONG(_)))
        .collect();
    assert_eq!(
        first.len(),
        6,
        "IMU, GNSS, ATTITUDE, the landed state, barometer and the origin: {first:?}"
    );
    // Nothing streams: asked again after request_interval_s (5 s), one HEARTBEAT a second,
    // a health snapshot every 2 s.
    let mut hb = 0;
    let mut health = 0;
    let mut asked = Vec::new();
    for k in 1..=60 {
        let now = 0.5 + k as f64 * 0.1;
        run_timers(&mut c, now);
        for m in drain_sent(&mut c) {
            match m {
                MavMessage::HEARTBEAT(_) => hb += 1,
                MavMessage::COMMAND_LONG(_) => asked.push(now),
                _ => {}
            }
        }
        health += drain_events(&mut c)
            .iter()
            .filter(|e| matches!(e, Event::Health(_)))
            .count();
    }
    assert_eq!(hb, 6, "HEARTBEATs from 1 s to 6.5 s");
    assert_eq!(health, 3, "health at 2, 4, 6 s");
    assert!(
        asked.len() == 6 && asked.iter().all(|t| (t - 5.5).abs() < 1e-9),
        "{asked:?}"
    );
}

#[test]
fn what_is_sent_is_framed_numbered_and_signed_by_the_core() {
    use mavlink::{SigningConfig, SigningData};
    let key = [3u8; 32];
    let mut c = Companion::new(config(), None).with_signing(Signing { key, link_id: 1 });
    // A receiver refuses a new stream stamped over a minute before its own clock.
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    c.set_unix_time(0.0, unix);
    c.handle_message(0.0, 7, 1, &ardupilot_heartbeat());
    run_timers(&mut c, 0.0);
    let frames: Vec<Transmit> = std::iter::from_fn(|| c.poll_transmit()).collect();
    assert!(frames.len() >= 2, "{frames:?}");
    let verify = SigningData::from_config(SigningConfig::new(key, 0, false, false));
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.sequence() as usize, i);
        assert_eq!((f.frame().system_id(), f.frame().component_id()), (7, 197));
        assert!(f.signed() && verify.verify_signature(f.frame()), "{f:?}");
    }
    let stamp = frames[0].frame().signature_timestamp() as f64 * 1e-5 + 1_420_070_400.0;
    assert!((stamp - unix).abs() < 1e-3, "{stamp}");
}

/// The SET_MESSAGE_INTERVAL / REQUEST_MESSAGE commands the autopilot received in [from, to), by
/// parameter 1 (the message id).
fn request_counts(p: &Pair, span: (f64, f64)) -> std::collections::BTreeMap<(String, u32), usize> {
    let mut m = std::collections::BTreeMap::new();
    for (c, id) in commands(p, span) {
        if c == "MAV_CMD_SET_MESSAGE_INTERVAL" || c == "MAV_CMD_REQUEST_MESSAGE" {
            *m.entry((c, id as u32)).or_default() += 1;
        }
    }
    m
}

#[test]
fn each_stream_is_asked_for_once_even_when_heartbeats_arrive_together() {
    // Issue 13 defect 6: ArduCopter SITL over TCP delivered its queued heartbeats in one read,
    // and the second one (no IMU since the first) repeated every request in the same millisecond.
    let rec = recording(4.0);
    let sc = gnss_throughout();
    let autopilot = AutopilotConfig {
        origin_after_s: 1.0,
        ..Default::default()
    };
    let mut p = pair(&rec, &sc, autopilot, config());
    // This heartbeat and the harness's first (its preroll) arrive together.
    let hb = p.autopilot.heartbeat();
    p.inject(0.0, &hb);
    p.run_until(3.0);
    let counts = request_counts(&p, (0.0, 3.0));
    let interval = |id: u32| counts[&("MAV_CMD_SET_MESSAGE_INTERVAL".to_string(), id)];
    // RAW_IMU, GPS_RAW_INT, ATTITUDE, SCALED_PRESSURE: once each.
    for id in [27, 24, 30, 29] {
        assert_eq!(interval(id), 1, "message {id}: {counts:?}");
    }
    // The origin until the autopilot has one (1 s): asked at the start, answered after it.
    let origin = counts[&("MAV_CMD_REQUEST_MESSAGE".to_string(), 49)];
    assert_eq!(origin, 1, "{counts:?}");
    assert!(!poses(&p, (0.0, 3.0)).is_empty());
}

#[test]
fn no_pose_goes_out_before_the_autopilots_origin_has_settled() {
    // Issue 13 defect 6: a pose within ~0.2 s of GPS_GLOBAL_ORIGIN put ArduPilot's EKF core 0
    // thousands of km away. The origin arrives at 2 s: nothing is sent before 2 s + the hold.
    let rec = recording(6.0);
    let sc = gnss_throughout();
    let first_pose = |hold: f64| {
        let autopilot = AutopilotConfig {
            origin_after_s: 2.0,
            ..Default::default()
        };
        let mut cfg = config();
        cfg.autopilot.origin_hold_s = hold;
        let mut p = pair(&rec, &sc, autopilot, cfg);
        p.run();
        let (t, v) = p
            .sent
            .iter()
            .find_map(|(t, m)| match m {
                MavMessage::VISION_POSITION_ESTIMATE(v) => Some((*t, v.clone())),
                _ => None,
            })
            .unwrap();
        let sample_t = p.autopilot.dataset_time(v.usec, t).unwrap();
        (sample_t, p.companion.stats().poses_held)
    };
    let (t, held) = first_pose(1.0);
    assert!((3.0 - 1e-6..3.05).contains(&t), "first pose at {t}");
    assert!((29..=31).contains(&held), "{held} held");
    // Without a hold the first pose follows the origin at once.
    let (t, held) = first_pose(0.0);
    assert!((2.0 - 1e-6..2.05).contains(&t), "first pose at {t}");
    assert_eq!(held, 0);
}

#[test]
fn the_barometer_and_the_receiver_velocity_reach_the_navigator_on_ardupilot_and_px4() {
    let rec = recording(6.0);
    let sc = Scenario {
        barometer: true,
        receiver_velocity: true,
        ..Scenario::clean()
    };
    for px4 in [false, true] {
        let mut cfg = config();
        let mut autopilot = AutopilotConfig::default();
        if px4 {
            cfg.input.imu_source = ImuSource::HighresImu;
            cfg.input.baro_source = BaroSource::HighresImu;
            autopilot.kind = mqnav_sim::autopilot::AutopilotKind::Px4;
            autopilot.imu_message = ImuMessage::HighresImu;
        }
        let mut p = pair(&rec, &sc, autopilot, cfg);
        p.run();
        let (s, link) = (p.companion.stats(), p.companion.link_stats());
        let nav = p.companion.navigator().unwrap().stats();
        // 10 Hz from the initialisation at ~0.2 s to 6 s, none refused or out of order.
        assert!(
            (55..=59).contains(&s.baro_samples),
            "px4 {px4}: {s:?} {link:?}"
        );
        assert_eq!((link.baro_refused, s.baro_out_of_order), (0, 0));
        assert_eq!(nav.baro_samples, s.baro_samples);
        // Every fix after the initialisation carries its velocity with the receiver's accuracy.
        assert!(s.gnss_velocities >= 28, "px4 {px4}: {s:?}");
        assert_eq!(link.gnss_velocity_refused, 0);
    }
    // S1–S6: neither is sent; the velocity without accuracy is counted, never fused.
    let clean = gnss_throughout();
    let mut p = pair(&rec, &clean, AutopilotConfig::default(), config());
    p.run();
    let (s, link) = (p.companion.stats(), p.companion.link_stats());
    assert_eq!((s.baro_samples, s.gnss_velocities), (0, 0));
    assert_eq!(link.gnss_velocity_refused, link.gnss_messages);
}

#[test]
fn after_a_reboot_of_an_autopilot_that_streams_on_request_poses_resume_within_seconds() {
    let rec = recording(16.0);
    let sc = Scenario {
        reboots: vec!["8+1".parse().unwrap()],
        ..Scenario::clean()
    };
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    p.run();
    let after = poses(&p, (9.0, f64::INFINITY));
    let first = after
        .first()
        .map(|v| p.autopilot.dataset_time(v.usec, 16.0).unwrap());
    // Up at 9 s; a heartbeat period to notice the silent IMU and ask, the origin hold (1 s).
    assert!(
        first.is_some_and(|t| t < 11.5),
        "first pose after the reboot at {first:?}"
    );
}

// SET_GPS_GLOBAL_ORIGIN is deprecated in the XML; ArduPilot handles it (AUTOPILOTS.md).
#[allow(deprecated)]
#[test]
fn a_rebooted_autopilot_is_told_its_origin_again_and_poses_resume_once_it_echoes_it() {
    // Issue 13: a rebooted EKF3 sets an origin of its own only after its GPS checks (15–20 s in
    // ArduCopter SITL), and no pose goes out before it. The autopilot here is back at 9 s and
    // would set its own 15 s later; it takes a told origin 2.5 s after it is back (EKF3's cores
    // starting) and echoes it at once.
    let rec = recording(16.0);
    let sc = Scenario {
        reboots: vec!["8+1".parse().unwrap()],
        ..Scenario::clean()
    };
    let autopilot = AutopilotConfig {
        origin_after_reboot_s: 15.0,
        told_origin_after_reboot_s: 2.5,
        ..Default::default()
    };
    let first_after_reboot = |reassert: bool, own_hold: f64| {
        let mut cfg = config();
        cfg.autopilot.reassert_origin_after_reboot = reassert;
        cfg.autopilot.own_origin_hold_s = own_hold;
        let mut p = pair(&rec, &sc, autopilot, cfg);
        p.run();
        let told = p
            .sent
            .iter()
            .filter(|(_, m)| matches!(m, MavMessage::SET_GPS_GLOBAL_ORIGIN(_)))
            .count();
        let first = poses(&p, (9.0, f64::INFINITY))
            .first()
            .map(|v| p.autopilot.dataset_time(v.usec, 16.0).unwrap());
        (told, first, p.companion.stats().origin_changes)
    };
    // Without it: nothing until the autopilot's own origin (after the end of the recording).
    let (told, first, _) = first_after_reboot(false, 0.2);
    assert_eq!((told, first), (0, None));
    // With it: told from its first IMU sample (10.3 s, asked for again at its second heartbeat)
    // every 0.2 s until it takes it (11.5 s), the same origin echoed (no frame change), poses
    // `own_origin_hold_s` (0.2 s) after the echo: 11.8 s. Told at each 1-Hz heartbeat and held
    // the 1 s of an origin of its own (before), the first pose came at 12.5-13.5 s.
    let (told, first, moved) = first_after_reboot(true, 0.2);
    assert!((6..=10).contains(&told), "told {told} times");
    assert_eq!(moved, 0, "the frame moved");
    assert!(
        first.is_some_and(|t| t < 12.1),
        "first pose after the reboot at {first:?}"
    );
    // The hold after an echo of our own origin is its own key: at the 1 s of an origin the
    // autopilot chose, 0.8 s later.
    let (_, later, _) = first_after_reboot(true, 1.0);
    let (a, b) = (first.unwrap(), later.unwrap());
    assert!(
        (b - a - 0.8).abs() < 0.05,
        "first pose {a} s, with a 1-s hold {b} s"
    );
}

#[test]
fn after_a_reboot_the_gnss_source_set_waits_for_the_autopilots_gps_checks() {
    // Issue 13: a rebooted ArduPilot checks its GPS for 10 s after its first fix before EKF3
    // uses it; mqnavd's own GNSS is good at the first fixes. Selected then, EKF3 had no
    // horizontal aiding and said "GPS Glitch or Compass error" for 10 s (ArduCopter SITL). The
    // GNSS here is lost at 8 s, the autopilot reboots at 8 s (up at 9 s) and its GPS has a fix
    // again at 14 s: set 2 (ours) from the reboot, set 1 no sooner than 14 + 12 s.
    let rec = recording(30.0);
    let with_reboot = |reboot: bool| {
        let sc = Scenario {
            outages: vec!["8+6".parse().unwrap()],
            reboots: if reboot {
                vec!["8+1".parse().unwrap()]
            } else {
                vec![]
            },
            ..Scenario::clean()
        };
        let mut cfg = config();
        cfg.autopilot.reassert_origin_after_reboot = true;
        let mut p = pair(&rec, &sc, AutopilotConfig::default(), cfg);
        p.run();
        assert_eq!(p.companion.mode(), Mode::GnssAided);
        p.autopilot.stats().ekf_source_sets.clone()
    };
    // Set 2 then set 1 once each, within these spans of the replay time.
    let switched = |reboot: bool, set2: std::ops::Range<f64>, set1: std::ops::Range<f64>| {
        let sets = with_reboot(reboot);
        assert!(
            matches!(&sets[..], [(t2, 2), (t1, 1)] if set2.contains(t2) && set1.contains(t1)),
            "reboot {reboot}: {sets:?}"
        );
    };
    // Set 2 at the rebooted autopilot's first IMU sample (asked for again at its second
    // heartbeat, 10.3 s).
    switched(true, 9.0..11.0, 26.0..27.0);
    // Without a reboot the GPS returns within a boot whose checks passed long ago: set 1 within
    // a second of the first fixes (issue 13's target), once.
    switched(false, 10.0..12.0, 14.0..15.0);
}

/// Issue 11: a multirotor standing on the pad, its IMU biased (0.05 / -0.04 m/s²), GNSS lost
/// after 10 s (S6). The simulated ArduPilot says it is disarmed and ON_GROUND (or armed and
/// IN_AIR); the companion asks for EXTENDED_SYS_STATE and passes that on: zero velocity is
/// fused on the ground only, and holds the poses there.
#[test]
fn a_multirotor_on_the_ground_holds_its_position_through_a_gnss_loss() {
    use mqnav::nav::aiding::constraints::{ConstraintUse, Vehicle};
    let mut rec = exact_level_flight(0.0, YAW, 40.0);
    for s in &mut rec.samples {
        s.f_b += Vec3::new(0.05, -0.04, 0.0);
    }
    let scenario = |on_ground: bool| Scenario {
        on_ground: match on_ground {
            true => vec!["0".parse().unwrap()],
            false => vec![],
        },
        ..Scenario::default()
    };
    let (ground, air) = (scenario(true), scenario(false));
    let run = |sc| {
        let mut cfg = config();
        cfg.estimator.vehicle = Some(Vehicle::Multirotor);
        cfg.estimator.constraints.apply = ConstraintUse::Outages;
        let mut p = pair(&rec, sc, AutopilotConfig::default(), cfg);
        p.run();
        let last = poses(&p, (39.0, f64::INFINITY));
        let e = last.last().map(|v| error(&p, &rec, v, 40.0).xy().norm());
        (p, e)
    };
    let (p, e) = run(&ground);
    assert!(
        asked(
            &commands(&p, (0.0, 1.0)),
            "MAV_CMD_SET_MESSAGE_INTERVAL",
            ap::EXTENDED_SYS_STATE_DATA::ID as f32
        ),
        "{:?}",
        commands(&p, (0.0, 1.0))
    );
    let (s, link) = (p.companion.stats(), p.companion.link_stats());
    // At 5 Hz from the request, and a HEARTBEAT a second: both passed on.
    assert!(link.landed_state_messages >= 190, "{link:?}");
    assert!(s.ground_states >= 225, "{s:?}");
    let c = p.companion.navigator().unwrap().stats().constraints;
    // 10 Hz over the ~27.5 s of dead reckoning.
    assert!(c.zupt.fused > 250 && c.zupt.rejected == 0, "{c:?}");
    assert!(
        e.is_some_and(|e| e < 1.0),
        "{e:?} m off at the end on the ground"
    );
    assert_eq!(s.poses_withheld, 0);
    // Airborne: the same still IMU, but no zero velocity. The drag alone lets the 1-σ pass
    // 50 m: the poses are withheld.
    let (p, _) = run(&air);
    let c = p.companion.navigator().unwrap().stats().constraints;
    assert_eq!((c.zupt.fused, c.at_rest), (0, 0), "{c:?}");
    assert!(c.at_rest_not_on_ground > 250, "{c:?}");
    assert!(p.companion.stats().poses_withheld > 0);
}

/// A landed state out of its enum's range does not decode: counted, and ignored.
#[test]
fn an_extended_sys_state_out_of_range_is_counted_and_ignored() {
    let rec = recording(2.0);
    let sc = gnss_throughout();
    let mut p = pair(&rec, &sc, AutopilotConfig::default(), config());
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    p.inject_frame(
        0.0,
        &Frame::encode(FrameVersion::V2, header, &ardupilot_heartbeat()),
    );
    let state = MavMessage::EXTENDED_SYS_STATE(ap::EXTENDED_SYS_STATE_DATA {
        vtol_state: ap::MavVtolState::MAV_VTOL_STATE_MC,
        landed_state: ap::MavLandedState::MAV_LANDED_STATE_ON_GROUND,
    });
    let mut f = Frame::encode(
        FrameVersion::V2,
        MavHeader {
            sequence: 1,
            ..header
        },
        &state,
    );
    // The payload's second byte is landed_state (MAV_LANDED_STATE ends at 4).
    let at = f.bytes.len() - 2 - f.payload().len() + 1;
    assert_eq!(f.bytes[at], 1);
    f.bytes[at] = 7;
    p.inject_frame(0.1, &f);
    let (s, link) = (p.companion.stats(), p.companion.link_stats());
    assert_eq!((s.landed_state_refused, s.undecodable), (1, 1), "{s:?}");
    assert_eq!(link.landed_state_messages, 0);
}
