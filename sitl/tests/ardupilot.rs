//! mqnavd beside a real ArduCopter (SITL, EKF3) over MAVLink/TCP, flown by the driver in
//! `mqnav_sitl::ardupilot` (issue 13): ExternalNav as the primary source, on a SITL started apart
//! as a bench autopilot would be; GPS in set 1 and our poses in set 2 across a 60-s GPS cut and
//! its restore, with issue 13's targets; an autopilot reboot on the TCP link; signing on both
//! sides with the right and a wrong key; a GPS cut on the pad. Truth is the simulator's SIMSTATE. mqnavd runs the
//! shipped `config/ardupilot.yaml` with the flight's link and key over it, its network (the
//! shipped quadrotor model in outages, behind its gates) as shipped unless a test turns it off.
//!
//! Each test starts its own SITL instance (distinct `-I`, so they may run two at a time) at
//! `--speedup 5` where the figures do not depend on mqnavd's wall-clock timers: its poses and
//! its IMU time follow the autopilot's clock (each pose carries the IMU timestamp it refers to,
//! sent every 1/30 s of IMU time), which the tests check (pose rate in autopilot time). The
//! reboot test runs at 1×: the daemon's silence timeout and reconnect delay are wall time.
//! Where `../shared/ardupilot-sitl/arducopter` is absent every test says so and passes.

use mqnav_sitl::ardupilot::figures::Figures;
use mqnav_sitl::ardupilot::flight::{self, Autopilot, Companion, Flown, Network, Plan, Shape};
use mqnav_sitl::ardupilot::process::{self, Sitl, SitlOptions};
use std::path::PathBuf;
use std::time::Duration;

const SPEEDUP: f64 = 5.0;

fn sitl_binary() -> Option<PathBuf> {
    let bin = process::locate();
    if bin.is_none() {
        eprintln!(
            "skipped: ArduCopter SITL not found at {} (CI always has it)",
            process::expected_location()
        );
    }
    bin
}

fn sitl(instance: u16, speedup: f64) -> Option<Autopilot> {
    sitl_binary().map(|bin| Autopilot::Sitl(SitlOptions::new(bin, instance, speedup)))
}

fn companion() -> Companion {
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_mqnav-sitl")).with_file_name("mqnavd");
    assert!(bin.is_file(), "{} not built", bin.display());
    Companion::new(bin)
}

fn out(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("ardupilot")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn fly(name: &str, ap: &Autopilot, c: Option<&Companion>, plan: &Plan) -> (Flown, Figures) {
    let flown =
        flight::fly(ap, c, plan, &out(name), None).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    let g = Figures::of(&flown);
    println!("== {name}\n{}", g.print());
    (flown, g)
}

/// mqnavd keeps up at the speed-up: 30 poses per second of autopilot time (less only while
/// it withholds).
fn assert_keeps_up(g: &Figures) {
    let rate = g.pose_rate_hz.expect("poses");
    assert!(
        rate > 25.0,
        "pose rate {rate:.1} Hz of autopilot time (30 sent)"
    );
}

/// Also the bench-autopilot mode (`mqnav-sitl copter --connection … --companion …`): SITL is
/// started apart, as a user's autopilot on the bench would be running, and the driver is given
/// its ground-station port and mqnavd's; it sets the parameters, reboots it and flies.
#[test]
fn external_nav_as_the_primary_source_on_a_bench_autopilot() {
    let Some(bin) = sitl_binary() else { return };
    let mut bench = Sitl::start(&SitlOptions::new(bin, 11, SPEEDUP)).expect("SITL");
    bench
        .wait_port(bench.serial0_port(), Duration::from_secs(20))
        .expect("SITL's SERIAL0");
    let ap = Autopilot::Running {
        connection: format!("tcpout:127.0.0.1:{}", bench.serial0_port()),
        companion: format!("tcpout:127.0.0.1:{}", bench.serial1_port()),
    };
    let plan = Plan {
        external_nav_primary: true,
        gps_cut_s: None,
        after_s: 0.0,
        ..Plan::default()
    };
    // Both source sets are ours here: no switching (as a user would configure it).
    let mut c = companion();
    c.ekf_source_switching = false;
    let (f, g) = fly("external-nav", &ap, Some(&c), &plan);
    assert!(
        f.record.said("is using external nav data"),
        "EKF3 never used our poses: {:?}",
        g.statustexts
    );
    assert_keeps_up(&g);
    assert_eq!(g.pose_steps_beyond_rule, 0);
    assert!(!g.ekf_failsafe);
    // ArduPilot flies on our poses alone: its error is ours (target 0.3 m, lag removed; 0.18 m
    // since the fixes are fused at their measurement time, 0.8-1.8 m before: defect 3).
    let rmse = g.ap_rmse_box_lag_removed.expect("ArduPilot's RMSE");
    println!("target: ArduPilot RMSE <= 0.3 m (lag removed): {rmse:.2} m");
    assert!(rmse <= 0.3, "ArduPilot's RMSE on our poses {rmse:.2} m");
}

/// SITL's copter's rotor drag, fitted on its own truth (SIMSTATE; `Figures::drag`, printed by
/// `mqnav-sitl copter`): f = −0.249·v − 0.036·v|v| (the ratio f/v at the box's 4.5 m/s
/// 0.449-0.460 1/s in nine flights). It replaces the shipped configuration's k (0.25, the
/// bundled quadrotor's, linear) and 1-σ (2 m/s², for an airframe not fitted) as its comments
/// tell a user to, once the drag is fitted. The one k of 4.5 m/s (0.45, linear) read the copter
/// slowing through each corner too slow: 4.7-5.8 m at +30 s of the cut in six flights, against
/// 1.7-2.1 m with the quadratic term.
const SITL_DRAG_K: f64 = 0.25;
const SITL_DRAG_K2: f64 = 0.036;

/// Issue 13's GPS-cut flight: a 60-s cut of the 50-m box, the shipped configuration
/// (barometer, the drag constraint in outages) with SITL's fitted drag, and the network off or
/// as shipped (`network`): its targets hold either way.
fn gps_cut_flight(name: &str, instance: u16, network: Network) -> Option<(Flown, Figures)> {
    cut_flight(name, instance, network, Shape::Box, 50.0, 5.0)
}

/// A 60-s GPS cut of `shape`, side `side_m`, at 4.5 m/s, with the shipped configuration and
/// SITL's fitted drag: ArduPilot within `max_err_30_m` at +30 s (issue 13's 5 m on the box)
/// and issue 13's other targets.
fn cut_flight(
    name: &str,
    instance: u16,
    network: Network,
    shape: Shape,
    side_m: f32,
    max_err_30_m: f64,
) -> Option<(Flown, Figures)> {
    let ap = sitl(instance, SPEEDUP)?;
    let plan = Plan {
        gps_cut_s: Some(60.0),
        after_s: 15.0,
        shape,
        side_m,
        ..Plan::default()
    };
    let mut c = companion();
    c.fitted_drag_k = Some(SITL_DRAG_K);
    c.fitted_drag_k2 = Some(SITL_DRAG_K2);
    c.network = network;
    let (f, g) = fly(name, &ap, Some(&c), &plan);
    assert_keeps_up(&g);
    // The drag configured is the one this flight's truth gives (10 % on the linear term, 20 %
    // on the quadratic one).
    let drag = g.drag.expect("the drag fit");
    assert!(
        (drag.linear_per_s / SITL_DRAG_K - 1.0).abs() < 0.1
            && (drag.quadratic_per_m / SITL_DRAG_K2 - 1.0).abs() < 0.2,
        "SITL's drag f = -{:.3} v - {:.4} v|v|, configured {SITL_DRAG_K}, {SITL_DRAG_K2}",
        drag.linear_per_s,
        drag.quadratic_per_m
    );
    // mqnavd's loss detection (gnss_timeout_s 2.5 s) and its switch to set 2.
    let s2 = g
        .set2_after_cut_s
        .expect("no switch to source set 2 after the cut");
    assert!((2.0..5.0).contains(&s2), "set 2 at +{s2:.2} s of the cut");
    // Issue 13's targets (measured in four flights network off: 2.8-3.2 / 2.0-2.1 / 5.9-6.9 m,
    // NEES 1.0-1.2; three on: 2.8-2.9 / 1.7-2.0 / 6.0-6.4 m, NEES 1.0-1.1; with the linear
    // k 0.45 3.0-3.5 / 4.7-5.8 / 2.9-5.9 m;
    // without the constraint 3.3-3.5 / 10.7-11.9 / 51-54 m and an EKF failsafe at +58 s.
    // With the configs' zero-velocity detector off and the network as shipped, one flight
    // each: off 2.86 / 0.71 / 5.86 m, NEES 0.55; as shipped 2.78 / 0.57 / 5.91 m, NEES 0.52).
    let e = [g.ap_err_cut_10, g.ap_err_cut_30, g.ap_err_cut_60]
        .map(|x| x.expect("ArduPilot's error in the cut"));
    println!(
        "targets: ArduPilot <= {max_err_30_m} m at +30 s, <= 20 m at +60 s: {:.2} / {:.2} / {:.2} m at +10/+30/+60 s",
        e[0], e[1], e[2]
    );
    // +10 s has no target: a bound that the INS alone fails.
    assert!(
        e[0] < 5.0,
        "ArduPilot {:.2} m off at +10 s of the cut",
        e[0]
    );
    assert!(
        e[1] <= max_err_30_m,
        "ArduPilot {:.2} m off at +30 s of the cut",
        e[1]
    );
    assert!(
        e[2] <= 20.0,
        "ArduPilot {:.2} m off at +60 s of the cut",
        e[2]
    );
    assert!(!g.ekf_failsafe, "EKF failsafe in the cut");
    let nees = g.ours_nees_h_cut.expect("NEES in the cut");
    println!("target: mean horizontal NEES <= 3 in the cut: {nees:.2}");
    assert!(nees <= 3.0, "mean horizontal NEES {nees:.2} in the cut");
    assert_eq!(
        g.pose_steps_beyond_rule, 0,
        "pose steps beyond the jump rule"
    );
    // Back on set 1 within 1 s of the GPS's return (target), no flapping, ArduPilot good again.
    let s1 = g.set1_after_restore_s.expect("no switch back to set 1");
    assert!(s1 < 1.0, "set 1 at +{s1:.2} s of the restore");
    assert_eq!(g.source_set_changes, 2, "source set flapping");
    let e5 = g
        .ap_err_restore_5
        .expect("ArduPilot's error 5 s after the restore");
    assert!(e5 <= 1.0, "ArduPilot {e5:.2} m off 5 s after the restore");
    Some((f, g))
}

/// The network off: the INS, the barometer and the drag carry the cut.
#[test]
fn gps_cut_switches_to_our_poses_and_back() {
    gps_cut_flight("gps-cut", 12, Network::Off);
}

/// The same with the network as `config/ardupilot.yaml` ships it: the quadrotor network
/// (trained on another sensor and airframe, on periodic flights), in outages, behind the
/// periodicity gate and the learnt agreement and error bound. On this box it learnt a 33 %
/// short scale and a 0.6 m/s offset (5 prior σ) while agreeing with GNSS within the R
/// inflation bound, and aided the cut: 7.3-7.4 m at +30 s (NEES 2.4; 17 m and NEES 23 before
/// the inflation was learnt). The learnt error beyond `max_error_sigmas` keeps it out: the INS
/// and the drag carry the cut.
#[test]
fn gps_cut_with_the_network_as_shipped() {
    // What CI flies is what a user installs: the shipped file's model and navigator settings.
    let shipped = mqnav::mavlink::config::load_daemon(&flight::shipped_config()).unwrap();
    let model = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models/quadrotor-compact.onnx")
        .canonicalize()
        .unwrap();
    assert_eq!(shipped.model.path.as_ref(), Some(&model));
    let c = companion();
    let flown = flight::companion_config(&c).unwrap();
    assert_eq!(flown.navigator, shipped.navigator);
    assert_eq!(flown.model.path, shipped.model.path);
    assert_eq!(
        shipped.navigator.network_use,
        mqnav::nav::navigator::NetworkUse::Outages
    );
    let Some((f, _)) = gps_cut_flight("gps-cut-network", 15, Network::AsConfigured) else {
        return;
    };
    let log = f.daemon_log.as_deref().expect("mqnavd's log");
    let n = |k| mqnav_sitl::daemon::log_number(log, "mqnavd stopped", k);
    // The fate of the network's windows in the cut (the only outage of the flight).
    let (checks, passed, untrusted, used, refused) = (
        n("network_periodic_checks"),
        n("network_periodic_passed"),
        n("network_untrusted"),
        n("network_updates"),
        n("network_rejected"),
    );
    // Every window wanted is admitted or refused by the OOD score, or goes to the detector.
    let (near, far_refused) = (n("network_ood_admitted"), n("network_ood_refused"));
    let wanted = checks
        .zip(near)
        .zip(far_refused)
        .map(|((c, a), r)| c + a + r);
    println!(
        "network windows in the cut: {wanted:?} wanted, {near:?} admitted by the OOD score, {far_refused:?} refused by it, {checks:?} to the periodicity detector, {passed:?} periodic, {:?} inflated, {untrusted:?} kept out by the learnt gate, {used:?} used, {refused:?} refused by the filter; {:?} learnt from while aided",
        n("network_ood_inflated"),
        n("network_learned")
    );
    assert!(wanted.is_some_and(|c| c > 40), "windows wanted: {wanted:?}");
    assert_eq!(used, Some(0), "network updates in the cut");
}

/// A 100-m out-and-back line, network as shipped: 22-s legs of steady flight and a 180° turn at
/// each end. The shipped configs' zero-velocity detector waits for the autopilot's ON_GROUND: on
/// the IMU alone, SITL's vibration-free IMU made steady flight look at rest (the drag update
/// skipped there, three false zero velocities fused) and ArduPilot was 25-32 m off at +30 s with NEES 14-22 (five
/// flights, network off or on). Without it 6.2-6.6 m at +30 s, 2.7-3.4 m at +60 s, NEES
/// 1.0-1.2: issue 13's 5 m at +30 s is missed on this shape (the bound here is 10 m), the
/// covariance is honest.
#[test]
fn gps_cut_on_an_out_and_back_line_stays_honest() {
    let Some((f, _)) = cut_flight(
        "gps-cut-line",
        16,
        Network::AsConfigured,
        Shape::Line,
        100.0,
        10.0,
    ) else {
        return;
    };
    let log = f.daemon_log.as_deref().expect("mqnavd's log");
    let at_rest = mqnav_sitl::daemon::log_number(log, "mqnavd stopped", "at_rest");
    assert_eq!(at_rest, Some(0), "intervals called at rest in flight");
}

/// Issue 11: a 20-s GPS cut on the pad, disarmed. ArduCopter says ON_GROUND (EXTENDED_SYS_STATE,
/// which mqnavd asks for) and SITL's IMU is still, so the shipped configuration's zero-velocity
/// detector holds mqnavd's velocity at zero. One flight: 178 zero velocities, mqnavd within
/// 0.01 m, its σ_N held at 3.3 m from the loss; with the detector off (the configs before) its
/// 1-σ passed 50 m after 10 s and its poses were withheld for 10.3 s, ArduPilot 3.65 m off.
#[test]
fn on_the_pad_a_gps_cut_is_held_by_zero_velocity() {
    let Some(ap) = sitl(17, SPEEDUP) else { return };
    let plan = Plan {
        fly: false,
        gps_cut_s: Some(20.0),
        after_s: 5.0,
        ..Plan::default()
    };
    let (f, g) = fly("ground-cut", &ap, Some(&companion()), &plan);
    let log = f.daemon_log.as_deref().expect("mqnavd's log");
    let n = |k| mqnav_sitl::daemon::log_number(log, "mqnavd stopped", k);
    let (landed, zupt, at_rest) = (n("landed_state_messages"), n("zupt_fused"), n("at_rest"));
    println!(
        "on the pad: {landed:?} EXTENDED_SYS_STATE, {:?} ground states, {at_rest:?} intervals at rest, {zupt:?} zero velocities fused ({:?} rejected)",
        n("ground_states"),
        n("zupt_rejected")
    );
    assert!(landed.is_some_and(|k| k > 0), "no EXTENDED_SYS_STATE heard");
    // 10 Hz over the cut from mqnavd's loss detection (gnss_timeout_s 2.5 s).
    assert!(
        zupt.is_some_and(|k| k > 150),
        "zero velocities fused: {zupt:?}"
    );
    let e =
        [g.ours_err_cut_10, g.ours_err_cut_30].map(|x| x.map_or("-".into(), |v| format!("{v:.2}")));
    let nees = g.ours_nees_h_cut.expect("mqnavd's poses in the cut");
    let worst = g
        .ours_cut_series
        .iter()
        .map(|r| r[1].hypot(r[2]))
        .fold(0.0, f64::max);
    println!(
        "target: mqnavd within 1 m over the cut, NEES <= 3: {} m at +10 s, worst {worst:.2} m, NEES {nees:.2}",
        e[0]
    );
    assert!(worst < 1.0, "mqnavd {worst:.2} m off on the pad");
    assert!(nees <= 3.0, "mean horizontal NEES {nees:.2} in the cut");
    assert_eq!(g.pose_steps_beyond_rule, 0);
}

#[test]
fn poses_again_after_an_autopilot_reboot_on_tcp() {
    // 1×: mqnavd's silence timeout and reconnect delay are wall time.
    let Some(ap) = sitl(13, 1.0) else { return };
    let plan = Plan {
        reboot_on_ground: true,
        fly: false,
        gps_cut_s: None,
        ..Plan::default()
    };
    let (f, g) = fly("reboot", &ap, Some(&companion()), &plan);
    // Boots as mqnavd saw them: the first, and the one after the reboot.
    let b = &g.poses_after_boot_wall_s;
    assert!(b.len() >= 2, "mqnavd saw {} boots", b.len());
    let after = b[b.len() - 1].expect("no pose after the reboot");
    println!("target: poses within 5 s of the rebooted autopilot's first HEARTBEAT: {after:.2} s");
    // The shipped configuration tells the rebooted EKF the flight's origin at once
    // (`autopilot.reassert_origin_after_reboot`) rather than wait 15–20 s for its GPS checks
    // (20.0 s without). From ArduPilot's boot to "ArduPilot Ready" 2.4 s, mqnavd's reconnect
    // 1 s after its first heartbeat; EKF3 takes a told origin ~1.6 s after "Ready" and echoes
    // it only once the AHRS uses EKF3 (~0.4 s later). Told at each 1-Hz heartbeat and held 1 s
    // after the echo: 5.04 s in three runs. Told every 0.2 s and held `own_origin_hold_s`
    // (0.2 s), the echo being of our origin: see the target line.
    assert!(after <= 4.5, "first pose {after:.2} s after the reboot");
    // Both cores took that origin (no "GPS and AHRS differ"), and it stayed when the GPS checks
    // passed: mqnavd never saw the frame move.
    assert!(
        !g.statustexts.iter().any(|t| t.contains("differ")),
        "{:?}",
        g.statustexts
    );
    // That message is a pre-arm report, printed every few seconds at most: ArduPilot's own
    // position says it directly. On the ground, on our poses and then its GPS, within metres.
    let e = g
        .ap_max_err_after_reboot
        .expect("ArduPilot's position after the reboot");
    assert!(e < 5.0, "ArduPilot {e:.1} m off after the reboot");
    // Poses wait until the rebooted EKF reports its origin again (a pose before it put EKF3's core
    // 0 thousands of km away: issue 13 defect 6), which SITL does 15–20 s after its boot; from
    // that report, the origin hold (1 s) and the next pose.
    let o = &g.poses_after_origin_wall_s;
    let after_origin = o[o.len() - 1].expect("the rebooted autopilot never reported its origin");
    assert!(
        (0.0..=3.0).contains(&after_origin),
        "first pose {after_origin:.2} s after the rebooted autopilot reported its origin"
    );
    // And they keep coming (defect 1: the re-opened link was dropped again and again): 30 Hz
    // over the last 2 s (wall time, at 1×) before mqnavd was stopped. On the ground with no fix
    // until the rebooted autopilot's GPS is back, σ_h passed 50 m within seconds and poses were
    // withheld; the zero velocity on the ground (disarmed, ON_GROUND) now holds it: 72 fused and
    // none withheld in one run.
    let wall = &f.daemon.as_ref().expect("mqnavd's tlog").pose_wall_s;
    let end = *wall.last().expect("poses");
    let last = wall.iter().filter(|t| **t > end - 2.0).count();
    assert!(
        last >= 50,
        "{last} poses in mqnavd's last 2 s (60 at 30 Hz)"
    );
    // mqnavd's tlog and our link put the same pose at the same flight time across the reboot
    // (the flight clock continues through it on both).
    let d = g.clock_disagreement_s.expect("poses on both links");
    // Each side continues from the last frame it heard before the reboot (0.01-0.02 s apart).
    assert!(d < 0.1, "a pose {d:.2} s apart on the two flight clocks");
    let log = std::fs::read_to_string(f.daemon_log.as_ref().unwrap()).unwrap();
    let drops = log.matches("link lost").count();
    assert_eq!(
        drops, 1,
        "the link was lost {drops} times across one reboot"
    );
    assert!(!log.contains("EKF origin changed"), "the frame moved");
    // The source sets after the reboot: ours (set 2) from it, the GPS (set 1) only once EKF3's
    // checks of the new boot's GPS have passed. Set 1 at mqnavd's first good fixes (before)
    // left EKF3 without horizontal aiding: "GPS Glitch or Compass error" from +8 to +18 s.
    let reboot_t = f.reboot_t.expect("the reboot");
    let sw = f.daemon.as_ref().unwrap().switches();
    let after: Vec<u8> = sw
        .iter()
        .filter(|s| s.0 >= reboot_t - 1.0)
        .map(|s| s.1)
        .collect();
    println!("source sets from the reboot: {sw:?}");
    let flags: Vec<String> = f
        .record
        .ekf_flag_changes
        .iter()
        .filter(|c| c.0 >= reboot_t - 1.0)
        .map(|c| format!("{:.2} {:#06x}", c.0, c.1))
        .collect();
    println!("EKF_STATUS_REPORT flags from the reboot: {flags:?}");
    assert_eq!(after, [2, 1], "source sets after the reboot: {sw:?}");
    assert!(
        !g.statustexts.iter().any(|t| t.contains("Glitch")),
        "{:?}",
        g.statustexts
    );
}

fn key_file(dir: &std::path::Path, key: [u8; 32]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("key");
    std::fs::write(
        &p,
        key.iter().map(|b| format!("{b:02x}")).collect::<String>(),
    )
    .unwrap();
    p
}

#[test]
fn signing_on_both_sides_and_a_wrong_key_refused() {
    let Some(ap) = sitl(14, SPEEDUP) else { return };
    let key = [0x5au8; 32];
    let dir = out("signing-keys");
    for (name, k, accepted) in [
        ("signed-right", key, true),
        ("signed-wrong", [0x33; 32], false),
    ] {
        let mut c = companion();
        c.signing_key_file = Some(key_file(&dir.join(name), k));
        let plan = Plan {
            fly: false,
            gps_cut_s: None,
            signing_key: Some(key),
            ..Plan::default()
        };
        let dir_out = out(name);
        let r = flight::fly(&ap, Some(&c), &plan, &dir_out, None);
        match (accepted, r) {
            (true, Ok(f)) => {
                let g = Figures::of(&f);
                println!("== {name}\n{}", g.print());
                assert!(
                    !f.record.poses.is_empty(),
                    "no signed pose reached ArduPilot"
                );
                // ArduPilot's frames verify with the key and pass the replay rule.
                let log = f.daemon_log.as_deref().unwrap();
                for k in ["bad_signature_rejected", "replayed_rejected"] {
                    let n = mqnav_sitl::daemon::log_number(log, "mqnavd stopped", k);
                    assert_eq!(n, Some(0), "{name}: {k}");
                }
            }
            (false, Err(e)) => {
                let e = format!("{e:#}");
                assert!(e.contains("mqnavd's first pose"), "{name}: {e}");
                // Refused, counted and logged: not dropped silently.
                let log = dir_out.join("mqnavd.log");
                let bad = mqnav_sitl::daemon::log_number(
                    &log,
                    "mqnavd stopped",
                    "bad_signature_rejected",
                );
                assert!(
                    bad.is_some_and(|n| n > 0),
                    "{name}: bad_signature_rejected={bad:?}\n{e}"
                );
                println!(
                    "== {name}: refused as it should be ({})",
                    e.lines().next().unwrap()
                );
            }
            (true, Err(e)) => panic!("{name}: {e:#}"),
            (false, Ok(_)) => panic!("{name}: poses signed with a wrong key were taken"),
        }
    }
}
