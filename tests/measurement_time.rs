//! Fixes fused at their measurement time (issue 13 defect 3), the companion core against the
//! simulated autopilot in one process: the receiver lags 120 ms (fixes stamped then, as ArduPilot
//! stamps GPS_RAW_INT `time_usec`) and each fix leaves the autopilot 80 ms after its stamp, so a
//! fix arrives 200 ms after it was measured. Level flight at 5 m/s with exact fixes, so that the
//! along-track error of the poses is the lag and nothing else.

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mqnav::mavlink::companion::{Companion, CompanionStats};
use mqnav::mavlink::config::DaemonConfig;
use mqnav::nav::navigator::NavStats;
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig};
use mqnav_sim::flights::exact_level_flight;
use mqnav_sim::pair::Pair;
use mqnav_sim::recording::Recording;
use mqnav_sim::scenario::Scenario;

const SPEED: f64 = 5.0;
const YAW: f64 = 0.6;
const LAG_S: f64 = 0.12;
const SEND_S: f64 = 0.08;

fn recording(secs: f64) -> Recording {
    exact_level_flight(SPEED, YAW, secs)
}

fn late_fixes() -> Scenario {
    Scenario {
        gnss_lag_s: LAG_S,
        gnss_send_delay_s: SEND_S,
        ..Scenario::clean()
    }
}

/// The mean along-track lag of the poses from 10 s to the end, s (positive: behind the truth),
/// their horizontal RMSE, m, and the counters.
fn fly(rec: &Recording, sc: &Scenario, cfg: DaemonConfig) -> (f64, f64, NavStats, CompanionStats) {
    let mut p = Pair::new(
        Autopilot::new(AutopilotConfig::default(), rec, sc),
        Companion::new(cfg, None),
    )
    .keep_sent();
    p.run();
    let along = nalgebra::Vector2::new(YAW.cos(), YAW.sin());
    let (mut lag, mut sse, mut n) = (0.0, 0.0, 0);
    for (t_rx, m) in &p.sent {
        let MavMessage::VISION_POSITION_ESTIMATE(v) = m else {
            continue;
        };
        let t = p.autopilot.dataset_time(v.usec, *t_rx).unwrap();
        if t < 10.0 {
            continue;
        }
        let truth = rec.position(t).unwrap();
        let e = nalgebra::Vector2::new(v.x as f64 - truth.x, v.y as f64 - truth.y);
        lag -= e.dot(&along) / SPEED;
        sse += e.norm_squared();
        n += 1;
    }
    // No pose: NaN, which every bound below refuses.
    let nav = *p.companion.navigator().unwrap().stats();
    (
        lag / n as f64,
        (sse / n as f64).sqrt(),
        nav,
        *p.companion.stats(),
    )
}

fn config(receiver_delay_ms: f64, max_delay_s: f64) -> DaemonConfig {
    let mut c = DaemonConfig::default();
    c.estimator.gnss.receiver_delay_ms = receiver_delay_ms;
    c.navigator.max_delay_s = max_delay_s;
    c
}

#[test]
fn late_fixes_fused_at_their_time_leave_no_along_track_lag() {
    let rec = recording(30.0);
    let sc = late_fixes();
    let (lag, rmse, nav, stats) = fly(&rec, &sc, config(LAG_S * 1e3, 0.5));
    assert!(
        lag.abs() <= 0.05,
        "lag {lag:.3} s, RMSE {rmse:.2} m, {nav:?}"
    );
    // 0.05 s at 5 m/s, with the fixes' own 1-m accuracy shrunk by fusing 150 of them.
    assert!(rmse < 0.25, "RMSE {rmse:.2} m");
    // One fix may be measured before the filter started (and is refused).
    assert!(nav.delayed_fused > 140 && nav.too_old <= 1, "{nav:?}");
    assert_eq!(stats.stamps_off_clock, 0);

    // Fused on arrival, as before: the output lags by the whole delay.
    let (lag, rmse, nav, _) = fly(&rec, &sc, config(0.0, 0.0));
    assert!(
        (lag - (LAG_S + SEND_S)).abs() < 0.05,
        "lag {lag:.3} s, RMSE {rmse:.2} m"
    );
    assert!(rmse > 0.7, "RMSE {rmse:.2} m");
    assert_eq!(nav.delayed_fused, 0);

    // The fix time taken from GPS_RAW_INT but the receiver's lag not configured: what is left
    // is that lag.
    let (lag, _, _, _) = fly(&rec, &sc, config(0.0, 0.5));
    assert!((lag - LAG_S).abs() < 0.04, "lag {lag:.3} s");
}

#[test]
fn fixes_older_than_the_history_are_refused_and_counted() {
    let rec = recording(15.0);
    // 0.6 s late with a 0.4-s history: every fix after initialisation is refused, and the
    // navigator goes to dead reckoning rather than fusing them at the wrong time.
    let sc = Scenario {
        gnss_lag_s: 0.3,
        gnss_send_delay_s: 0.3,
        ..Scenario::clean()
    };
    let (_, _, nav, _) = fly(&rec, &sc, config(300.0, 0.4));
    assert!(nav.too_old > 60 && nav.gnss_fused == 0, "{nav:?}");
}

#[test]
fn a_fix_time_off_the_imu_clock_falls_back_to_the_arrival_time() {
    let rec = recording(12.0);
    let sc = Scenario::clean();
    let mut p = Pair::new(
        Autopilot::new(AutopilotConfig::default(), &rec, &sc),
        Companion::new(config(0.0, 0.5), None),
    );
    p.run_until(6.0);
    let fused = p.companion.navigator().unwrap().stats().gnss_fused;
    // PX4 may stamp GPS_RAW_INT with UNIX time: the fix is taken at its arrival and counted.
    let truth = rec.position(6.0).unwrap();
    let g = mqnav::earth::Origin::protocol_default().to_geodetic(&truth);
    let msg = MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
        time_usec: 1_765_800_000_000_000,
        lat: (g.lat.to_degrees() * 1e7).round() as i32,
        lon: (g.lon.to_degrees() * 1e7).round() as i32,
        alt: (g.h * 1e3).round() as i32,
        fix_type: ap::GpsFixType::GPS_FIX_TYPE_3D_FIX,
        h_acc: 1000,
        v_acc: 2000,
        eph: 100,
        epv: 200,
        vel: u16::MAX,
        cog: u16::MAX,
        ..Default::default()
    });
    p.inject(6.0, &msg);
    assert_eq!(p.companion.stats().stamps_off_clock, 1);
    let nav = *p.companion.navigator().unwrap().stats();
    assert_eq!(nav.gnss_fused, fused + 1, "{nav:?}");
    assert_eq!(nav.too_old, 0);
}
