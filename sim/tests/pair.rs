//! Flights through the in-process pair: the real simulated autopilot and the real companion core.

use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::config::DaemonConfig;
use mqnav::nav::aiding::gnss::GnssModel;
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig};
use mqnav_sim::flights::level_flight;
use mqnav_sim::pair::Pair;
use mqnav_sim::recording::Recording;
use mqnav_sim::scenario::Scenario;

/// GNSS throughout: poses at the output rate, following the truth better than the raw fixes.
#[test]
fn a_gnss_aided_level_flight_gives_poses_at_30_hz_within_the_fix_noise() {
    let path = level_flight(3.0, 0.6, 60.0);
    let rec = Recording::new(&path, 0, &GnssModel::default(), 0).unwrap();
    let sc = Scenario::clean();
    let ap = Autopilot::new(AutopilotConfig::default(), &rec, &sc);
    let mut pair = Pair::new(ap, Companion::new(DaemonConfig::default(), None));
    pair.run();
    let est = pair.estimates();
    // Initialisation waits for the first fix (1 Hz) and ATTITUDE: then 30 Hz to the end.
    assert!(
        (1650..=1800).contains(&est.len()),
        "{} estimates",
        est.len()
    );
    let mut se = 0.0;
    for (t, p, var) in &est {
        let truth = rec.position(*t).unwrap();
        se += (p[0] - truth.x).powi(2) + (p[1] - truth.y).powi(2);
        assert!(var.iter().all(|v| *v > 0.0));
    }
    let rmse_h = (se / est.len() as f64).sqrt();
    // Better than the receiver: the fixes' own horizontal error (σ·√2 = 4.2 m RMS expected).
    let raw: Vec<f64> = rec
        .fixes
        .iter()
        .map(|f| (f.p_n - rec.position(f.t).unwrap()).xy().norm_squared())
        .collect();
    let raw_rms = (raw.iter().sum::<f64>() / raw.len() as f64).sqrt();
    assert!(
        rmse_h < 0.85 * raw_rms,
        "horizontal RMSE {rmse_h:.2} m against the fixes' {raw_rms:.2} m"
    );
    assert!(
        pair.texts().contains(&"mqnav: initialised, GNSS-aided"),
        "{:?}",
        pair.texts()
    );
}

/// GNSS lost after 10 s (PROTOCOL.md's S6): the companion says so and keeps sending poses.
#[test]
fn an_outage_is_announced_and_dead_reckoned_through() {
    let path = level_flight(3.0, 0.6, 40.0);
    let rec = Recording::new(&path, 0, &GnssModel::default(), 1).unwrap();
    let sc = Scenario::default();
    let ap = Autopilot::new(AutopilotConfig::default(), &rec, &sc);
    let mut pair = Pair::new(ap, Companion::new(DaemonConfig::default(), None));
    pair.run();
    assert!(
        pair.texts()
            .contains(&"mqnav: GNSS lost: inertial dead reckoning"),
        "{:?}",
        pair.texts()
    );
    // The same, as the typed event a shell reacts to.
    use mqnav::mavlink::companion::Event;
    use mqnav::nav::navigator::Mode;
    let lost: Vec<f64> = pair
        .events
        .iter()
        .filter(|(_, e)| {
            matches!(
                e,
                Event::ModeChanged {
                    to: Mode::DeadReckoning,
                    ..
                }
            )
        })
        .map(|(t, _)| *t)
        .collect();
    // navigator.gnss_timeout_s (2.5 s) after the last fix at 10 s.
    assert!(
        lost.len() == 1 && (12.0..13.5).contains(&lost[0]),
        "dead reckoning entered at {lost:?}"
    );
    // Dead reckoning from 12.5 s (GNSS timeout) until the uncertainty passes the output bound.
    let dr = pair
        .estimates()
        .into_iter()
        .filter(|e| e.0 > 12.5 && e.0 < 15.0)
        .count();
    assert!(dr > 60, "{dr} estimates in 12.5–15 s");
}

/// Withholding says why in numbers that read right: the σ shown is above the bound shown.
#[test]
fn a_withheld_position_is_announced_with_a_sigma_above_the_bound() {
    let path = level_flight(3.0, 0.6, 40.0);
    let rec = Recording::new(&path, 0, &GnssModel::default(), 1).unwrap();
    let sc = Scenario::default();
    let ap = Autopilot::new(AutopilotConfig::default(), &rec, &sc);
    let mut cfg = DaemonConfig::default();
    cfg.output.max_horizontal_sigma_m = 10.0;
    let mut pair = Pair::new(ap, Companion::new(cfg, None));
    pair.run();
    let text = pair
        .texts()
        .into_iter()
        .find(|t| t.starts_with("mqnav: position withheld"))
        .expect("withheld in a 30-s outage with a 10-m bound")
        .to_string();
    let nums: Vec<f64> = text
        .split(' ')
        .filter_map(|w| w.parse::<f64>().ok())
        .collect();
    assert_eq!(nums.len(), 2, "{text}");
    assert!(nums[0] > nums[1] && nums[1] == 10.0, "{text}");
}
