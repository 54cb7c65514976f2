//! mqnavd: the MAVLink companion daemon. A thin async shell around [`mqnav::mavlink::companion`]: it opens
//! the link, moves frames between it and the core, records them to a tlog, and does the
//! operating-system chores (signals, systemd notification, periodic health line). It follows the
//! core's call order: one task waits for a frame, the core's next timeout, the watchdog or a
//! signal, then sends what the core framed and reacts to its events.

use clap::Parser;
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{AsyncMavConnection, MAVLinkMessageRaw, MavlinkVersion};
use mqnav::config::{ConfigError, Validate as _};
use mqnav::mavlink::companion::{Companion, Event};
use mqnav::mavlink::config::{self as daemon_config, DaemonConfig};
use mqnav::mavlink::streams::StreamRequests;
use mqnav::mavlink::tlog::TlogWriter;
use mqnav::mavlink::transmit::Signing;
use mqnav::mqn::model::{ood_path, Model, ModelError, OodState};
use mqnav::nav::navigator::{NetworkUse, Regressor};
use std::future::Future;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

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
config/px4.yaml, which also list the autopilot parameters to set; installed: /etc/mqnav). Relative \
paths in it (model.path, link.signing_key_file, recording.tlog_dir) are read from the config file's \
own folder, not the working directory; absolute paths as written. Logs: RUST_LOG (default info)."
)]
struct Args {
    /// The YAML configuration (its relative paths are read from its own folder).
    #[arg(long, short, default_value = "/etc/mqnav/mqnavd.yaml")]
    config: PathBuf,
    /// Override link.connection, e.g. udpin:0.0.0.0:14550, tcpout:127.0.0.1:5760,
    /// serial:/dev/ttyAMA0:921600.
    #[arg(long)]
    connection: Option<String>,
    /// Record every frame exchanged to this tlog file (overrides recording.tlog_dir).
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Override recording.tlog_dir (the systemd unit passes its state directory,
    /// /var/lib/mqnav, which exists only while the service runs).
    #[arg(long, value_name = "DIR", conflicts_with = "tlog")]
    tlog_dir: Option<PathBuf>,
    /// Check the configuration, model and signing key, print a summary, and exit.
    #[arg(long)]
    check_config: bool,
}

/// Everything checked before the link is opened.
struct Setup {
    cfg: DaemonConfig,
    regressor: Option<Arc<dyn Regressor>>,
    /// The network's out-of-distribution statistics (loaded, absent, for another export) and
    /// the warning where a fitted model lacks the ones it should have.
    ood: Option<(OodState, Option<String>)>,
    key: Option<[u8; 32]>,
    tlog: Option<PathBuf>,
}

/// Why the daemon cannot start (exit status 78).
#[derive(Debug, thiserror::Error)]
enum SetupError {
    /// The configuration file, or the signing key it names.
    #[error("{0}")]
    Config(#[from] ConfigError),
    #[error("--connection: {0}")]
    Connection(ConfigError),
    #[error("{}: model.path: {source}", config.display())]
    Model { config: PathBuf, source: ModelError },
    #[error("{}: model.path {}: {source}", config.display(), file.display())]
    Vehicle {
        config: PathBuf,
        file: PathBuf,
        source: mqnav::nav::aiding::constraints::VehicleConflict,
    },
    /// The configured network frame contradicts the model's metadata.
    #[error("{}: model.path {}: {source}", config.display(), file.display())]
    Frame {
        config: PathBuf,
        file: PathBuf,
        source: mqnav::nav::aiding::network::FrameConflict,
    },
    #[error("{}: link.signing_key_file: {source}", config.display())]
    SigningKey {
        config: PathBuf,
        source: ConfigError,
    },
    /// The folder a tlog would be written to is not there (the daemon would run unrecorded).
    #[error("tlog {}: the folder {} does not exist", file.display(), dir.display())]
    TlogFolder { file: PathBuf, dir: PathBuf },
}

fn setup(args: &Args) -> Result<Setup, SetupError> {
    let mut cfg = daemon_config::load_daemon(&args.config)?;
    if let Some(c) = &args.connection {
        cfg.link.connection = c.clone();
        cfg.validate().map_err(SetupError::Connection)?;
    }
    // The network, checked against the input it will see before the link is opened.
    let mut ood = None;
    let regressor = match &cfg.model.path {
        Some(path) => {
            // The .onnx named first: a missing one is not reported as its metadata's .json.
            let model = std::fs::metadata(path)
                .map_err(|e| ModelError::Io {
                    file: path.clone(),
                    source: e,
                })
                .and_then(|_| Model::load(path))
                .map_err(|source| SetupError::Model {
                    config: args.config.clone(),
                    source,
                })?;
            // Its platform must be the configured vehicle's class (the motion constraints).
            mqnav::nav::aiding::constraints::Vehicle::resolve(
                cfg.estimator.vehicle,
                Some(&model.meta.platform),
            )
            .map_err(|source| SetupError::Vehicle {
                config: args.config.clone(),
                file: path.clone(),
                source,
            })?;
            // The frame its labels were made in, if configured, must be the metadata's.
            cfg.navigator
                .network
                .frame_conflict(model.output())
                .map_err(|source| SetupError::Frame {
                    config: args.config.clone(),
                    file: path.clone(),
                    source,
                })?;
            ood = Some((model.ood_state.clone(), model.ood_warning()));
            Some(Arc::new(model) as Arc<dyn Regressor>)
        }
        None => None,
    };
    let key = match &cfg.link.signing_key_file {
        Some(p) => {
            Some(
                daemon_config::signing_key(p).map_err(|source| SetupError::SigningKey {
                    config: args.config.clone(),
                    source,
                })?,
            )
        }
        None => None,
    };
    let tlog_dir = args.tlog_dir.as_ref().or(cfg.recording.tlog_dir.as_ref());
    let tlog = match (&args.tlog, tlog_dir) {
        (Some(f), _) => Some(f.clone()),
        (None, Some(dir)) => {
            let secs = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            Some(dir.join(format!("mqnavd-{secs}.tlog")))
        }
        (None, None) => None,
    };
    if let Some(file) = &tlog {
        let dir = file.parent().filter(|d| !d.as_os_str().is_empty());
        if let Some(dir) = dir.filter(|d| !d.is_dir()) {
            return Err(SetupError::TlogFolder {
                file: file.clone(),
                dir: dir.to_path_buf(),
            });
        }
    }
    Ok(Setup {
        cfg,
        regressor,
        ood,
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
        // Written at once; a closed stdout (`| head`) is no panic.
        let _ = std::io::Write::write_all(&mut std::io::stdout(), summary(&args, &s).as_bytes());
        return;
    }
    match &s.ood {
        Some((_, Some(w))) => tracing::warn!("{w}"),
        Some((state, None)) => {
            tracing::info!(ood_statistics = state.name(), "network loaded")
        }
        None => {}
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
    LinkLost(LinkLost),
}

#[derive(Debug, thiserror::Error)]
enum LinkLost {
    #[error("{0}")]
    Io(std::io::Error),
    #[error("silent for {silent_s:.1} s")]
    Silent { silent_s: f64 },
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

/// The host clock the core runs on: seconds since the daemon started.
#[derive(Clone, Copy)]
struct Clock {
    start: Instant,
}

impl Clock {
    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }
    /// The instant of core time `t` (a past or invalid one: the start; None: beyond any wait).
    fn instant(&self, t: f64) -> Option<Instant> {
        let d = Duration::try_from_secs_f64(t.max(0.0)).ok()?;
        self.start.checked_add(d)
    }
}

fn unix_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// systemd's watchdog, pinged from the loop that does the work, so that the pings stop when it
/// does (not from a task of its own, which would prove only that the runtime is alive).
struct Watchdog {
    period: Option<Duration>,
    next: Instant,
}

impl Watchdog {
    fn from_env() -> Self {
        let mut usec = 0u64;
        let period =
            sd_notify::watchdog_enabled(false, &mut usec).then(|| Duration::from_micros(usec / 2));
        Self {
            period,
            next: Instant::now(),
        }
    }
    /// Until the next ping is due (never, without a watchdog).
    async fn due(&self) {
        match self.period {
            Some(_) => tokio::time::sleep_until(self.next.into()).await,
            None => std::future::pending().await,
        }
    }
    fn ping(&mut self) {
        let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Watchdog]);
        self.next = Instant::now() + self.period.unwrap_or(Duration::MAX / 4);
    }
}

type Shutdown = Pin<Box<dyn Future<Output = ()>>>;

/// Await `f` while the watchdog is fed; None: a shutdown signal came first.
async fn until_done<F: Future>(
    f: F,
    dog: &mut Watchdog,
    shutdown: &mut Shutdown,
) -> Option<F::Output> {
    tokio::pin!(f);
    loop {
        tokio::select! {
            biased;
            _ = &mut *shutdown => return None,
            _ = dog.due() => dog.ping(),
            r = &mut f => return Some(r),
        }
    }
}

async fn run(s: Setup, tlog: Option<TlogWriter<std::io::BufWriter<std::fs::File>>>) -> i32 {
    let clock = Clock {
        start: Instant::now(),
    };
    let cfg = s.cfg.clone();
    let ood_statistics = s.ood.as_ref().map_or("no-network", |(st, _)| st.name());
    let ood_warnings = s.ood.as_ref().map_or(0, |(_, w)| u64::from(w.is_some()));
    let mut core = Companion::new(s.cfg, s.regressor);
    if let Some(key) = s.key {
        core = core.with_signing(Signing {
            key,
            link_id: cfg.link.signing_link_id,
        });
    }
    core.set_unix_time(clock.now(), unix_s());
    let mut rec = Recorder {
        tlog,
        failed: false,
    };
    let mut latency = Latency::new();
    let mut shutdown: Shutdown = Box::pin(shutdown_signal());
    // Ready once the configuration and the model are loaded: the link may take a while (a
    // TCP server not up yet), which is the reconnect loop's business, not a failed start.
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);
    let mut dog = Watchdog::from_env();
    let delay = Duration::from_secs_f64(cfg.link.reconnect_delay_s);
    let code = loop {
        let Some(conn) = until_done(open(&cfg), &mut dog, &mut shutdown).await else {
            break 0;
        };
        let conn = match conn {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(connection = %cfg.link.connection, error = %e, "cannot open the link; retrying");
                match until_done(tokio::time::sleep(delay), &mut dog, &mut shutdown).await {
                    Some(()) => continue,
                    None => break 0,
                }
            }
        };
        tracing::info!(connection = %cfg.link.connection, "link open");
        let ended = Io {
            conn: &conn,
            rec: &mut rec,
            latency: &mut latency,
            clock,
        }
        .session(&mut core, &mut dog, &mut shutdown)
        .await;
        rec.flush();
        match ended {
            Ended::Shutdown => break 0,
            Ended::LinkLost(why) => {
                tracing::warn!(reason = %why, "link lost; re-opening");
                if until_done(tokio::time::sleep(delay), &mut dog, &mut shutdown)
                    .await
                    .is_none()
                {
                    break 0;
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
        // Whether the OOD gate had the network's statistics, and the start-up warning that a
        // fitted model lacked its own (it is then gated without an out-of-distribution score).
        network_ood_statistics = ood_statistics,
        network_ood_warnings = ood_warnings,
        // What became of the network's windows wanted in outages (`navigator.network_use`):
        // scored by the out-of-distribution gate (admitted, handed to the periodicity detector,
        // refused, fused inflated), checked and passed by the periodicity gate, kept out by the
        // learnt agreement or error bound, refused by the filter; and those learnt from while
        // GNSS aided.
        network_ood_admitted = nav.ood_admitted,
        network_ood_asked_detector = nav.ood_asked_detector,
        network_ood_refused = nav.ood_refused,
        network_ood_inflated = nav.ood_inflated,
        network_periodic_checks = nav.periodic_checks,
        network_periodic_passed = nav.periodic_fired,
        network_untrusted = nav.network_untrusted,
        network_rejected = nav.network_rejected,
        network_learned = nav.network_learned,
        drag_fused = nav.constraints.drag.fused,
        drag_rejected = nav.constraints.drag.rejected,
        at_rest = nav.constraints.at_rest,
        zupt_fused = nav.constraints.zupt.fused,
        zupt_rejected = nav.constraints.zupt.rejected,
        // A multirotor's detector called at rest where the autopilot did not say it is on the
        // ground (no zero velocity); the autopilot's ground states passed on; its
        // EXTENDED_SYS_STATE heard and refused (a state out of range).
        at_rest_not_on_ground = nav.constraints.at_rest_not_on_ground,
        ground_states = st.ground_states,
        landed_state_messages = core.link_stats().landed_state_messages,
        landed_state_refused = st.landed_state_refused,
        initialisations = st.initialisations,
        clock_restarts = st.clock_restarts,
        estimator_failures = st.estimator_failures,
        poses = st.poses_sent,
        withheld = st.poses_withheld,
        held_for_origin = st.poses_held,
        baro_samples = st.baro_samples,
        baro_refused = core.link_stats().baro_refused,
        baro_fused = nav.baro_fused,
        baro_frozen = nav.baro_frozen,
        gnss_velocity_fused = nav.gnss_vel_fused,
        gnss_velocity_refused = core.link_stats().gnss_velocity_refused,
        frames = st.frames,
        lost_frames = st.frames_lost,
        unsigned_rejected = st.unsigned_rejected,
        bad_signature_rejected = st.bad_signature_rejected,
        replayed_rejected = st.replayed_rejected,
        pose_latency_p50_us = latency.quantile_us(0.5),
        pose_latency_p99_us = latency.quantile_us(0.99),
        "mqnavd stopped"
    );
    code
}

/// `--check-config`'s summary: what the daemon will ask of the autopilot and use.
fn summary(args: &Args, s: &Setup) -> String {
    use std::fmt::Write as _;
    let c = &s.cfg;
    let mut out = String::new();
    let _ = writeln!(out, "configuration {}: OK", args.config.display());
    let signing = match (s.key.is_some(), c.link.require_signed) {
        (false, _) => "off",
        (true, true) => "required",
        (true, false) => "signing outgoing",
    };
    let _ = writeln!(
        out,
        "  link        {} (MAVLink 1 accepted: {}, signing: {signing})",
        c.link.connection, c.link.accept_mavlink1
    );
    let _ = writeln!(
        out,
        "  imu         {:?} resampled to {} Hz",
        c.input.imu_source, c.input.imu_rate_hz
    );
    // The companion's own requests, as it will send them.
    let streams = StreamRequests::new(c.input.imu_source, c.input.baro_source, &c.autopilot)
        .asked()
        .iter()
        .map(|(id, hz)| format!("{id} at {hz} Hz"))
        .collect::<Vec<_>>()
        .join(", ");
    let _ = match c.autopilot.request_streams {
        true => writeln!(
            out,
            "  streams     message ids {streams} (SET_MESSAGE_INTERVAL)"
        ),
        false => writeln!(
            out,
            "  streams     not asked for (autopilot.request_streams: false)"
        ),
    };
    let e = &c.estimator;
    let _ = writeln!(
        out,
        "  aiding      barometer {:?}{}, GNSS velocity {}, constraints {:?} ({})",
        c.input.baro_source,
        if e.baro.enabled { "" } else { " (off)" },
        if e.gnss.fuse_velocity { "on" } else { "off" },
        e.constraints.apply,
        e.vehicle
            .map_or("vehicle from the model".into(), |v| format!("{v:?}")),
    );
    let network = match (&c.model.path, c.navigator.network_use) {
        (None, _) => "none (inertial dead reckoning only)".to_string(),
        (Some(p), NetworkUse::Off) => {
            format!("{} (loaded, off: navigator.network_use)", p.display())
        }
        (Some(p), NetworkUse::Outages) => {
            format!("{} (used in GNSS outages, behind its gates)", p.display())
        }
        (Some(p), NetworkUse::Always) => format!("{} (used throughout)", p.display()),
    };
    let _ = writeln!(out, "  network     {network}");
    if let Some(r) = &s.regressor {
        let o = r.output();
        let frame = match (c.navigator.network.frame, o.frame) {
            (Some(f), _) => format!("{} (navigator.network.frame)", f.name()),
            (None, Some(f)) => format!("{} (the model's output.label_frame)", f.name()),
            (None, None) => "the platform's (the model states none)".into(),
        };
        let variance = match o.variance_calibrated {
            true => "calibrated at export (no platform inflation on top)",
            false => "as trained",
        };
        let _ = writeln!(out, "              frame {frame}, variance {variance}");
        // The detector as the navigator resolves it: configured, else the platform's.
        let vehicle =
            mqnav::nav::aiding::constraints::Vehicle::resolve(c.estimator.vehicle, r.platform())
                .ok()
                .flatten();
        let periodic = c
            .navigator
            .require_periodic
            .unwrap_or(mqnav::nav::navigator::NavigatorConfig::platform_requires_periodic(vehicle));
        let far = match periodic {
            true => "far windows only where the periodicity detector fires",
            false => "far windows at the inflated variance: no periodicity detector",
        };
        let gate = match s.ood.as_ref().map(|(st, _)| st) {
            Some(OodState::Loaded { windows }) if c.navigator.ood_gate.enabled => format!(
                "out-of-distribution score against {windows} training windows ({}; {far})",
                c.model
                    .path
                    .as_deref()
                    .map_or_else(String::new, |p| ood_path(p).display().to_string())
            ),
            _ if !periodic => "none but the learnt agreement with GNSS (no out-of-distribution \
                               score, no periodicity detector: navigator.require_periodic, or \
                               the platform's)"
                .to_string(),
            _ if !c.navigator.ood_gate.enabled => {
                "the periodicity detector (navigator.ood_gate off)".to_string()
            }
            _ => "the periodicity detector alone (no out-of-distribution statistics)".into(),
        };
        let _ = writeln!(out, "              gate {gate}");
        if let Some((_, Some(w))) = &s.ood {
            let _ = writeln!(out, "  warning     {w}");
        }
    }
    let _ = writeln!(
        out,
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
    let tlog = s
        .tlog
        .as_ref()
        .map_or("off".into(), |p| p.display().to_string());
    let _ = writeln!(out, "  tlog        {tlog}");
    out
}

async fn open(cfg: &DaemonConfig) -> std::io::Result<Conn> {
    let mut c = mavlink::connect_async::<MavMessage>(&cfg.link.connection).await?;
    c.set_protocol_version(MavlinkVersion::V2);
    c.set_allow_recv_any_version(cfg.link.accept_mavlink1);
    // No signing set up in the crate: its reader would drop frames with a bad signature
    // silently. The core checks and counts them, and signs what we send.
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

/// What a session moves frames between: the link, the tlog, the latency figures.
struct Io<'a> {
    conn: &'a Conn,
    rec: &'a mut Recorder,
    latency: &'a mut Latency,
    clock: Clock,
}

impl Io<'_> {
    /// One link session, until shutdown or the link is lost: a frame, the core's next timeout,
    /// the watchdog or a signal; then what the core framed goes out and its events are handled.
    async fn session(
        &mut self,
        core: &mut Companion,
        dog: &mut Watchdog,
        shutdown: &mut Shutdown,
    ) -> Ended {
        core.handle_reconnected(self.clock.now());
        let conn = self.conn;
        // Never dropped while a frame is half read: re-armed after each one.
        let mut recv = std::pin::pin!(conn.recv_raw());
        loop {
            let mut arrived = None;
            let deadline = core.poll_timeout().and_then(|t| self.clock.instant(t));
            let timeout = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d.into()).await,
                    None => std::future::pending().await,
                }
            };
            // The core's timeout before a frame: the deferred network update must run before
            // the next frame is handled, as it did right after the last one.
            tokio::select! {
                biased;
                _ = &mut *shutdown => return Ended::Shutdown,
                _ = dog.due() => dog.ping(),
                _ = timeout => {
                    let t = self.clock.now();
                    core.set_unix_time(t, unix_s());
                    core.handle_timeout(t);
                }
                frame = &mut recv => {
                    recv.set(conn.recv_raw());
                    match frame {
                        Ok(raw) => {
                            arrived = Some(Instant::now());
                            self.rec.frame(raw_bytes(&raw));
                            core.handle_frame(self.clock.now(), &raw);
                        }
                        Err(mavlink::error::MessageReadError::Io(e)) => {
                            return Ended::LinkLost(LinkLost::Io(e))
                        }
                        // Parse errors are skipped by the framing itself; anything else: go on.
                        Err(e) => tracing::debug!(error = %e, "unreadable frame"),
                    }
                }
            }
            self.transmit(core, arrived).await;
            while let Some(ev) = core.poll_event() {
                match ev {
                    Event::LinkSilent { silent_s, reopen } => {
                        tracing::warn!(silent_s, "nothing heard from the autopilot");
                        if reopen {
                            return Ended::LinkLost(LinkLost::Silent { silent_s });
                        }
                    }
                    Event::Health(h) => {
                        tracing::info!(target: "mqnavd::health", "{h}");
                        let status = format!("{} {}", h.mode, h.pose_hz.round());
                        let _ =
                            sd_notify::notify(false, &[sd_notify::NotifyState::Status(&status)]);
                    }
                    // The core logs the rest itself.
                    _ => {}
                }
            }
        }
    }

    /// Send (and record) what the core framed, in order; a frame's pose latency when it made one.
    async fn transmit(&mut self, core: &mut Companion, arrived: Option<Instant>) {
        let mut pose = false;
        while let Some(t) = core.poll_transmit() {
            pose |= t.is_pose();
            self.rec.frame(t.bytes());
            if let Err(e) = self.conn.send_raw(&MAVLinkMessageRaw::V2(*t.frame())).await {
                tracing::debug!(error = %e, "send failed");
            }
        }
        if let (Some(t), true) = (arrived, pose) {
            self.latency.add(t.elapsed());
        }
    }
}

fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}
