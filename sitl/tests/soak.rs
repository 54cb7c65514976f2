//! A short soak (`mqnav-sitl soak`'s machinery): ONE daemon flies the three bundled paths back to
//! back for about 4.5 minutes of flight, every fault of the harness once in turn, in lockstep
//! (a few seconds of wall time). Needs the daemon built (`cargo build --bin mqnavd`).

use mqnav::dataset::{load_dir, Selection};
use mqnav_sitl::harness::{FlightOptions, Target};
use mqnav_sitl::soak::{self, FaultKind, Joins, SoakOptions};
use std::path::PathBuf;

fn soak_options(name: &str, minutes: f64, joins: Joins, faults: Vec<FaultKind>) -> SoakOptions {
    let bin =
        mqnav_sitl::daemon::locate().expect("mqnavd must be built first: cargo build --bin mqnavd");
    let mut flight = FlightOptions::new(
        Target::Spawn {
            bin,
            config: None,
            model: None,
        },
        std::env::temp_dir().join(format!("mqnav-sitl-soak-{}-{name}", std::process::id())),
    );
    flight.health_interval_s = 0.5;
    SoakOptions {
        flight,
        flight_s: minutes * 60.0,
        joins,
        faults,
        memory_every_s: 20.0,
    }
}

fn sample() -> Vec<mqnav::dataset::FlightPath> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/ansfl-quadrotor-sample");
    let sel = Selection {
        paths: vec![],
        imus: vec![1],
    };
    load_dir(&dir, &sel).expect("the bundled sample loads")
}

#[test]
fn a_short_soak_survives_every_fault_in_turn_with_flat_memory() {
    let paths = sample();
    let chosen: Vec<_> = paths.iter().map(|p| (p, 0usize)).collect();
    let o = soak_options("all", 4.5, Joins::Continuous, FaultKind::ALL.to_vec());
    let r = soak::run(&chosen, &o, &|_, _| {}).expect("the soak runs");
    eprint!("{}", soak::summary(&r));
    assert!(
        r.flight_s >= 270.0 && r.segments.len() >= 10,
        "{}",
        r.flight_s
    );
    // Every kind flown at least once, and survived.
    for k in FaultKind::ALL {
        let v = r
            .by_fault
            .get(&k)
            .unwrap_or_else(|| panic!("{k:?} not flown"));
        assert!(v.segments >= 1);
    }
    assert_eq!(r.faults_survived, r.faults_injected, "{:#?}", r.segments);
    assert_eq!(
        r.faults_injected as usize,
        r.segments
            .iter()
            .filter(|s| s.fault != FaultKind::None)
            .count()
    );
    // Estimates: all but the deliberate outages' (and the withheld ones of a GNSS outage).
    assert!(
        r.produced as f64 >= 0.95 * r.expected as f64,
        "{} / {}",
        r.produced,
        r.expected
    );
    assert!(r.longest_gap_outside_outages_s < 1.5, "{:?}", r.gaps);
    assert!(r.longest_gap_s < 10.0, "{:?}", r.gaps);
    // Faults were really injected and seen by the daemon.
    assert!(
        r.link.lost > 100 && r.link.duplicated > 20 && r.link.reordered > 20,
        "{:?}",
        r.link
    );
    assert_eq!(r.reboots, 1);
    assert!(r.fixes_jumped >= 2);
    assert!(
        r.gnss_losses >= 1 && r.gnss_recoveries >= 1,
        "{:?}",
        r.statustexts
    );
    assert!(r.gnss_rejected.is_some(), "{:?}", r.daemon_health);
    let lost: u64 = r.daemon_final["lost_frames"].parse().unwrap();
    assert!(
        lost > r.link.lost / 2,
        "the daemon counts lost frames: {lost}"
    );
    // Memory: sampled from start to end, no growth beyond allocator noise (4 MB).
    let m = &r.memory;
    assert!(m.samples.len() >= 10 && m.start_kb > 1000, "{m:?}");
    assert!(m.end_kb < m.start_kb + 4096, "{m:?}");
}

#[test]
fn a_clean_soak_is_one_flight_without_resets_rejections_or_jumps() {
    // The joins are synthesised manoeuvres, consistent for a perfect IMU: with no fault at all,
    // the daemon must fly the whole concatenation as one flight.
    let paths = sample();
    let chosen: Vec<_> = paths.iter().map(|p| (p, 0usize)).collect();
    let o = soak_options("clean", 3.0, Joins::Continuous, vec![FaultKind::None]);
    let r = soak::run(&chosen, &o, &|_, _| {}).expect("the soak runs");
    assert!(
        r.produced + 2 >= r.expected,
        "{} / {}",
        r.produced,
        r.expected
    );
    assert_eq!((r.resets, r.gnss_losses), (0, 0), "{:?}", r.statustexts);
    assert_eq!(r.gnss_rejected, Some(0));
    assert_eq!(r.score.safety.unjustified, 0, "{:?}", r.score.safety);
    assert!(r.score.aided.rmse_m < 7.0, "{:?}", r.score.aided);
}

#[test]
fn after_a_long_gnss_jump_the_next_outage_is_flown_and_recovered_from() {
    // GNSS jumps and 20-s outages in turn with PROTOCOL.md's S7 sensors (barometer, receiver
    // velocity): every other jump lasts 10 s and is re-anchored on, and the next segment's outage
    // begins within seconds. The refused fixes of the jump once scaled the outage's whole
    // covariance by k ≈ 100 (the barometer's bias with it): outage maximum 178 m, poses
    // withheld through three of the nine outages and the recovery after them unmeasured.
    let paths = sample();
    let chosen: Vec<_> = paths.iter().map(|p| (p, 0usize)).collect();
    let mut o = soak_options(
        "jump-outage",
        6.0,
        Joins::Continuous,
        vec![FaultKind::GnssJump, FaultKind::GnssOutage],
    );
    o.flight.scenario.barometer = true;
    o.flight.scenario.receiver_velocity = true;
    let r = soak::run(&chosen, &o, &|_, _| {}).expect("the soak runs");
    eprint!("{}", soak::summary(&r));
    assert_eq!(r.faults_survived, r.faults_injected, "{:#?}", r.segments);
    let outages: Vec<_> = r
        .segments
        .iter()
        .filter(|s| s.fault == FaultKind::GnssOutage)
        .collect();
    assert!(outages.len() >= 8, "{}", outages.len());
    // Each recovery measured: estimates in the 10 s from the first fix after the outage.
    assert!(
        outages.iter().all(|s| s.worst_error_after_m.is_some()),
        "{outages:#?}"
    );
    // Issue 11's soak target, and its outage bound (no outage maximum above 100 m).
    let worst = r.worst_error_after_recovery_m.expect("measured");
    assert!(worst <= 20.0, "{worst:.1} m");
    assert!(r.score.outage.max_m < 100.0, "{:?}", r.score.outage);
    assert_eq!(r.score.safety.unjustified, 0, "{:?}", r.score.safety);
}
