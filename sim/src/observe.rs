//! What the harness hears from the daemon: estimates (VISION_POSITION_ESTIMATE, ODOMETRY), status
//! texts, heartbeats, and counts of everything else. Sans-IO: fed decoded frames.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, Message};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum EstimateKind {
    VisionPositionEstimate,
    Odometry,
}

/// One estimate as received.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub kind: EstimateKind,
    /// Replay time when it arrived, s.
    pub received_t: f64,
    /// The sample time it refers to, on the autopilot's clock (µs since boot).
    pub usec: u64,
    /// NED metres about the autopilot's origin.
    pub p: [f64; 3],
    /// Position variances (covariance indices 0, 6, 11), m².
    pub var: [f64; 3],
    /// The north-east covariance (index 1 of the upper triangle), m²: the horizontal NEES needs
    /// the whole 2×2 block, as `mqnav eval` scores it.
    pub cov_ne: f64,
    pub reset_counter: u8,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Observed {
    #[serde(skip)]
    pub estimates: Vec<Estimate>,
    pub statustexts: Vec<(f64, String)>,
    pub heartbeats: u64,
    /// Messages received by name.
    pub received: BTreeMap<String, u64>,
    /// Bytes that were not a MAVLink frame, and frames that did not decode.
    pub garbage_bytes: u64,
    pub undecodable: u64,
    /// Estimates with a NaN or infinite position or variance.
    pub non_finite: u64,
}

impl Observed {
    pub fn on_message(&mut self, t: f64, h: MavHeader, msg: &MavMessage) {
        *self
            .received
            .entry(msg.message_name().to_string())
            .or_default() += 1;
        let mut push = |e: Estimate| {
            if e.p.iter().chain(&e.var).all(|x| x.is_finite()) && e.cov_ne.is_finite() {
                self.estimates.push(e);
            } else {
                self.non_finite += 1;
            }
        };
        match msg {
            MavMessage::VISION_POSITION_ESTIMATE(v) => push(Estimate {
                kind: EstimateKind::VisionPositionEstimate,
                received_t: t,
                usec: v.usec,
                p: [v.x as f64, v.y as f64, v.z as f64],
                var: [0, 6, 11].map(|i| v.covariance[i] as f64),
                cov_ne: v.covariance[1] as f64,
                reset_counter: v.reset_counter,
            }),
            MavMessage::ODOMETRY(o) => push(Estimate {
                kind: EstimateKind::Odometry,
                received_t: t,
                usec: o.time_usec,
                p: [o.x as f64, o.y as f64, o.z as f64],
                var: [0, 6, 11].map(|i| o.pose_covariance[i] as f64),
                cov_ne: o.pose_covariance[1] as f64,
                reset_counter: o.reset_counter,
            }),
            MavMessage::STATUSTEXT(s) => {
                let text = String::from_utf8_lossy(&s.text[..])
                    .trim_end_matches('\0')
                    .to_string();
                self.statustexts.push((t, text));
            }
            MavMessage::HEARTBEAT(_) => {
                let _ = h;
                self.heartbeats += 1;
            }
            _ => {}
        }
    }

    /// The estimates to score: VPE if the daemon sent any, else ODOMETRY.
    pub fn scored(&self) -> Vec<Estimate> {
        let vpe = self
            .estimates
            .iter()
            .any(|e| e.kind == EstimateKind::VisionPositionEstimate);
        let want = if vpe {
            EstimateKind::VisionPositionEstimate
        } else {
            EstimateKind::Odometry
        };
        self.estimates
            .iter()
            .filter(|e| e.kind == want)
            .copied()
            .collect()
    }
}
