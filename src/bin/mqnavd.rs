//! mqnavd: the MAVLink companion daemon. A thin async shell around [`mqnav::mavlink::companion`]: it opens
//! the link, moves frames between it and the core, records them to a tlog, and does the
//! operating-system chores (signals, systemd notification, periodic health line).

use clap::Parser;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MavHeader, MavlinkVersion};
use mqnav::config::Validate as _;
use mqnav::mavlink::companion::Companion;
use mqnav::mavlink::config::{self as daemon_config, DaemonConfig};
use mqnav::mavlink::tlog::{FrameVersion, TlogWriter};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::mpsc;

/// Exit status for an unusable configuration or model (sysexits EX_CONFIG; the systemd unit
/// does not restart on it).
const EX_CONFIG: i32 = 78;

#[derive(Parser, Debug)]
#[command(
    name = "mqnavd",
    version,
    about = "Navigation companion for ArduPilot and PX4: INS/EKF with GNSS, learned dead reckoning in GNSS outages, poses back as VISION_POSITION_ESTIMATE",
    long_about = "Reads the autopilot's IMU, GNSS and attitude over MAVLink, runs a strapdown INS in a \
15-state error-state EKF fused with GNSS and, when GNSS is lost, with the Mini-QuadNet network, and \
sends its position back (VISION_POSITION_ESTIMATE, optionally ODOMETRY) so the autopilot keeps \
navigating.\n\nConfiguration: one YAML file (see config/default.yaml, config/ardupilot.yaml, \
config/px4.yaml, which also list the autopilot parameters to set). Logs: RUST_LOG (default info)."
)]
struct Args {
    /// The YAML configuration.
    #[arg(long, short, default_value = "/etc/mqnav/mqnavd.yaml")]
    config: PathBuf,
    /// Override link.connection, e.g. udpin:0.0.0.0:14550, tcpout:127.0.0.1:5760,
    /// serial:/dev/ttyAMA0:921600.
    #[arg(long)]
    connection: Option<String>,
    /// Record every frame exchanged to this tlog file (overrides recording.tlog_dir).
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Check the configuration, model and signing key, print a summary, and exit.
    #[arg(long)]
    check_config: bool,
}

/// Everything checked before the link is opened.
struct Setup {
    cfg: DaemonConfig,
    regressor: Option<Arc<dyn mqnav::nav::navigator::Regressor>>,
    key: Option<[u8; 32]>,
    tlog: Option<PathBuf>,
}

fn setup(args: &Args) -> Result<Setup, String> {
    let mut cfg = daemon_config::load_daemon(&args.config).map_err(|e| e.to_string())?;
    if let Some(c) = &args.connection {
        cfg.link.connection = c.clone();
        cfg.validate().map_err(|e| format!("--connection: {e}"))?;
    }
    let regressor = Companion::load_model(&cfg).map_err(|e| e.to_string())?;
    let key = match &cfg.link.signing_key_file {
        Some(p) => Some(daemon_config::signing_key(p).map_err(|e| e.to_string())?),
        None => None,
    };
    let tlog = match (&args.tlog, &cfg.recording.tlog_dir) {
        (Some(f), _) => Some(f.clone()),
        (None, Some(dir)) => {
            let secs = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            Some(dir.join(format!("mqnavd-{secs}.tlog")))
        }
        (None, None) => None,
    };
    Ok(Setup {
        cfg,
        regressor,
        key,
        tlog,
    })
}

fn main() {
    let args = Args::parse();
    init_logging();
    let s = match setup(&args) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("mqnavd: {e}");
            std::process::exit(EX_CONFIG);
        }
    };
    if args.check_config {
        let c = &s.cfg;
        println!("configuration {}: OK", args.config.display());
        println!(
            "  link        {} (MAVLink 1 accepted: {}, signing: {})",
            c.link.connection,
            c.link.accept_mavlink1,
            if s.key.is_some() {
                if c.link.require_signed {
                    "required"
                } else {
                    "signing outgoing"
                }
            } else {
                "off"
            }
        );
        println!(
            "  imu         {:?} resampled to {} Hz",
            c.input.imu_source, c.input.imu_rate_hz
        );
        println!(
            "  network     {}",
            c.model.path.as_ref().map_or(
                "none (inertial dead reckoning only)".into(),
                |p| format!("{} ({:?} in outages)", p.display(), c.navigator.network_use)
            )
        );
        println!(
            "  output      {} Hz{}{}; withheld above {} m horizontal 1-sigma",
            c.output.rate_hz,
            if c.output.vision_position_estimate {
                " VISION_POSITION_ESTIMATE"
            } else {
                ""
            },
            if c.output.odometry { " ODOMETRY" } else { "" },
            c.output.max_horizontal_sigma_m
        );
        println!(
            "  tlog        {}",
            s.tlog
                .as_ref()
                .map_or("off".into(), |p| p.display().to_string())
        );
        return;
    }
    let tlog = match &s.tlog {
        Some(p) => match std::fs::File::create(p) {
            Ok(f) => {
                tracing::info!(file = %p.display(), "recording the link to a tlog");
                Some(TlogWriter::new(std::io::BufWriter::new(f)))
            }
            Err(e) => {
                eprintln!("mqnavd: cannot create the tlog {}: {e}", p.display());
                std::process::exit(EX_CONFIG);
            }
        },
        None => None,
    };
    let rt = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("mqnavd: cannot start the runtime: {e}");
            std::process::exit(1);
        }
    };
    let code = rt.block_on(run(s, tlog));
    std::process::exit(code);
}

/// journald adds its own timestamps; a terminal gets them and colours.
fn init_logging() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let journal = std::env::var_os("JOURNAL_STREAM").is_some();
    let b = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(!journal && std::env::var_os("NO_COLOR").is_none());
    if journal {
        b.without_time().init();
    } else {
        b.init();
    }
}

type Conn = mavlink::AsyncConnection<MavMessage>;

/// Why a link session ended.
enum Ended {
    Shutdown,
    LinkLost(String),
}

/// Time from a frame's arrival to the last send of the poses it produced, 10-µs bins to 20 ms:
/// the daemon's own share of the latency, reported when it stops.
struct Latency {
    bins: Vec<u32>,
    n: u64,
}

impl Latency {
    fn new() -> Self {
        Self {
            bins: vec![0; 2000],
            n: 0,
        }
    }
    fn add(&mut self, d: Duration) {
        let i = ((d.as_micros() / 10) as usize).min(self.bins.len() - 1);
        self.bins[i] += 1;
        self.n += 1;
    }
    /// Upper edge of the bin holding quantile `q`, µs.
    fn quantile_us(&self, q: f64) -> Option<u64> {
        let want = (q * self.n as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, c) in self.bins.iter().enumerate() {
            seen += *c as u64;
            if self.n > 0 && seen >= want {
                return Some((i as u64 + 1) * 10);
            }
        }
        None
    }
}

struct Recorder {
    tlog: Option<TlogWriter<std::io::BufWriter<std::fs::File>>>,
    failed: bool,
}

impl Recorder {
    fn unix_us() -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64)
    }
    fn frame(&mut self, bytes: &[u8]) {
        if let Some(t) = self.tlog.as_mut() {
            let r = t.write(Self::unix_us(), bytes);
            self.check(r);
        }
    }
    fn message(&mut self, header: MavHeader, msg: &MavMessage) {
        if let Some(t) = self.tlog.as_mut() {
            let r = t.write_message(Self::unix_us(), FrameVersion::V2, header, msg);
            self.check(r);
        }
    }
    fn check(&mut self, r: std::io::Result<()>) {
        if let Err(e) = r {
            // A full disk must not stop navigation: stop recording, say so once.
            tracing::error!(error = %e, "tlog write failed: recording stopped");
            self.tlog = None;
            self.failed = true;
        }
    }
    fn flush(&mut self) {
        if let Some(t) = self.tlog.as_mut() {
            let r = t.flush();
            self.check(r);
        }
    }
}

async fn run(s: Setup, tlog: Option<TlogWriter<std::io::BufWriter<std::fs::File>>>) -> i32 {
    let start = Instant::now();
    let now = move || start.elapsed().as_secs_f64();
    let cfg = s.cfg.clone();
    let mut core = Companion::new(s.cfg, s.regressor);
    let mut rec = Recorder {
        tlog,
        failed: false,
    };
    let mut latency = Latency::new();
    let mut shutdown = Box::pin(shutdown_signal());
    // Ready once the configuration and the model are loaded: the link may take a while (a
    // TCP server not up yet), which is the reconnect loop's business, not a failed start.
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);
    let mut watchdog_usec = 0u64;
    if sd_notify::watchdog_enabled(false, &mut watchdog_usec) {
        // On this single-threaded runtime the pings stop if anything blocks it.
        let period = Duration::from_micros(watchdog_usec / 2);
        tokio::spawn(async move {
            let mut dog = tokio::time::interval(period);
            loop {
                dog.tick().await;
                let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Watchdog]);
            }
        });
    }
    let code = loop {
        let conn = tokio::select! {
            c = open(&cfg, s.key) => c,
            _ = &mut shutdown => break 0,
        };
        let conn = match conn {
            Ok(c) => Arc::new(c),
            Err(e) => {
                tracing::warn!(connection = %cfg.link.connection, error = %e, "cannot open the link; retrying");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs_f64(cfg.link.reconnect_delay_s)) => continue,
                    _ = &mut shutdown => break 0,
                }
            }
        };
        tracing::info!(connection = %cfg.link.connection, "link open");
        let ended = session(
            &cfg,
            &conn,
            &mut core,
            &mut rec,
            &mut latency,
            &now,
            &mut shutdown,
        )
        .await;
        match ended {
            Ended::Shutdown => break 0,
            Ended::LinkLost(why) => {
                tracing::warn!(reason = %why, "link lost; re-opening");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs_f64(cfg.link.reconnect_delay_s)) => {}
                    _ = &mut shutdown => break 0,
                }
            }
        }
    };
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
    rec.flush();
    let st = core.stats();
    let nav = core.navigator().map(|n| *n.stats()).unwrap_or_default();
    tracing::info!(
        gnss_fused = nav.gnss_fused,
        gnss_rejected = nav.gnss_rejected,
        gnss_resets = nav.gnss_resets,
        network_updates = nav.network_updates,
        initialisations = st.initialisations,
        clock_restarts = st.clock_restarts,
        estimator_failures = st.estimator_failures,
        poses = st.poses_sent,
        withheld = st.poses_withheld,
        frames = st.frames,
        lost_frames = st.frames_lost,
        unsigned_rejected = st.unsigned_rejected,
        pose_latency_p50_us = latency.quantile_us(0.5),
        pose_latency_p99_us = latency.quantile_us(0.99),
        "mqnavd stopped"
    );
    code
}

async fn open(cfg: &DaemonConfig, key: Option<[u8; 32]>) -> std::io::Result<Conn> {
    let mut c = mavlink::connect_async::<MavMessage>(&cfg.link.connection).await?;
    c.set_protocol_version(MavlinkVersion::V2);
    c.set_allow_recv_any_version(cfg.link.accept_mavlink1);
    if let Some(k) = key {
        // Unsigned frames pass the crate so that the core can refuse and count them.
        c.setup_signing(Some(mavlink::SigningConfig::new(
            k,
            cfg.link.signing_link_id,
            true,
            true,
        )));
    }
    Ok(c)
}

async fn shutdown_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) {
        (Ok(mut term), Ok(mut int)) => {
            tokio::select! {
                _ = term.recv() => tracing::info!("SIGTERM: shutting down"),
                _ = int.recv() => tracing::info!("SIGINT: shutting down"),
            }
        }
        _ => {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

/// One link session: until shutdown or the link is lost.
async fn session(
    cfg: &DaemonConfig,
    conn: &Arc<Conn>,
    core: &mut Companion,
    rec: &mut Recorder,
    latency: &mut Latency,
    now: &impl Fn() -> f64,
    shutdown: &mut std::pin::Pin<Box<impl std::future::Future<Output = ()>>>,
) -> Ended {
    // The reader owns the receiving half; frames reach the core in arrival order.
    let (tx, mut rx) = mpsc::channel::<Result<MAVLinkMessageRaw, String>>(1024);
    let reader = {
        let conn = conn.clone();
        tokio::spawn(async move {
            loop {
                match conn.recv_raw().await {
                    Ok(raw) => {
                        if tx.send(Ok(raw)).await.is_err() {
                            return;
                        }
                    }
                    Err(mavlink::error::MessageReadError::Io(e)) => {
                        let _ = tx.send(Err(e.to_string())).await;
                        return;
                    }
                    // Parse errors are skipped by the framing itself; anything else: go on.
                    Err(e) => tracing::debug!(error = %e, "unreadable frame"),
                }
            }
        })
    };
    let reconnect_on_silence = !cfg.link.connection.starts_with("udp");
    let mut sequence = 0u8;
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let health_every = cfg.health.interval_s;
    let mut health = tokio::time::interval(Duration::from_secs_f64(health_every.max(0.1)));
    health.tick().await;
    let mut silent_warned = false;
    let ended = loop {
        let mut arrived = None;
        tokio::select! {
            biased;
            _ = &mut *shutdown => break Ended::Shutdown,
            frame = rx.recv() => match frame {
                Some(Ok(raw)) => {
                    arrived = Some(Instant::now());
                    rec.frame(raw_bytes(&raw));
                    core.on_frame(now(), &raw);
                    silent_warned = false;
                }
                Some(Err(e)) => break Ended::LinkLost(e),
                None => break Ended::LinkLost("reader stopped".into()),
            },
            _ = tick.tick() => {
                let t = now();
                core.on_tick(t);
                if let Some(silent) = core.silent_for(t) {
                    if silent > cfg.link.silence_timeout_s && !silent_warned {
                        silent_warned = true;
                        tracing::warn!(silent_s = silent, "nothing heard from the autopilot");
                        if reconnect_on_silence {
                            break Ended::LinkLost(format!("silent for {silent:.1} s"));
                        }
                    }
                }
            },
            _ = health.tick(), if health_every > 0.0 => {
                let h = core.health(now());
                tracing::info!(target: "mqnavd::health", "{h}");
                let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Status(&format!("{} {}", h.mode, h.pose_hz.round()))]);
            },
        }
        // Whatever the core wants sent goes now, in order; then the work it deferred (the
        // network), whose own messages go out too.
        for deferred in [false, true] {
            if deferred {
                core.run_deferred();
            }
            let out = core.take_outgoing();
            let pose = out.iter().any(|m| {
                matches!(
                    m,
                    MavMessage::VISION_POSITION_ESTIMATE(_) | MavMessage::ODOMETRY(_)
                )
            });
            for msg in out {
                let header = MavHeader {
                    system_id: core.system_id().into(),
                    component_id: mqnav::mavlink::encode::COMPONENT_ID,
                    sequence,
                };
                sequence = sequence.wrapping_add(1);
                rec.message(header, &msg);
                if let Err(e) = conn.send(&header, &msg).await {
                    tracing::debug!(error = %e, "send failed");
                }
            }
            if let (Some(t), true, false) = (arrived, pose, deferred) {
                latency.add(t.elapsed());
            }
        }
    };
    reader.abort();
    rec.flush();
    ended
}

fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}
