//! The `tlog` target: bytes → `TlogReader`, whole and in random chunks.

use super::{flight, reseal_crcs, Flight};
use crate::engine::Rng;
use mqnav::mavlink::tlog::{self, FrameVersion, TlogReader, TlogWriter};

pub(super) fn seeds() -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    for (k, f) in [
        Flight {
            seconds: 1.0,
            ..Flight::default()
        },
        Flight {
            seconds: 1.0,
            px4: true,
            timesync_every: 10,
            ..Flight::default()
        },
    ]
    .iter()
    .enumerate()
    {
        let mut w = TlogWriter::new(Vec::new());
        let t0 = 1_700_000_000_000_000u64;
        for (i, m) in flight(f).iter().enumerate() {
            let v = if k == 1 && i % 5 == 0 {
                FrameVersion::V1
            } else {
                FrameVersion::V2
            };
            w.write_message(t0 + (m.t * 1e6) as u64, v, m.header, &m.msg)
                .expect("writing to memory");
        }
        out.push(w.into_inner());
    }
    out
}

pub(super) fn fixup(b: &mut [u8]) {
    reseal_crcs(b);
}

/// A reader over a slice in pieces of varying size (exercises the reader's buffering).
struct Chunked<'a> {
    data: &'a [u8],
    rng: Rng,
}

impl std::io::Read for Chunked<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.rng.chance(0.05) {
            return Err(std::io::ErrorKind::Interrupted.into());
        }
        let n = (1 + self.rng.below(300))
            .min(buf.len())
            .min(self.data.len());
        buf[..n].copy_from_slice(&self.data[..n]);
        self.data = &self.data[n..];
        Ok(n)
    }
}

/// A record as read: (offset, timestamp µs, frame bytes).
type Record = (u64, u64, Vec<u8>);

fn read_all<R: std::io::Read>(
    r: R,
    len: usize,
) -> Result<(Vec<Record>, Vec<String>, tlog::TlogStats), String> {
    let mut reader = TlogReader::new(r);
    let (mut recs, mut errs) = (Vec::new(), Vec::new());
    let mut items = 0usize;
    for item in reader.by_ref() {
        items += 1;
        ensure!(items <= len + 2, "the reader yields more items than bytes");
        match item {
            Ok(r) => {
                let _ = r.frame.payload();
                let _ = r.frame.header();
                let _ = r.frame.raw();
                recs.push((r.offset, r.timestamp_us, r.frame.bytes.clone()));
            }
            Err(e) => errs.push(e.to_string()),
        }
    }
    Ok((recs, errs, *reader.stats()))
}

pub(super) fn run(data: &[u8]) -> Result<(), String> {
    let (recs, errs, stats) = read_all(data, data.len())?;
    ensure!(
        stats.records == recs.len() as u64,
        "stats.records {} for {} records",
        stats.records,
        recs.len()
    );
    ensure!(
        stats.skipped_bytes <= data.len() as u64,
        "skipped {} of {} bytes",
        stats.skipped_bytes,
        data.len()
    );
    let mut prev_end = 0u64;
    for (off, ts, bytes) in &recs {
        let o = *off as usize;
        ensure!(
            *off >= prev_end,
            "record at {off} overlaps the previous one"
        );
        ensure!(
            o + 8 + bytes.len() <= data.len(),
            "record at {off} past the end"
        );
        ensure!(
            u64::from_be_bytes(data[o..o + 8].try_into().unwrap()) == *ts,
            "timestamp at {off} is not the file's"
        );
        ensure!(
            data[o + 8..o + 8 + bytes.len()] == bytes[..],
            "frame at {off} is not the file's bytes"
        );
        let (f, n) = tlog::parse_frame(bytes).map_err(|e| format!("record frame: {e}"))?;
        ensure!(
            n == bytes.len() && f.bytes == *bytes,
            "record frame reparse"
        );
        prev_end = off + 8 + bytes.len() as u64;
    }
    // The same records whatever the sizes the source hands out.
    let chunked = Chunked {
        data,
        rng: Rng::new(crate::engine::fnv(data)),
    };
    let (recs2, errs2, _) = read_all(chunked, data.len())?;
    ensure!(
        recs2 == recs && errs2.len() == errs.len(),
        "chunked reading differs: {} records / {} errors vs {} / {}",
        recs2.len(),
        errs2.len(),
        recs.len(),
        errs.len()
    );
    Ok(())
}
