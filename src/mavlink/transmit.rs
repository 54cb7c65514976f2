//! Outgoing frames, finished: the core owns the MAVLink 2 header (our component 197 of the
//! autopilot's system), the sequence numbers and signing, so that the link, the tlog, the fuzzer
//! and the harness all see the same bytes.

pub use crate::mavlink::signing::Signing;
use crate::mavlink::signing::{self, SIGNING_EPOCH_UNIX_S, TIMESTAMP_UNIT_S};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, Message};

/// One finished MAVLink 2 frame to send.
#[derive(Clone, Copy)]
pub struct Transmit {
    frame: MAVLinkV2MessageRaw,
}

impl Transmit {
    /// The bytes on the wire (with the signature when signed).
    pub fn bytes(&self) -> &[u8] {
        self.frame.raw_bytes()
    }
    pub fn frame(&self) -> &MAVLinkV2MessageRaw {
        &self.frame
    }
    pub fn message_id(&self) -> u32 {
        self.frame.message_id()
    }
    pub fn sequence(&self) -> u8 {
        self.frame.sequence()
    }
    pub fn signed(&self) -> bool {
        signing::is_signed(&self.frame)
    }
    /// A pose (VISION_POSITION_ESTIMATE or ODOMETRY), whose latency the daemon measures.
    pub fn is_pose(&self) -> bool {
        use mavlink::dialects::ardupilotmega as ap;
        use mavlink::MessageData as _;
        matches!(
            self.message_id(),
            ap::VISION_POSITION_ESTIMATE_DATA::ID | ap::ODOMETRY_DATA::ID
        )
    }
    /// The message it carries (for tests, the fuzzer and the harness).
    pub fn decode(&self) -> Result<MavMessage, mavlink::error::ParserError> {
        MavMessage::parse(
            mavlink::MavlinkVersion::V2,
            self.frame.message_id(),
            self.frame.payload(),
        )
    }
}

impl std::fmt::Debug for Transmit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transmit")
            .field("message_id", &self.message_id())
            .field("sequence", &self.sequence())
            .field("len", &self.bytes().len())
            .finish()
    }
}

/// Frames messages: header, sequence, signature.
#[derive(Debug, Clone)]
pub struct Framer {
    sequence: u8,
    signing: Option<Signing>,
    /// UNIX time minus host time, s (the shell's wall clock; signing timestamps follow it).
    unix_minus_host_s: f64,
    /// The last signing timestamp used, 10 µs since the epoch: each frame's is larger.
    timestamp: u64,
}

impl Framer {
    pub fn new(signing: Option<Signing>) -> Self {
        Self {
            sequence: 0,
            signing,
            unix_minus_host_s: 0.0,
            timestamp: 0,
        }
    }

    /// The wall clock reads `unix_s` at host time `now`.
    pub fn set_unix_time(&mut self, now: f64, unix_s: f64) {
        if (unix_s - now).is_finite() {
            self.unix_minus_host_s = unix_s - now;
        }
    }

    pub fn frame(&mut self, now: f64, system_id: u8, msg: &MavMessage) -> Transmit {
        let header = MavHeader {
            system_id: system_id.into(),
            component_id: crate::mavlink::encode::COMPONENT_ID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let frame = match &self.signing {
            None => {
                let mut frame = MAVLinkV2MessageRaw::new();
                frame.serialize_message(header, msg);
                frame
            }
            Some(s) => {
                let wall = (now + self.unix_minus_host_s - SIGNING_EPOCH_UNIX_S) / TIMESTAMP_UNIT_S;
                // Never backwards, never repeated (a saturating cast: NaN and negatives are 0).
                let stamp = (wall.max(0.0) as u64).max(self.timestamp + 1) & 0xFFFF_FFFF_FFFF;
                self.timestamp = stamp;
                signing::sign(header, msg, s, stamp)
            }
        };
        Transmit { frame }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::{SigningConfig, SigningData};

    #[test]
    fn frames_are_numbered_and_signed_as_the_crate_verifies_them() {
        let key = [7u8; 32];
        let mut f = Framer::new(Some(Signing { key, link_id: 3 }));
        let now_unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        f.set_unix_time(0.0, now_unix);
        let hb = crate::mavlink::encode::heartbeat();
        let a = f.frame(0.0, 1, &hb);
        let b = f.frame(0.0, 1, &hb);
        assert_eq!((a.sequence(), b.sequence()), (0, 1));
        assert!(a.signed() && a.frame().signature_link_id() == 3);
        assert!(b.frame().signature_timestamp() > a.frame().signature_timestamp());
        let verify = SigningData::from_config(SigningConfig::new(key, 0, false, false));
        assert!(verify.verify_signature(a.frame()) && verify.verify_signature(b.frame()));
        let wrong = SigningData::from_config(SigningConfig::new([8u8; 32], 0, false, false));
        assert!(!wrong.verify_signature(a.frame()));
        assert!(matches!(a.decode(), Ok(MavMessage::HEARTBEAT(_))));
        assert_eq!(a.frame().component_id(), 197);
        // Unsigned: a plain MAVLink 2 frame.
        let u = Framer::new(None).frame(0.0, 1, &hb);
        assert!(!u.signed() && u.bytes().len() == 12 + 9);
    }
}
