//! Telemetry logs (tlogs), sans-IO over `Read`/`Write`: the format MAVProxy and QGroundControl
//! record, repeated records of
//!
//! ```text
//! [u64 big-endian: µs since the UNIX epoch][one raw MAVLink v1 (0xFE) or v2 (0xFD) frame]
//! ```
//!
//! with nothing else in the file (no header, no index). The `mavlink` crate's `file:` connection
//! reads such files but drops the timestamps, and a reader that trusts every byte panics or stops
//! on the first torn record, so this module frames records itself:
//!
//! * [`TlogWriter`] appends records (raw frame bytes, or a message it serialises);
//! * [`TlogReader`] yields every intact record with its timestamp, byte offset, the frame
//!   ([`Frame`]: bytes, header fields, [`Frame::raw`] as the crate's `MAVLinkMessageRaw`) and the
//!   decoded [`MavMessage`]. Damage is an `Err` item naming the byte offset, counted in
//!   [`TlogReader::stats`], after which the reader resynchronises on the next record whose frame has
//!   a valid checksum; it never panics on any input.
//!
//! [`parse_frame`] is the same framing for one frame without the timestamp (a UDP datagram).

use crate::mavlink::signing::{self, Signing};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader};
use mavlink::{MavlinkVersion, Message};
use std::io::{self, Read, Write};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const IFLAG_SYSID32: u8 = 0x02;
/// Largest frame: MAVLink 2 with the 32-bit system id extension, 255-byte payload, signature.
pub const MAX_FRAME_LEN: usize = 1 + 12 + 255 + 2 + 13;
/// A timestamp this far from the previous record's (µs, ~11.6 days) is taken as garbage while
/// resynchronising: the 16-bit checksum alone lets one random candidate in 65,536 through.
const RESYNC_MAX_STEP_US: u64 = 1_000_000_000_000;

/// One MAVLink frame as it was on the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// The frame's bytes, from the start marker to the checksum (and signature, if signed).
    pub bytes: Vec<u8>,
    pub version: FrameVersion,
    pub sequence: u8,
    pub system_id: u32,
    pub component_id: u8,
    pub message_id: u32,
    /// Whether the checksum could be verified: only for message ids the dialect knows (the CRC
    /// "extra" byte comes from the message definition).
    pub crc_checked: bool,
}

/// MAVLink framing version (the crate's `MavlinkVersion` is neither `Eq` nor `Hash`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum FrameVersion {
    V1,
    V2,
}

impl From<FrameVersion> for MavlinkVersion {
    fn from(v: FrameVersion) -> Self {
        match v {
            FrameVersion::V1 => MavlinkVersion::V1,
            FrameVersion::V2 => MavlinkVersion::V2,
        }
    }
}

impl Frame {
    /// The payload bytes (MAVLink 2 payloads arrive with trailing zeros truncated).
    pub fn payload(&self) -> &[u8] {
        let start = match self.version {
            FrameVersion::V1 => 6,
            FrameVersion::V2 if self.bytes[2] & IFLAG_SYSID32 != 0 => 13,
            FrameVersion::V2 => 10,
        };
        &self.bytes[start..start + self.bytes[1] as usize]
    }

    /// The header as the `mavlink` crate represents it.
    pub fn header(&self) -> MavHeader {
        MavHeader {
            system_id: self.system_id,
            component_id: self.component_id,
            sequence: self.sequence,
        }
    }

    /// Decode the payload with the ardupilotmega dialect.
    pub fn decode(&self) -> Result<MavMessage, mavlink::error::ParserError> {
        MavMessage::parse(self.version.into(), self.message_id, self.payload())
    }

    /// The frame as the `mavlink` crate's raw message (for code written against its raw API).
    pub fn raw(&self) -> MAVLinkMessageRaw {
        match self.version {
            FrameVersion::V1 => {
                let mut b = [0u8; 263];
                b[..self.bytes.len()].copy_from_slice(&self.bytes);
                MAVLinkMessageRaw::V1(MAVLinkV1MessageRaw::from_bytes_unparsed(b))
            }
            FrameVersion::V2 => {
                let mut b = [0u8; mavlink::consts::MAX_FRAME_SIZE];
                let n = self.bytes.len().min(b.len());
                b[..n].copy_from_slice(&self.bytes[..n]);
                MAVLinkMessageRaw::V2(MAVLinkV2MessageRaw::from_bytes_unparsed(b))
            }
        }
    }

    /// Serialise a message into a frame.
    pub fn encode(version: FrameVersion, header: MavHeader, msg: &MavMessage) -> Frame {
        let bytes = match version {
            FrameVersion::V1 => {
                let mut raw = MAVLinkV1MessageRaw::new();
                raw.serialize_message(header, msg);
                raw.raw_bytes().to_vec()
            }
            FrameVersion::V2 => {
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message(header, msg);
                raw.raw_bytes().to_vec()
            }
        };
        Self::reparse(&bytes, msg)
    }

    /// Serialise a message into a MAVLink 2 frame signed at `timestamp` (10 µs since 2015).
    pub fn encode_signed(
        header: MavHeader,
        msg: &MavMessage,
        signing: &Signing,
        timestamp: u64,
    ) -> Frame {
        Self::reparse(
            signing::sign(header, msg, signing, timestamp).raw_bytes(),
            msg,
        )
    }

    fn reparse(bytes: &[u8], msg: &MavMessage) -> Frame {
        match parse_frame(bytes) {
            Ok((f, _)) => f,
            // The crate's own serialiser produced it: anything else is a bug in this module.
            Err(e) => unreachable!("re-parsing a serialised {}: {e}", msg.message_name()),
        }
    }
}

/// Why bytes are not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("no MAVLink start marker (byte 0x{0:02x})")]
    NoStartMarker(u8),
    #[error("frame needs {needed} bytes, {available} available")]
    Incomplete { needed: usize, available: usize },
    #[error("unknown MAVLink 2 incompatibility flags 0x{0:02x}")]
    BadFlags(u8),
    #[error("checksum mismatch (message id {0})")]
    BadChecksum(u32),
}

/// Frame the bytes at the start of `buf`: the frame and its length. Never panics.
pub fn parse_frame(buf: &[u8]) -> Result<(Frame, usize), FrameError> {
    let incomplete = |needed: usize| FrameError::Incomplete {
        needed,
        available: buf.len(),
    };
    let (&stx, _) = buf.split_first().ok_or(incomplete(1))?;
    let len = match stx {
        STX_V1 | STX_V2 => *buf.get(1).ok_or(incomplete(2))? as usize,
        other => return Err(FrameError::NoStartMarker(other)),
    };
    let (version, header_len, trailer, flags) = if stx == STX_V1 {
        (FrameVersion::V1, 6, 2, 0)
    } else {
        let flags = *buf.get(2).ok_or(incomplete(3))?;
        if flags & !(IFLAG_SIGNED | IFLAG_SYSID32) != 0 {
            return Err(FrameError::BadFlags(flags));
        }
        let h = if flags & IFLAG_SYSID32 != 0 { 13 } else { 10 };
        let t = if flags & IFLAG_SIGNED != 0 { 15 } else { 2 };
        (FrameVersion::V2, h, t, flags)
    };
    let total = header_len + len + trailer;
    if buf.len() < total {
        return Err(incomplete(total));
    }
    let b = &buf[..total];
    let (sequence, system_id, component_id, message_id) = match version {
        FrameVersion::V1 => (b[2], b[3] as u32, b[4], b[5] as u32),
        FrameVersion::V2 if flags & IFLAG_SYSID32 != 0 => (
            b[4],
            u32::from_le_bytes([b[5], b[6], b[7], b[8]]),
            b[9],
            u32::from_le_bytes([b[10], b[11], b[12], 0]),
        ),
        FrameVersion::V2 => (
            b[4],
            b[5] as u32,
            b[6],
            u32::from_le_bytes([b[7], b[8], b[9], 0]),
        ),
    };
    let known = MavMessage::default_message_from_id(message_id).is_some();
    if known {
        let crc_end = header_len + len;
        let want = u16::from_le_bytes([b[crc_end], b[crc_end + 1]]);
        if mavlink::calculate_crc(&b[1..crc_end], MavMessage::extra_crc(message_id)) != want {
            return Err(FrameError::BadChecksum(message_id));
        }
    }
    Ok((
        Frame {
            bytes: b.to_vec(),
            version,
            sequence,
            system_id,
            component_id,
            message_id,
            crc_checked: known,
        },
        total,
    ))
}

/// Appends records to a tlog.
#[derive(Debug)]
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl<W: Write> TlogWriter<W> {
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// One record: the timestamp (µs since the UNIX epoch) and the frame's raw bytes.
    pub fn write(&mut self, timestamp_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&timestamp_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    /// Serialise `msg` and append it.
    pub fn write_message(
        &mut self,
        timestamp_us: u64,
        version: FrameVersion,
        header: MavHeader,
        msg: &MavMessage,
    ) -> io::Result<()> {
        self.write(timestamp_us, &Frame::encode(version, header, msg).bytes)
    }

    pub fn records(&self) -> u64 {
        self.records
    }
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
    pub fn into_inner(self) -> W {
        self.out
    }
}

/// One intact record.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    /// Byte offset of the record (its timestamp) in the file.
    pub offset: u64,
    /// µs since the UNIX epoch.
    pub timestamp_us: u64,
    pub frame: Frame,
    /// The decoded message, or why it could not be decoded (an id outside the dialect, a bad
    /// enum value): such records are still returned, the frame is intact.
    pub message: Result<MavMessage, String>,
}

/// What went wrong at a byte offset.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TlogError {
    #[error(
        "byte {offset}: truncated record at the end of the log ({available} of {needed} bytes)"
    )]
    Truncated {
        offset: u64,
        needed: usize,
        available: usize,
    },
    #[error("byte {offset}: {skipped} bytes that are no record skipped ({why})")]
    Corrupt {
        offset: u64,
        skipped: u64,
        why: String,
    },
    #[error("byte {offset}: read failed: {msg}")]
    Io { offset: u64, msg: String },
}

/// Counts of what a reader saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct TlogStats {
    pub records: u64,
    /// Records whose message could not be decoded (unknown id, bad enum value).
    pub undecoded: u64,
    pub corrupt_stretches: u64,
    pub skipped_bytes: u64,
    pub truncated: u64,
}

/// Reads records from a tlog; an `Iterator` over `Result<TlogRecord, TlogError>`.
#[derive(Debug)]
pub struct TlogReader<R: Read> {
    src: R,
    buf: Vec<u8>,
    /// Start of the unread data in `buf`, and the file offset of `buf[0]`.
    pos: usize,
    base: u64,
    eof: bool,
    failed: bool,
    last_ts: Option<u64>,
    stats: TlogStats,
}

impl<R: Read> TlogReader<R> {
    pub fn new(src: R) -> Self {
        Self {
            src,
            buf: Vec::with_capacity(64 * 1024),
            pos: 0,
            base: 0,
            eof: false,
            failed: false,
            last_ts: None,
            stats: TlogStats::default(),
        }
    }

    pub fn stats(&self) -> &TlogStats {
        &self.stats
    }

    fn available(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Make at least `n` unread bytes available unless the source ends first.
    fn fill(&mut self, n: usize) -> io::Result<()> {
        while self.available() < n && !self.eof {
            if self.pos > 0 && self.pos >= self.buf.len() / 2 {
                self.buf.drain(..self.pos);
                self.base += self.pos as u64;
                self.pos = 0;
            }
            let old = self.buf.len();
            self.buf.resize(old + 64 * 1024, 0);
            match self.src.read(&mut self.buf[old..]) {
                Ok(0) => {
                    self.buf.truncate(old);
                    self.eof = true;
                }
                Ok(k) => self.buf.truncate(old + k),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => self.buf.truncate(old),
                Err(e) => {
                    self.buf.truncate(old);
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    /// Try a record at the current position.
    fn record_here(&mut self) -> Result<TlogRecord, FrameError> {
        let at = &self.buf[self.pos..];
        let ts = u64::from_be_bytes(at[..8].try_into().expect("8 bytes checked by the caller"));
        let (frame, len) = parse_frame(&at[8..]).map_err(|e| match e {
            FrameError::Incomplete { needed, available } => FrameError::Incomplete {
                needed: needed + 8,
                available: available + 8,
            },
            e => e,
        })?;
        let offset = self.base + self.pos as u64;
        self.pos += 8 + len;
        let message = frame.decode().map_err(|e| format!("{e:?}"));
        Ok(TlogRecord {
            offset,
            timestamp_us: ts,
            frame,
            message,
        })
    }

    fn plausible(&self, ts: u64) -> bool {
        self.last_ts
            .is_none_or(|p| p.abs_diff(ts) < RESYNC_MAX_STEP_US)
    }

    fn accept(&mut self, r: TlogRecord) -> TlogRecord {
        self.stats.records += 1;
        if r.message.is_err() {
            self.stats.undecoded += 1;
        }
        self.last_ts = Some(r.timestamp_us);
        r
    }

    fn io_error(&mut self, e: io::Error) -> TlogError {
        self.failed = true;
        TlogError::Io {
            offset: self.base + self.pos as u64,
            msg: e.to_string(),
        }
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = Result<TlogRecord, TlogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        if let Err(e) = self.fill(8 + MAX_FRAME_LEN) {
            return Some(Err(self.io_error(e)));
        }
        if self.available() == 0 {
            return None;
        }
        let start = self.base + self.pos as u64;
        let first_error = if self.available() < 9 {
            FrameError::Incomplete {
                needed: 9,
                available: self.available(),
            }
        } else {
            match self.record_here() {
                Ok(r) => return Some(Ok(self.accept(r))),
                Err(e) => e,
            }
        };
        if let FrameError::Incomplete { needed, available } = first_error {
            if self.eof {
                // Nothing after this record can be read: the log was cut mid-record.
                self.pos = self.buf.len();
                self.stats.truncated += 1;
                return Some(Err(TlogError::Truncated {
                    offset: start,
                    needed,
                    available,
                }));
            }
        }
        // Resynchronise: the next offset holding a plausible record with a checked frame.
        let mut skipped = 0u64;
        loop {
            self.pos += 1;
            skipped += 1;
            if let Err(e) = self.fill(8 + MAX_FRAME_LEN) {
                return Some(Err(self.io_error(e)));
            }
            if self.available() < 9 {
                skipped += self.available() as u64;
                self.pos = self.buf.len();
                break;
            }
            let at = &self.buf[self.pos..];
            if at[8] != STX_V1 && at[8] != STX_V2 {
                continue;
            }
            let ts = u64::from_be_bytes(at[..8].try_into().expect("9 bytes available"));
            if !self.plausible(ts) {
                continue;
            }
            let save = self.pos;
            match self.record_here() {
                Ok(r) if r.frame.crc_checked => {
                    // Report the damage now and hand out this record on the next call.
                    self.pos = save;
                    break;
                }
                _ => self.pos = save,
            }
        }
        self.stats.corrupt_stretches += 1;
        self.stats.skipped_bytes += skipped;
        Some(Err(TlogError::Corrupt {
            offset: start,
            skipped,
            why: first_error.to_string(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega as ap;

    fn hdr(seq: u8) -> MavHeader {
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: seq,
        }
    }

    fn imu(t: u64) -> MavMessage {
        MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
            time_usec: t,
            xacc: 12,
            zacc: -1000,
            xgyro: -7,
            ..Default::default()
        })
    }

    /// A log of `n` records alternating MAVLink 1 and 2, 10 ms apart.
    fn log(n: u64) -> Vec<u8> {
        let mut w = TlogWriter::new(Vec::new());
        for k in 0..n {
            let v = if k % 2 == 0 {
                FrameVersion::V2
            } else {
                FrameVersion::V1
            };
            w.write_message(1_700_000_000_000_000 + k * 10_000, v, hdr(k as u8), &imu(k))
                .unwrap();
        }
        assert_eq!(w.records(), n);
        w.into_inner()
    }

    fn ok(r: &[Result<TlogRecord, TlogError>]) -> Vec<&TlogRecord> {
        r.iter().filter_map(|x| x.as_ref().ok()).collect()
    }

    #[test]
    fn round_trip_keeps_timestamps_headers_and_messages() {
        let bytes = log(6);
        let recs: Vec<_> = TlogReader::new(&bytes[..]).collect();
        assert_eq!(recs.len(), 6);
        let mut offset = 0u64;
        for (k, r) in ok(&recs).into_iter().enumerate() {
            assert_eq!(r.offset, offset);
            offset += 8 + r.frame.bytes.len() as u64;
            assert_eq!(r.timestamp_us, 1_700_000_000_000_000 + k as u64 * 10_000);
            assert_eq!(r.frame.sequence, k as u8);
            assert_eq!((r.frame.system_id, r.frame.component_id), (1, 1));
            assert_eq!(
                r.frame.version,
                if k % 2 == 0 {
                    FrameVersion::V2
                } else {
                    FrameVersion::V1
                }
            );
            assert_eq!(r.message.as_ref().unwrap(), &imu(k as u64));
            assert_eq!(r.frame.raw().message_id(), 27);
            assert_eq!(r.frame.raw().payload(), r.frame.payload());
        }
        assert_eq!(offset, bytes.len() as u64);
    }

    #[test]
    fn a_truncated_last_record_is_reported_with_its_offset() {
        let mut bytes = log(3);
        let last_start = {
            let recs: Vec<_> = TlogReader::new(&bytes[..]).collect();
            ok(&recs)[2].offset
        };
        bytes.truncate(bytes.len() - 5);
        let mut rd = TlogReader::new(&bytes[..]);
        let recs: Vec<_> = rd.by_ref().collect();
        assert_eq!(ok(&recs).len(), 2);
        match recs.last().unwrap() {
            Err(TlogError::Truncated {
                offset,
                needed,
                available,
            }) => {
                assert_eq!(*offset, last_start);
                assert_eq!(needed - available, 5);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(rd.stats().truncated, 1);
        // Cut inside the timestamp of a record too.
        let recs: Vec<_> = TlogReader::new(&bytes[..last_start as usize + 3]).collect();
        assert!(matches!(
            recs.last().unwrap(),
            Err(TlogError::Truncated { offset, .. }) if *offset == last_start
        ));
    }

    #[test]
    fn garbage_between_records_is_skipped_counted_and_located() {
        let good = log(4);
        let first_len = {
            let recs: Vec<_> = TlogReader::new(&good[..]).collect();
            ok(&recs)[1].offset as usize
        };
        // 37 bytes of junk after the first record, including a fake start marker and a fake
        // frame whose checksum is wrong.
        let mut junk = vec![0xAAu8; 37];
        junk[5] = STX_V2;
        junk[20] = STX_V1;
        let mut bytes = good[..first_len].to_vec();
        bytes.extend_from_slice(&junk);
        bytes.extend_from_slice(&good[first_len..]);
        // And a flipped payload byte in the last record: its checksum fails.
        let n = bytes.len();
        bytes[n - 4] ^= 0x55;
        let mut rd = TlogReader::new(&bytes[..]);
        let recs: Vec<_> = rd.by_ref().collect();
        let good_recs = ok(&recs);
        assert_eq!(good_recs.len(), 3, "{recs:?}");
        assert_eq!(good_recs[1].message.as_ref().unwrap(), &imu(1));
        match &recs[1] {
            Err(TlogError::Corrupt {
                offset, skipped, ..
            }) => assert_eq!((*offset, *skipped), (first_len as u64, 37)),
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            recs.last().unwrap(),
            Err(TlogError::Corrupt { .. })
        ));
        let s = rd.stats();
        assert_eq!((s.records, s.corrupt_stretches), (3, 2), "{s:?}");
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut x = 0x1234_5678_u64;
        for len in [0usize, 1, 8, 9, 50, 4000] {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    (x >> 24) as u8
                })
                .collect();
            let mut rd = TlogReader::new(&bytes[..]);
            let n = rd.by_ref().count();
            assert!(n <= len + 1);
        }
    }

    #[test]
    fn unknown_message_ids_are_framed_but_not_decoded() {
        // A MAVLink 2 frame with message id 0xABCDE (not in the dialect): its checksum cannot be
        // verified, the frame is still returned.
        let mut f = vec![STX_V2, 2, 0, 0, 9, 1, 1, 0xDE, 0xBC, 0x0A, 7, 8, 0, 0];
        let (frame, len) = parse_frame(&f).unwrap();
        assert_eq!(
            (len, frame.message_id, frame.crc_checked),
            (14, 0xABCDE, false)
        );
        assert!(frame.decode().is_err());
        f.truncate(10);
        assert!(matches!(
            parse_frame(&f),
            Err(FrameError::Incomplete { needed: 14, .. })
        ));
        assert!(matches!(
            parse_frame(&[0x00]),
            Err(FrameError::NoStartMarker(0))
        ));
    }
}
