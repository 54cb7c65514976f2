//! MAVLink 2 message signing (<https://mavlink.io/en/guide/message_signing.html>), both ways:
//! [`sign`] for what we send (the [`crate::mavlink::transmit::Framer`]) and [`Verifier`] for what
//! arrives (the [`crate::mavlink::companion::Companion`]). Off the wall clock: the crate's
//! `SigningData::verify_signature` reads `SystemTime::now()`, which the sans-IO core must not, so
//! the replay rule is kept here on the frames' own timestamps.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use std::collections::HashMap;

/// The key and our link id.
#[derive(Clone)]
pub struct Signing {
    pub key: [u8; 32],
    pub link_id: u8,
}

impl std::fmt::Debug for Signing {
    // The key is never printed.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("link_id", &self.link_id)
            .finish_non_exhaustive()
    }
}

/// MAVLink 2's incompatibility flag of a signed frame.
pub const IFLAG_SIGNED: u8 = 0x01;

/// The signing timestamp's epoch, 1 January 2015, as UNIX time.
pub const SIGNING_EPOCH_UNIX_S: f64 = 1_420_070_400.0;

/// The signing timestamp's unit, s (10 µs).
pub const TIMESTAMP_UNIT_S: f64 = 1e-5;

/// A new stream may start at most this far behind the newest timestamp seen, in timestamp units
/// (the specification's one minute).
const NEW_STREAM_WINDOW: u64 = 60 * 100_000;

/// The signature timestamp is 48 bits.
const TIMESTAMP_MASK: u64 = 0xFFFF_FFFF_FFFF;

/// `msg` framed and signed with `signing` at `timestamp` (10 µs since [`SIGNING_EPOCH_UNIX_S`]).
pub fn sign(
    header: MavHeader,
    msg: &MavMessage,
    signing: &Signing,
    timestamp: u64,
) -> MAVLinkV2MessageRaw {
    let mut frame = MAVLinkV2MessageRaw::new();
    frame.serialize_message_for_signing(header, msg);
    frame
        .signature_timestamp_bytes_mut()
        .copy_from_slice(&(timestamp & TIMESTAMP_MASK).to_le_bytes()[..6]);
    *frame.signature_link_id_mut() = signing.link_id;
    let mut sig = [0u8; 6];
    frame.calculate_signature(&signing.key, &mut sig);
    frame.signature_value_mut().copy_from_slice(&sig);
    frame
}

/// Whether a frame carries a signature.
pub fn is_signed(frame: &MAVLinkV2MessageRaw) -> bool {
    frame.incompatibility_flags() & IFLAG_SIGNED != 0
}

/// What [`Verifier::check`] found of a signed frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    /// The signature does not match our key (most likely the sender's key differs).
    BadSignature,
    /// A valid signature on an old timestamp: not after its stream's last one, or a new stream
    /// more than a minute behind the newest timestamp seen.
    Replayed,
}

/// Incoming signature checks and the replay rule, per (link id, system, component) stream.
#[derive(Clone)]
pub struct Verifier {
    key: [u8; 32],
    streams: HashMap<(u8, u32, u8), u64>,
    /// The newest timestamp of an accepted frame.
    newest: u64,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Verifier")
            .field("streams", &self.streams.len())
            .field("newest", &self.newest)
            .finish_non_exhaustive()
    }
}

impl Verifier {
    pub fn new(key: [u8; 32]) -> Self {
        Self {
            key,
            streams: HashMap::new(),
            newest: 0,
        }
    }

    /// Check a signed frame; an accepted one advances its stream.
    pub fn check(&mut self, frame: &MAVLinkV2MessageRaw) -> Verdict {
        let mut sig = [0u8; 6];
        frame.calculate_signature(&self.key, &mut sig);
        if sig != frame.signature_value() {
            return Verdict::BadSignature;
        }
        // The signature is checked first: a forged frame must not move a stream's timestamp,
        // and a wrong key is told apart from a replay.
        let t = frame.signature_timestamp();
        let stream = (
            frame.signature_link_id(),
            frame.system_id(),
            frame.component_id(),
        );
        let fresh = match self.streams.get(&stream) {
            Some(&last) => t > last,
            None => t + NEW_STREAM_WINDOW >= self.newest,
        };
        if !fresh {
            return Verdict::Replayed;
        }
        self.streams.insert(stream, t);
        self.newest = self.newest.max(t);
        Verdict::Accepted
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::{SigningConfig, SigningData};

    fn header(component_id: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id,
            sequence: 0,
        }
    }

    fn now_stamp() -> u64 {
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        ((unix - SIGNING_EPOCH_UNIX_S) / TIMESTAMP_UNIT_S) as u64
    }

    #[test]
    fn signatures_agree_with_the_crates_independent_check() {
        let s = Signing {
            key: [9u8; 32],
            link_id: 4,
        };
        let hb = crate::mavlink::encode::heartbeat();
        let f = sign(header(1), &hb, &s, now_stamp());
        assert!(is_signed(&f) && f.signature_link_id() == 4);
        // The crate's verifier (on the wall clock: a current timestamp passes its replay rule).
        let crate_ok = |key| {
            SigningData::from_config(SigningConfig::new(key, 0, false, false)).verify_signature(&f)
        };
        assert!(crate_ok([9u8; 32]) && !crate_ok([1u8; 32]));
        assert_eq!(Verifier::new([9u8; 32]).check(&f), Verdict::Accepted);
        assert_eq!(Verifier::new([1u8; 32]).check(&f), Verdict::BadSignature);
    }

    #[test]
    fn replay_rule_per_stream_and_for_new_streams() {
        let s = Signing {
            key: [3u8; 32],
            link_id: 0,
        };
        let hb = crate::mavlink::encode::heartbeat();
        let t0 = 10 * NEW_STREAM_WINDOW;
        let mut v = Verifier::new(s.key);
        let a = sign(header(1), &hb, &s, t0);
        assert_eq!(v.check(&a), Verdict::Accepted);
        assert_eq!(v.check(&a), Verdict::Replayed, "the same frame again");
        assert_eq!(
            v.check(&sign(header(1), &hb, &s, t0 - 1)),
            Verdict::Replayed,
            "older on its stream"
        );
        assert_eq!(
            v.check(&sign(header(1), &hb, &s, t0 + 1)),
            Verdict::Accepted
        );
        // Another component is its own stream: within the minute it may start behind...
        assert_eq!(
            v.check(&sign(header(2), &hb, &s, t0 + 1 - NEW_STREAM_WINDOW)),
            Verdict::Accepted
        );
        // ...beyond it not.
        assert_eq!(
            v.check(&sign(header(3), &hb, &s, t0 - NEW_STREAM_WINDOW)),
            Verdict::Replayed
        );
        // A forged frame with a later timestamp does not move the stream on.
        let forged = sign(
            header(1),
            &hb,
            &Signing {
                key: [4u8; 32],
                ..s.clone()
            },
            t0 + 100,
        );
        assert_eq!(v.check(&forged), Verdict::BadSignature);
        assert_eq!(
            v.check(&sign(header(1), &hb, &s, t0 + 2)),
            Verdict::Accepted
        );
    }
}
