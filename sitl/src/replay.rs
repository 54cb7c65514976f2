//! `mqnav-sitl tlog`: replay a tlog's autopilot traffic to the daemon with its timing (real time
//! × speed, or lockstep epochs of the log's time with the TIMESYNC barrier), and report what the
//! daemon sent back. A tlog cannot react: the daemon's requests stay unanswered, which is what
//! replaying a recorded flight means. Frames are sent byte for byte as recorded.

use crate::observe::Observed;
use anyhow::{bail, Context, Result};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mavlink::MavHeader;
use mqnav::mavlink::tlog::{parse_frame, Frame, FrameVersion, TlogReader};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

#[derive(clap::Args, Debug)]
pub struct TlogArgs {
    /// The tlog ([u64 BE µs][MAVLink frame] records, as MAVProxy, QGC and mqnavd write them).
    pub file: PathBuf,
    /// The daemon, listening with udpin: udpout:HOST:PORT.
    #[arg(long, default_value = "udpout:127.0.0.1:14550")]
    pub connection: String,
    /// Start this daemon binary with --daemon-config instead of using a running one.
    #[arg(long)]
    pub daemon: Option<PathBuf>,
    #[arg(long)]
    pub daemon_config: Option<PathBuf>,
    /// The autopilot's system id (default: that of the first autopilot HEARTBEAT in the log).
    #[arg(long)]
    pub sysid: Option<u32>,
    /// The autopilot's component id.
    #[arg(long, default_value_t = 1)]
    pub compid: u8,
    /// Real-time speed factor.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Lockstep (accelerated, 30 epochs per second of log time) instead of real time.
    #[arg(long)]
    pub lockstep: bool,
    /// JSON summary.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One frame to replay at `t` s after the first.
#[derive(Debug, Clone)]
pub struct Scheduled {
    pub t: f64,
    pub bytes: Vec<u8>,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct TlogSummary {
    pub records: u64,
    pub damaged: Vec<String>,
    pub autopilot: Option<(u32, u8)>,
    pub frames_replayed: u64,
    pub duration_s: f64,
    pub wall_s: f64,
    pub estimates: u64,
    /// Longest stretch of log time without an estimate after the first, s.
    pub longest_gap_s: f64,
    pub daemon: Observed,
}

/// Pick the autopilot's frames out of a tlog: those of (sysid, compid), sysid defaulting to the
/// first HEARTBEAT from an autopilot (not a GCS or a companion).
pub fn autopilot_frames(
    bytes: &[u8],
    sysid: Option<u32>,
    compid: u8,
) -> (Vec<Scheduled>, TlogSummary) {
    let mut sum = TlogSummary::default();
    let mut recs = Vec::new();
    for r in TlogReader::new(bytes) {
        match r {
            Ok(r) => recs.push(r),
            Err(e) => sum.damaged.push(e.to_string()),
        }
    }
    sum.records = recs.len() as u64;
    let sys = sysid.or_else(|| {
        recs.iter().find_map(|r| match &r.message {
            Ok(MavMessage::HEARTBEAT(h))
                if r.frame.component_id == compid
                    && h.autopilot != ap::MavAutopilot::MAV_AUTOPILOT_INVALID =>
            {
                Some(r.frame.system_id)
            }
            _ => None,
        })
    });
    let Some(sys) = sys else {
        return (Vec::new(), sum);
    };
    sum.autopilot = Some((sys, compid));
    let mine: Vec<_> = recs
        .iter()
        .filter(|r| r.frame.system_id == sys && r.frame.component_id == compid)
        .collect();
    let t_first = mine.first().map_or(0, |r| r.timestamp_us);
    let out: Vec<Scheduled> = mine
        .iter()
        .map(|r| Scheduled {
            // A clock stepping backwards in the log (a host time change) must not stall the
            // replay: such records go at once.
            t: r.timestamp_us.saturating_sub(t_first) as f64 * 1e-6,
            bytes: r.frame.bytes.clone(),
        })
        .collect();
    sum.frames_replayed = out.len() as u64;
    sum.duration_s = out.iter().map(|s| s.t).fold(0.0, f64::max);
    (out, sum)
}

pub fn run_cli(a: TlogArgs) -> Result<()> {
    let bytes = std::fs::read(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    let (frames, mut sum) = autopilot_frames(&bytes, a.sysid, a.compid);
    for d in sum.damaged.iter().take(5) {
        eprintln!("mqnav-sitl: {}: {d}", a.file.display());
    }
    let Some((sys, comp)) = sum.autopilot else {
        bail!(
            "{}: no autopilot HEARTBEAT from component {} (give --sysid)",
            a.file.display(),
            a.compid
        );
    };
    if frames.is_empty() {
        bail!(
            "{}: no frames from system {sys} component {comp}",
            a.file.display()
        );
    }
    if a.speed.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        bail!("--speed must be positive");
    }
    let mut daemon = match (&a.daemon, &a.daemon_config) {
        (Some(bin), Some(cfg)) => Some(crate::daemon::Daemon::start(
            bin,
            cfg,
            None,
            &std::env::temp_dir().join("mqnav-sitl-tlog-mqnavd.log"),
        )?),
        (Some(_), None) => bail!("--daemon needs --daemon-config"),
        _ => None,
    };
    let addr = match &daemon {
        Some(d) => d.addr(),
        None => crate::parse_udpout(&a.connection)?,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let started = Instant::now();
    let observed = rt.block_on(replay(&frames, addr, a.lockstep, a.speed, (sys, comp)))?;
    if let Some(d) = &mut daemon {
        d.stop();
    }
    sum.wall_s = started.elapsed().as_secs_f64();
    let mut ts: Vec<f64> = observed.estimates.iter().map(|e| e.received_t).collect();
    ts.sort_by(f64::total_cmp);
    sum.estimates = ts.len() as u64;
    sum.longest_gap_s = ts.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    sum.daemon = observed;
    println!(
        "{}: {} autopilot frames (system {sys}, component {comp}) over {:.1} s replayed in {:.1} s; \
         {} estimates back ({:.1} Hz of log time), longest gap {:.2} s; {} damaged stretches",
        a.file.display(),
        sum.frames_replayed,
        sum.duration_s,
        sum.wall_s,
        sum.estimates,
        sum.estimates as f64 / sum.duration_s.max(1e-9),
        sum.longest_gap_s,
        sum.damaged.len()
    );
    for (t, s) in &sum.daemon.statustexts {
        println!("  {t:7.2} s  daemon: {s}");
    }
    if let Some(j) = &a.json {
        std::fs::write(j, serde_json::to_string_pretty(&sum)?)
            .with_context(|| format!("writing {}", j.display()))?;
    }
    Ok(())
}

/// Send `frames` with their timing; returns what came back (`received_t` in log time).
pub async fn replay(
    frames: &[Scheduled],
    daemon: std::net::SocketAddr,
    lockstep: bool,
    speed: f64,
    (sys, comp): (u32, u8),
) -> Result<Observed> {
    let sock = UdpSocket::bind("127.0.0.1:0").await?;
    sock.connect(daemon).await?;
    let mut seen = Observed::default();
    let mut buf = vec![0u8; 65536];
    let handle = |seen: &mut Observed, t: f64, data: &[u8], want: Option<i64>| -> bool {
        let mut at = 0;
        let mut hit = false;
        while at < data.len() {
            match parse_frame(&data[at..]) {
                Ok((f, n)) => {
                    at += n;
                    match f.decode() {
                        Ok(MavMessage::TIMESYNC(ts)) if ts.tc1 != 0 => hit |= Some(ts.ts1) == want,
                        Ok(m) => seen.on_message(t, f.header(), &m),
                        Err(_) => seen.undecodable += 1,
                    }
                }
                Err(_) => {
                    seen.garbage_bytes += 1;
                    at += 1;
                }
            }
        }
        hit
    };
    // Wait until the daemon listens (it answers a TIMESYNC): frames sent before are lost, and a
    // tlog cannot answer the daemon's requests for what it missed (the origin above all).
    let probe = |ts1: i64| {
        Frame::encode(
            FrameVersion::V2,
            MavHeader {
                system_id: sys,
                component_id: comp,
                sequence: 0,
            },
            &MavMessage::TIMESYNC(ap::TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system: 0,
                target_component: 0,
            }),
        )
    };
    let ready_by = Instant::now() + Duration::from_secs(30);
    'ready: loop {
        if Instant::now() >= ready_by {
            bail!("the daemon at {daemon} did not answer TIMESYNC within 30 s");
        }
        let _ = sock.send(&probe(i64::MAX).bytes).await;
        let until = Instant::now() + Duration::from_millis(50);
        while let Ok(r) = tokio::time::timeout_at(until.into(), sock.recv(&mut buf)).await {
            if let Ok(n) = r {
                if handle(&mut seen, 0.0, &buf[..n], Some(i64::MAX)) {
                    break 'ready;
                }
            }
        }
    }
    let start = Instant::now();
    if lockstep {
        let end = frames.last().map_or(0.0, |f| f.t);
        let mut i = 0;
        let mut k = 0u64;
        let mut ts1 = 0i64;
        while i < frames.len() {
            k += 1;
            let t = k as f64 / 30.0;
            while i < frames.len() && frames[i].t <= t + 1e-9 {
                let _ = sock.send(&frames[i].bytes).await;
                i += 1;
            }
            ts1 += 1;
            let barrier = probe(ts1);
            let give_up = Instant::now() + Duration::from_secs(10);
            'wait: loop {
                let _ = sock.send(&barrier.bytes).await;
                let resend = Instant::now() + Duration::from_millis(200);
                loop {
                    match tokio::time::timeout_at(resend.into(), sock.recv(&mut buf)).await {
                        Err(_) => break,
                        Ok(Err(_)) => continue,
                        Ok(Ok(n)) => {
                            if handle(&mut seen, t.min(end), &buf[..n], Some(ts1)) {
                                break 'wait;
                            }
                        }
                    }
                }
                if Instant::now() >= give_up {
                    bail!("the daemon stopped answering TIMESYNC at log time {t:.2} s");
                }
            }
        }
    } else {
        for f in frames {
            let due = start + Duration::from_secs_f64(f.t / speed);
            loop {
                match tokio::time::timeout_at(due.into(), sock.recv(&mut buf)).await {
                    Err(_) => break,
                    Ok(Err(_)) => continue,
                    Ok(Ok(n)) => {
                        let t = start.elapsed().as_secs_f64() * speed;
                        handle(&mut seen, t, &buf[..n], None);
                    }
                }
            }
            let _ = sock.send(&f.bytes).await;
        }
        let end = Instant::now() + Duration::from_millis(500);
        while let Ok(Ok(n)) = tokio::time::timeout_at(end.into(), sock.recv(&mut buf)).await {
            let t = start.elapsed().as_secs_f64() * speed;
            handle(&mut seen, t, &buf[..n], None);
        }
    }
    Ok(seen)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mqnav::mavlink::tlog::TlogWriter;

    #[test]
    fn only_the_autopilots_frames_are_replayed_with_their_timing() {
        let mut w = TlogWriter::new(Vec::new());
        let hdr = |sys: u32, comp: u8| MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        };
        let hb = |autopilot| {
            MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
                autopilot,
                ..Default::default()
            })
        };
        let base = 1_700_000_000_000_000u64;
        // A GCS heartbeat first, then the autopilot's, a companion's VPE, and autopilot IMU.
        w.write_message(
            base,
            FrameVersion::V2,
            hdr(255, 190),
            &hb(ap::MavAutopilot::MAV_AUTOPILOT_INVALID),
        )
        .unwrap();
        w.write_message(
            base + 100_000,
            FrameVersion::V2,
            hdr(1, 1),
            &hb(ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
        )
        .unwrap();
        w.write_message(
            base + 150_000,
            FrameVersion::V2,
            hdr(1, 197),
            &MavMessage::VISION_POSITION_ESTIMATE(Default::default()),
        )
        .unwrap();
        w.write_message(
            base + 350_000,
            FrameVersion::V1,
            hdr(1, 1),
            &MavMessage::RAW_IMU(Default::default()),
        )
        .unwrap();
        let mut bytes = w.into_inner();
        bytes.extend_from_slice(&[1, 2, 3]); // a torn last record
        let (frames, sum) = autopilot_frames(&bytes, None, 1);
        assert_eq!(sum.autopilot, Some((1, 1)));
        assert_eq!(sum.records, 4);
        assert_eq!(sum.damaged.len(), 1);
        assert_eq!(frames.len(), 2);
        assert!((frames[1].t - 0.25).abs() < 1e-9);
        assert_eq!(parse_frame(&frames[1].bytes).unwrap().0.message_id, 27);
        let (none, _) = autopilot_frames(&bytes, Some(9), 1);
        assert!(none.is_empty());
    }
}
