//! mqnavd's side of a flight, read back from the tlog it wrote (every frame both ways): the
//! poses it sent, its STATUSTEXTs and EKF source-set commands on the autopilot's clock (the
//! latest IMU timestamp it had received), and for each autopilot (re)boot the wall time from
//! the first HEARTBEAT to the first pose after it.

use super::record::{Pose, Record};
use anyhow::{Context, Result};
use mavlink::dialects::ardupilotmega::*;
use mqnav::mavlink::tlog::TlogReader;
use std::path::Path;

/// mqnavd's component id (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
const OURS: u8 = 197;

/// One (re)boot of the autopilot as mqnavd saw it, wall time (tlog clock), s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Boot {
    pub first_heartbeat_s: f64,
    /// The first GPS_GLOBAL_ORIGIN it reported after it: its EKF has an origin again.
    pub first_origin_s: Option<f64>,
    /// The first pose after it (None: none before the log ends).
    pub first_pose_s: Option<f64>,
}

#[derive(Debug, Clone, Default)]
pub struct DaemonLog {
    pub poses: Vec<Pose>,
    /// When each pose was sent, wall time (tlog clock), s.
    pub pose_wall_s: Vec<f64>,
    /// (flight time, text) of mqnavd's STATUSTEXTs.
    pub texts: Vec<(f64, String)>,
    /// (flight time, set) of each MAV_CMD_SET_EKF_SOURCE_SET it sent (resends included).
    pub source_sets: Vec<(f64, u8)>,
    pub boots: Vec<Boot>,
}

impl DaemonLog {
    /// The source-set changes: consecutive commands for the same set merged, the first kept.
    pub fn switches(&self) -> Vec<(f64, u8)> {
        let mut out: Vec<(f64, u8)> = Vec::new();
        for &(t, s) in &self.source_sets {
            if out.last().map(|x| x.1) != Some(s) {
                out.push((t, s));
            }
        }
        out
    }
}

/// Read `file`; `base` is the flight time of the autopilot's boot mqnavd first heard.
pub fn read(file: &Path, base: f64) -> Result<DaemonLog> {
    let f = std::fs::File::open(file).with_context(|| format!("opening {}", file.display()))?;
    let mut clock = Record::default();
    let mut log = DaemonLog::default();
    let mut last_heard: Option<f64> = None;
    for rec in TlogReader::new(std::io::BufReader::new(f)) {
        let Ok(rec) = rec else { continue };
        let Ok(msg) = &rec.message else { continue };
        let h = rec.frame.header();
        let wall = rec.timestamp_us as f64 * 1e-6;
        if h.component_id != OURS {
            clock.on_message(&h, msg);
            // A (re)boot: the first HEARTBEAT, or one after a second of silence (SITL
            // re-executes itself; a board goes quiet while it restarts).
            let silent = last_heard.is_none_or(|t| wall - t >= 1.0);
            if matches!(msg, MavMessage::HEARTBEAT(_)) && silent {
                log.boots.push(Boot {
                    first_heartbeat_s: wall,
                    first_origin_s: None,
                    first_pose_s: None,
                });
            }
            if let (MavMessage::GPS_GLOBAL_ORIGIN(_), Some(b)) = (msg, log.boots.last_mut()) {
                b.first_origin_s.get_or_insert(wall);
            }
            if matches!(msg, MavMessage::HEARTBEAT(_)) || !silent {
                last_heard = Some(wall);
            }
            continue;
        }
        let now = base + clock.now();
        match msg {
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                let p = Pose::from_vpe(base + clock.flight_time(v.usec as f64 * 1e-6), v);
                log.poses.push(p);
                log.pose_wall_s.push(wall);
                if let Some(b) = log.boots.last_mut() {
                    b.first_pose_s.get_or_insert(wall);
                }
            }
            MavMessage::STATUSTEXT(s) => log.texts.push((
                now,
                String::from_utf8_lossy(&s.text[..])
                    .trim_end_matches('\0')
                    .to_string(),
            )),
            MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_SET_EKF_SOURCE_SET => {
                log.source_sets.push((now, c.param1 as u8))
            }
            _ => {}
        }
    }
    Ok(log)
}
