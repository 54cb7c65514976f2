//! The sans-IO core's own cost: mqnav-sim's simulated ArduPilot flying 100 s of level flight
//! (RAW_IMU 120 Hz, ATTITUDE 10 Hz, GPS_RAW_INT 5 Hz, streamed from boot) fed as frames to
//! `Companion::handle_frame`, stepped as `mqnav_sim::pair::Pair` steps them (to the earlier of
//! the autopilot's tick and the companion's timeout, the timers run as the daemon runs them);
//! the time of each frame that produces a pose, until that pose is framed.
//! `cargo run --release --example core_timing`.

use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::tlog::{Frame, FrameVersion};
use mqnav_sim::autopilot::{Autopilot, AutopilotConfig};
use mqnav_sim::scenario::Scenario;
use std::time::Instant;

fn main() {
    let rec = mqnav_sim::flights::level_recording(100.0);
    let sc = Scenario::clean();
    // Streaming from boot: the companion's requests need no answer, so nothing goes back.
    let cfg = AutopilotConfig {
        streams_at_boot: true,
        ..AutopilotConfig::default()
    };
    let mut ap = Autopilot::new(cfg, &rec, &sc);
    let mut c = Companion::new(Default::default(), None);
    let mut out = Vec::new();
    ap.preroll(&mut out);
    let mut times = vec![];
    let mut now = rec.t0;
    while let Some(tick) = ap.next_tick() {
        now = tick.min(c.poll_timeout().unwrap_or(f64::INFINITY).max(now));
        ap.advance(now, &mut out);
        for e in out.drain(..) {
            let f = Frame::encode(FrameVersion::V2, ap.next_header(), &e.msg).raw();
            let t0 = Instant::now();
            c.handle_frame(e.t, &f);
            let mut pose = false;
            while let Some(t) = c.poll_transmit() {
                pose |= t.is_pose();
            }
            let dt = t0.elapsed().as_secs_f64() * 1e6;
            if pose {
                times.push(dt);
            }
            while c.poll_event().is_some() {}
        }
        // The deferred network update and the periodic duties, off the pose's path.
        while c.poll_timeout().is_some_and(|t| t <= now) {
            c.handle_timeout(now);
            while c.poll_transmit().is_some() {}
            while c.poll_event().is_some() {}
        }
    }
    if times.is_empty() {
        eprintln!("no poses: the companion never initialised");
        std::process::exit(1);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    println!(
        "{} poses; core time per pose-producing frame: median {:.1} µs p99 {:.1} µs",
        times.len(),
        times[times.len() / 2],
        times[times.len() * 99 / 100]
    );
}
