//! The stable-toolchain fuzzing engine: a seeded generator, the mutations, and the loop that runs a
//! target for a fixed time, catching panics and broken invariants.
//!
//! Every input is either (a) random bytes, (b) a target-specific structured generation (random
//! values drawn with a bias to NaN, ±∞, huge, zero, repeated and backward), or (c) a stack of
//! mutations (bit flips, byte and interesting-value overwrites, truncation, deletion, duplication,
//! splicing of two inputs) of a valid seed made by the project's own encoders, or of an earlier
//! mutant. Targets that carry checksummed MAVLink frames re-seal the mutated frames' CRCs half of
//! the time, so mutated payloads reach the decoders instead of stopping at the checksum.

use std::panic::{self, AssertUnwindSafe};
use std::time::{Duration, Instant};

/// SplitMix64 (Steele et al. 2014): small, fast, seedable, good enough for fuzzing.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed ^ 0x6a09_e667_f3bc_c908)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next_u64() as u8).collect()
    }
    /// A float that is mostly `normal` but often one of the values that break arithmetic.
    pub fn nasty(&mut self, normal: f64, p: f64) -> f64 {
        if self.chance(p) {
            INTERESTING_F64[self.below(INTERESTING_F64.len())]
        } else {
            normal
        }
    }
}

pub const INTERESTING_F64: [f64; 14] = [
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    1e300,
    -1e300,
    f64::MAX,
    f64::MIN_POSITIVE,
    5e-324,
    1e13,
    -1.0,
    1e-12,
    4.0e9,
];
const INTERESTING_F32: [f32; 8] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    -f32::MAX,
    1e-45,
    -0.0,
    1e30,
];
const INTERESTING_INT: [i64; 12] = [
    0,
    1,
    -1,
    127,
    128,
    255,
    32767,
    -32768,
    65535,
    i32::MAX as i64,
    i32::MIN as i64,
    i64::MAX,
];

/// A fuzz target: a name, the function under test, its valid seeds, and optional hooks.
pub struct Target {
    pub name: &'static str,
    pub about: &'static str,
    /// Runs one input; `Err` is a broken invariant (a panic is caught by the engine).
    pub run: fn(&[u8]) -> Result<(), String>,
    /// Valid inputs made with the project's encoders (and files it ships).
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// A structured random input (None: random bytes only).
    pub generate: Option<fn(&mut Rng) -> Vec<u8>>,
    /// Makes a mutant well-formed again where a checksum would hide it (re-seals MAVLink CRCs).
    pub fixup: Option<fn(&mut [u8])>,
}

/// Outcome of one execution.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    Ok,
    /// A broken invariant.
    Invariant(String),
    /// A panic, with its message.
    Panic(String),
}

impl Verdict {
    pub fn is_crash(&self) -> bool {
        !matches!(self, Verdict::Ok)
    }
}

thread_local! {
    static LAST_PANIC: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

/// Replace the panic hook by one that records the message quietly (the engine reports it).
pub fn quiet_panics() {
    panic::set_hook(Box::new(|info| {
        let msg = match info.payload().downcast_ref::<&str>() {
            Some(s) => s.to_string(),
            None => info
                .payload()
                .downcast_ref::<String>()
                .cloned()
                .unwrap_or_else(|| "panic".into()),
        };
        let at = info
            .location()
            .map(|l| format!(" at {}:{}", l.file(), l.line()))
            .unwrap_or_default();
        LAST_PANIC.with(|p| *p.borrow_mut() = Some(format!("{msg}{at}")));
    }));
}

/// Run one input through a target, catching panics.
pub fn execute(t: &Target, input: &[u8]) -> Verdict {
    match panic::catch_unwind(AssertUnwindSafe(|| (t.run)(input))) {
        Ok(Ok(())) => Verdict::Ok,
        Ok(Err(e)) => Verdict::Invariant(e),
        Err(_) => Verdict::Panic(
            LAST_PANIC
                .with(|p| p.borrow_mut().take())
                .unwrap_or_else(|| "panic".into()),
        ),
    }
}

fn write_int(buf: &mut [u8], at: usize, v: i64, width: usize, big: bool) {
    let b = v.to_le_bytes();
    for k in 0..width {
        if at + k < buf.len() {
            buf[at + k] = if big { b[width - 1 - k] } else { b[k] };
        }
    }
}

/// One mutation of `buf` (`other` is a second input for splicing).
pub fn mutate_once(rng: &mut Rng, buf: &mut Vec<u8>, other: &[u8]) {
    if buf.is_empty() {
        let n = 1 + rng.below(16);
        buf.extend(rng.bytes(n));
        return;
    }
    let n = buf.len();
    let at = rng.below(n);
    match rng.below(13) {
        0 => buf[at] ^= 1 << rng.below(8),
        1 => buf[at] = rng.next_u64() as u8,
        2 => buf[at] = [0u8, 0xff, 0x7f, 0x80, 0xfd, 0xfe, 1][rng.below(7)],
        3 => {
            let v = INTERESTING_INT[rng.below(INTERESTING_INT.len())];
            let width = [1usize, 2, 4, 8][rng.below(4)];
            write_int(buf, at, v, width, rng.chance(0.3));
        }
        4 => {
            let v = INTERESTING_F32[rng.below(INTERESTING_F32.len())].to_le_bytes();
            for (k, b) in v.iter().enumerate() {
                if at + k < n {
                    buf[at + k] = *b;
                }
            }
        }
        5 => {
            let v = INTERESTING_F64[rng.below(INTERESTING_F64.len())].to_le_bytes();
            for (k, b) in v.iter().enumerate() {
                if at + k < n {
                    buf[at + k] = *b;
                }
            }
        }
        6 => buf.truncate(at),
        7 => {
            let len = 1 + rng.below((n - at).min(64));
            buf.drain(at..at + len);
        }
        8 => {
            // Duplicate a stretch (repeated frames, repeated timestamps).
            let len = 1 + rng.below((n - at).min(256));
            let piece = buf[at..at + len].to_vec();
            let to = rng.below(n + 1);
            buf.splice(to..to, piece);
        }
        9 if !other.is_empty() => {
            // Splice: our prefix, the other's suffix.
            let from = rng.below(other.len());
            buf.truncate(at);
            buf.extend_from_slice(&other[from..]);
        }
        10 => {
            let k = 1 + rng.below(32);
            let ins = rng.bytes(k);
            buf.splice(at..at, ins);
        }
        11 => {
            // Arithmetic on one byte.
            let d = rng.below(33) as i16 - 16;
            buf[at] = (buf[at] as i16).wrapping_add(d) as u8;
        }
        _ => {
            // Swap two stretches (reordering).
            let len = 1 + rng.below((n / 2).clamp(1, 128));
            let a = rng.below(n.saturating_sub(len) + 1);
            let b = rng.below(n.saturating_sub(len) + 1);
            if a + len <= b || b + len <= a {
                for k in 0..len {
                    buf.swap(a + k, b + k);
                }
            }
        }
    }
}

/// One new input for a target.
pub fn next_input(rng: &mut Rng, t: &Target, corpus: &[Vec<u8>], recent: &[Vec<u8>]) -> Vec<u8> {
    let roll = rng.unit();
    if roll < 0.08 || corpus.is_empty() {
        let n = [16usize, 256, 4096][rng.below(3)];
        let n = rng.below(n + 1);
        return rng.bytes(n);
    }
    if roll < 0.25 {
        if let Some(g) = t.generate {
            return g(rng);
        }
    }
    let base = if !recent.is_empty() && rng.chance(0.3) {
        &recent[rng.below(recent.len())]
    } else {
        &corpus[rng.below(corpus.len())]
    };
    let other = &corpus[rng.below(corpus.len())];
    let mut buf = base.clone();
    for _ in 0..1 + rng.below(8) {
        mutate_once(rng, &mut buf, other);
    }
    if let Some(fix) = t.fixup {
        if rng.chance(0.5) {
            fix(&mut buf);
        }
    }
    buf
}

/// What a timed run did.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub target: &'static str,
    pub executions: u64,
    pub seconds: f64,
    pub seed: u64,
    /// Crashing inputs and their verdicts (at most a few, de-duplicated by message).
    pub crashes: Vec<(Vec<u8>, Verdict)>,
}

/// The input being executed and since when (for the hang watchdog).
static CURRENT: std::sync::Mutex<Option<(Instant, Vec<u8>)>> = std::sync::Mutex::new(None);

/// One execution longer than this is a hang: the input is saved and the process exits (3).
pub const HANG: Duration = Duration::from_secs(10);

/// Start the watchdog that turns a hang into a saved crash (`dir/<target>/hang-<hash>.bin`).
pub fn watchdog(target: &'static str, dir: std::path::PathBuf) {
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(500));
        let cur = CURRENT.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((t0, input)) = cur.as_ref() {
            if t0.elapsed() > HANG {
                let d = dir.join(target);
                let _ = std::fs::create_dir_all(&d);
                let f = d.join(format!("hang-{:016x}.bin", fnv(input)));
                let _ = std::fs::write(&f, input);
                eprintln!(
                    "{target}: an execution ran past {HANG:?} (hang): input saved to {}",
                    f.display()
                );
                std::process::exit(3);
            }
        }
    });
}

fn executing(input: Option<&[u8]>) {
    let mut cur = CURRENT.lock().unwrap_or_else(|e| e.into_inner());
    *cur = input.map(|i| (Instant::now(), i.to_vec()));
}

/// Run a target for `duration`: the seeds first, then generated and mutated inputs.
pub fn fuzz(t: &Target, duration: Duration, seed: u64) -> RunReport {
    let start = Instant::now();
    let mut rng = Rng::new(seed ^ fnv(t.name.as_bytes()));
    let corpus = (t.seeds)();
    let mut recent: Vec<Vec<u8>> = Vec::new();
    let mut crashes: Vec<(Vec<u8>, Verdict)> = Vec::new();
    let mut executions = 0u64;
    let record = |input: Vec<u8>, v: Verdict, crashes: &mut Vec<(Vec<u8>, Verdict)>| {
        if v.is_crash() && crashes.len() < 16 && !crashes.iter().any(|(_, w)| same_crash(w, &v)) {
            crashes.push((input, v));
        }
    };
    for s in &corpus {
        executing(Some(s));
        let v = execute(t, s);
        executions += 1;
        record(s.clone(), v, &mut crashes);
    }
    while start.elapsed() < duration {
        let input = next_input(&mut rng, t, &corpus, &recent);
        executing(Some(&input));
        let v = execute(t, &input);
        executions += 1;
        // Keep a few recent mutants to stack mutations on (no coverage feedback on stable).
        if rng.chance(0.05) && input.len() <= 1 << 20 {
            if recent.len() < 64 {
                recent.push(input.clone());
            } else {
                let k = rng.below(recent.len());
                recent[k] = input.clone();
            }
        }
        record(input, v, &mut crashes);
    }
    executing(None);
    RunReport {
        target: t.name,
        executions,
        seconds: start.elapsed().as_secs_f64(),
        seed,
        crashes,
    }
}

/// Crashes are the same when their messages agree up to the first digit (values differ).
fn same_crash(a: &Verdict, b: &Verdict) -> bool {
    let key = |v: &Verdict| -> String {
        let s = match v {
            Verdict::Ok => "",
            Verdict::Invariant(s) | Verdict::Panic(s) => s.as_str(),
        };
        s.chars()
            .take_while(|c| !c.is_ascii_digit())
            .take(60)
            .collect()
    };
    std::mem::discriminant(a) == std::mem::discriminant(b) && key(a) == key(b)
}

/// FNV-1a 64, for naming crash files and mixing seeds.
pub fn fnv(b: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for x in b {
        h ^= *x as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}
