//! What goes wrong during a replay: the GNSS outage schedule and the injected faults, all in
//! seconds after the replay start t0 (the protocol's t0, see [`crate::recording`]), all seeded.
//!
//! Default: PROTOCOL.md's S6, GNSS for the first 10 s, then none to the end
//! ([`mqnav::eval::OUTAGE_AFTER_S`]), so the daemon's outage figure compares with `mqnav eval`'s
//! S6 on the same path, IMU and draw: the fixes at t0 + 1 … t0 + 10 s are sent, the outage is scored
//! from t0 + 10 s. The daemon initialises from the first of them (position ±3 m, velocity from the
//! fix's ground speed and course), where `eval` starts from the reference state at t0.
//!
//! Spec syntax (command line and tests): a window is `START` (to the end) or `START+DURATION`;
//! a GNSS jump adds `:N/E/D` metres (or `:N` for north only).

use mqnav::frames::Vec3;

/// A stretch of replay time, seconds after t0; `dur` None: to the end.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Window {
    pub start: f64,
    pub dur: Option<f64>,
}

impl Window {
    pub fn end(&self) -> f64 {
        self.dur.map_or(f64::INFINITY, |d| self.start + d)
    }
    /// Whether relative time `r` lies inside [start, end).
    pub fn contains(&self, r: f64) -> bool {
        r >= self.start - 1e-9 && r < self.end() - 1e-9
    }
}

impl std::str::FromStr for Window {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let num = |x: &str, what: &str| -> Result<f64, String> {
            let v: f64 = x
                .trim()
                .parse()
                .map_err(|_| format!("{s:?}: {what} {x:?} is not a number of seconds"))?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{s:?}: {what} must be finite and ≥ 0"));
            }
            Ok(v)
        };
        match s.split_once('+') {
            Some((a, b)) => Ok(Window {
                start: num(a, "start")?,
                dur: Some(num(b, "duration")?),
            }),
            None => Ok(Window {
                start: num(s, "start")?,
                dur: None,
            }),
        }
    }
}

/// A spoofing-like GNSS jump: every fix inside the window is moved by `offset_m` (NED).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Jump {
    pub window: Window,
    pub offset_m: [f64; 3],
}

impl std::str::FromStr for Jump {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (w, off) = s
            .split_once(':')
            .ok_or_else(|| format!("{s:?}: expected START+DURATION:N/E/D metres"))?;
        let parts: Vec<&str> = off.split('/').collect();
        let mut o = [0.0; 3];
        if parts.is_empty() || parts.len() > 3 {
            return Err(format!("{s:?}: offset is N, N/E or N/E/D metres"));
        }
        for (k, p) in parts.iter().enumerate() {
            o[k] = p
                .trim()
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| format!("{s:?}: offset component {p:?} is not a number"))?;
        }
        Ok(Jump {
            window: w.parse()?,
            offset_m: o,
        })
    }
}

/// An autopilot reboot: at `at` s its clock restarts at 0, it is silent for `downtime_s`, then
/// comes back with its boot-time stream settings (requested intervals are forgotten).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Reboot {
    pub at: f64,
    pub downtime_s: f64,
}

impl std::str::FromStr for Reboot {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let w: Window = s.parse()?;
        Ok(Reboot {
            at: w.start,
            downtime_s: w.dur.unwrap_or(1.0),
        })
    }
}

/// Faults of the link from the autopilot to the daemon (one frame per datagram).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LinkFaults {
    /// Frames lost at random, percent.
    pub loss_pct: f64,
    /// Constant latency, s.
    pub latency_s: f64,
    /// Extra latency uniform in [0, jitter_s]; order is kept (a serial or radio link), see
    /// `reorder_pct` for reordering.
    pub jitter_s: f64,
    /// Frames delivered after the frame that follows them, percent.
    pub reorder_pct: f64,
    /// Frames delivered twice, percent.
    pub duplicate_pct: f64,
}

impl LinkFaults {
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("loss", self.loss_pct),
            ("reorder", self.reorder_pct),
            ("duplicate", self.duplicate_pct),
        ] {
            if !(0.0..=100.0).contains(&v) {
                return Err(format!("{name} must be a percentage in [0, 100], not {v}"));
            }
        }
        for (name, v) in [("latency", self.latency_s), ("jitter", self.jitter_s)] {
            if !(v.is_finite() && (0.0..=10.0).contains(&v)) {
                return Err(format!("{name} must be in [0, 10 000] ms"));
            }
        }
        Ok(())
    }
}

/// Everything scheduled for one replay.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scenario {
    pub outages: Vec<Window>,
    /// What the receiver reports in an outage: fixes with fix_type NO_FIX (as autopilots keep
    /// sending GPS_RAW_INT), or no GPS_RAW_INT at all.
    pub outage_silent: bool,
    pub jumps: Vec<Jump>,
    /// The IMU stream stops (sensor dropout; ATTITUDE continues).
    pub imu_gaps: Vec<Window>,
    pub reboots: Vec<Reboot>,
    /// No traffic either way (the barrier of lockstep mode excepted).
    pub link_drops: Vec<Window>,
    pub link: LinkFaults,
    /// Seed of the link faults' random draws.
    pub seed: u64,
    /// PROTOCOL.md's S7 sensors: the autopilot streams its barometer (SCALED_PRESSURE, or
    /// HIGHRES_IMU's pressure on PX4) throughout, and the receiver reports its velocity with an
    /// accuracy. Off (S1–S6, today's runs): no barometer, and GPS_RAW_INT's velocity is the
    /// reference without an accuracy (the daemon initialises from it but never fuses it).
    pub barometer: bool,
    pub receiver_velocity: bool,
    /// The receiver's lag: a fix measured at t reaches the autopilot, and is stamped
    /// (GPS_RAW_INT `time_usec`), at t + lag (ArduPilot SITL's `SIM_GPS1_LAG_MS`), s.
    pub gnss_lag_s: f64,
    /// From that stamp to the message leaving the autopilot (its stream's phase), s.
    pub gnss_send_delay_s: f64,
    /// The vehicle stands on the ground, disarmed: the autopilot's HEARTBEAT is not armed and
    /// its EXTENDED_SYS_STATE says ON_GROUND. Elsewhere it is armed and, a multirotor, IN_AIR
    /// (the datasets are flights). The recording must be at rest there for this to be true.
    pub on_ground: Vec<Window>,
}

impl Default for Scenario {
    /// PROTOCOL.md's S6: GNSS for 10 s, then an outage to the end; nothing else.
    fn default() -> Self {
        Self {
            outages: vec![Window {
                start: mqnav::eval::OUTAGE_AFTER_S,
                dur: None,
            }],
            outage_silent: false,
            jumps: vec![],
            imu_gaps: vec![],
            reboots: vec![],
            link_drops: vec![],
            link: LinkFaults::default(),
            seed: 0,
            barometer: false,
            receiver_velocity: false,
            gnss_lag_s: 0.0,
            gnss_send_delay_s: 0.0,
            on_ground: vec![],
        }
    }
}

impl Scenario {
    /// No outage and no fault: GNSS throughout, a clean link (the default is PROTOCOL.md's S6).
    pub fn clean() -> Self {
        Self {
            outages: vec![],
            ..Self::default()
        }
    }

    /// PROTOCOL.md's S7: S6's outage with the barometer and the receiver's velocity.
    pub fn s7() -> Self {
        Self {
            barometer: true,
            receiver_velocity: true,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        self.link.validate()?;
        for (name, v) in [
            ("GNSS lag", self.gnss_lag_s),
            ("GNSS send delay", self.gnss_send_delay_s),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(format!("{name} must be in [0, 1000] ms"));
            }
        }
        let mut r: Vec<f64> = self.reboots.iter().map(|x| x.at).collect();
        r.sort_by(f64::total_cmp);
        if r.windows(2).any(|w| w[1] - w[0] < 1.0) {
            return Err("reboots must be at least 1 s apart".into());
        }
        if self
            .reboots
            .iter()
            .any(|x| x.downtime_s.partial_cmp(&60.0) != Some(std::cmp::Ordering::Less))
        {
            return Err("a reboot's downtime must be under 60 s".into());
        }
        Ok(())
    }

    /// Whether relative time r is in an outage (for scoring: from the start on).
    pub fn in_outage(&self, r: f64) -> bool {
        self.outages.iter().any(|w| w.contains(r))
    }
    /// Whether the receiver's fix of relative time r is withheld. A fix at exactly an outage's
    /// start is still sent: "GNSS for the first 10 s" includes the fix at 10 s, as in `mqnav
    /// eval` S6, whose scoring starts at that same instant.
    pub fn fix_withheld(&self, r: f64) -> bool {
        self.outages
            .iter()
            .any(|w| r > w.start + 1e-9 && r <= w.end() + 1e-9)
    }
    /// The jump offset at relative time r (the sum of overlapping jumps).
    pub fn jump_at(&self, r: f64) -> Option<Vec3> {
        let mut v = None;
        for j in self.jumps.iter().filter(|j| j.window.contains(r)) {
            *v.get_or_insert(Vec3::zeros()) += Vec3::from(j.offset_m);
        }
        v
    }
    pub fn in_imu_gap(&self, r: f64) -> bool {
        self.imu_gaps.iter().any(|w| w.contains(r))
    }
    pub fn link_down(&self, r: f64) -> bool {
        self.link_drops.iter().any(|w| w.contains(r))
    }
    pub fn on_ground_at(&self, r: f64) -> bool {
        self.on_ground.iter().any(|w| w.contains(r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!(
            "10".parse::<Window>().unwrap(),
            Window {
                start: 10.0,
                dur: None
            }
        );
        let w: Window = "12.5+3".parse().unwrap();
        assert!(w.contains(12.5) && w.contains(15.49) && !w.contains(15.5) && !w.contains(12.4));
        assert!("x+3".parse::<Window>().unwrap_err().contains("start"));
        assert!("-1".parse::<Window>().is_err());
        let j: Jump = "15+2.5:30".parse().unwrap();
        assert_eq!(j.offset_m, [30.0, 0.0, 0.0]);
        let j: Jump = "15+2.5:0/-20/5".parse().unwrap();
        assert_eq!(j.offset_m, [0.0, -20.0, 5.0]);
        assert!("15+2".parse::<Jump>().is_err());
        assert!("15+2:1/2/3/4".parse::<Jump>().is_err());
        assert!("15+2:nan".parse::<Jump>().is_err());
        let r: Reboot = "20".parse().unwrap();
        assert_eq!((r.at, r.downtime_s), (20.0, 1.0));
        let r: Reboot = "20+0.5".parse().unwrap();
        assert_eq!(r.downtime_s, 0.5);
    }

    #[test]
    fn default_is_protocol_s6_and_queries_follow_the_windows() {
        let mut s = Scenario::default();
        assert!(!s.in_outage(9.99) && s.in_outage(10.0) && s.in_outage(1e6));
        assert!(!s.fix_withheld(10.0) && s.fix_withheld(11.0));
        s.jumps = vec!["5+2:10".parse().unwrap(), "6+2:0/3".parse().unwrap()];
        assert_eq!(s.jump_at(4.9), None);
        assert_eq!(s.jump_at(6.5), Some(Vec3::new(10.0, 3.0, 0.0)));
        s.link.loss_pct = 120.0;
        assert!(s.validate().is_err());
        s.link.loss_pct = 20.0;
        s.reboots = vec!["5".parse().unwrap(), "5.5".parse().unwrap()];
        assert!(s.validate().is_err());
    }
}
