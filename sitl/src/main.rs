//! `mqnav-sitl`: the replay harness. See `mqnav-sitl --help`.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mqnav::dataset::{self, FlightPath, Selection};
use mqnav_sitl::autopilot::{AutopilotConfig, AutopilotKind, ImuMessage};
use mqnav_sitl::harness::{self, FlightOptions, FlightReport, Target};
use mqnav_sitl::runner::{RunOptions, Timing};
use mqnav_sitl::scenario::{Jump, LinkFaults, Reboot, Scenario, Window};
use mqnav_sitl::{plot, replay, report};
use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "mqnav-sitl",
    version,
    about = "Replay harness for mqnavd: stands in for the autopilot, replays recorded flights or tlogs over MAVLink, injects GNSS outages and link faults, and scores what the daemon sends back",
    long_about = "Replay harness for mqnavd. It stands in for the autopilot (ArduPilot or PX4) on a real \
MAVLink/UDP link: it replays a recorded flight (the dataset layouts of ../shared/data) as RAW_IMU or \
HIGHRES_IMU at the recording's rate, GPS_RAW_INT with PROTOCOL.md's seeded noise, ATTITUDE, \
HEARTBEAT and GPS_GLOBAL_ORIGIN, honours the daemon's stream requests and commands, cuts GNSS and \
injects faults on schedule, and scores the VISION_POSITION_ESTIMATEs (or ODOMETRY) it gets back \
against the reference trajectory: RMSE, horizontal RMSE and maximum error per phase (GNSS-aided, \
outage, spoofed), estimates produced against expected, the longest gap, and the offline `mqnav eval` \
S6 figure (S7 with --s7) on the same path, IMU and noise draw beside it, with both filters' outage \
error, variance and NEES at the same samples. Writes a JSON report and an SVG plot.\n\n\
Timing: accelerated lockstep by default (after each 1/30 s of IMU time the harness waits for the \
daemon's answer to a TIMESYNC, so the daemon sees exactly what it would in real time, in seconds), \
or --realtime.\n\nExample (the README's main job):\n  mqnav-sitl fly --data data/ansfl-quadrotor-sample\n\
Replays every bundled path with GNSS for 10 s and then an outage to the end (PROTOCOL.md S6), \
starting target/release/mqnavd for each, prints the score table and writes out/sitl/."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Replay recorded flights through the daemon and score them.
    Fly(Box<FlyArgs>),
    /// Replay a tlog's autopilot traffic to the daemon with its timing.
    Tlog(replay::TlogArgs),
    /// Fly ONE daemon for hours of accelerated flight through every fault in turn.
    #[command(long_about = SOAK_ABOUT)]
    Soak(Box<SoakArgs>),
    /// Fly a real ArduCopter (SITL or a bench autopilot) with mqnavd beside it.
    Copter(Box<mqnav_sitl::ardupilot::cli::CopterArgs>),
}

const SOAK_ABOUT: &str = "Soak test: ONE mqnavd process flies the dataset's paths back to back as \
one continuous flight (the autopilot's clock and the IMU stream never break), looping the set until \
--hours of flight time, in accelerated lockstep, with one fault per path (segment), cycling through \
--faults: none, loss (20 %), jitter (20 ms + 0-30 ms), reorder (5 %), duplicate (5 %), imu-gap \
(0.5 s), gnss-jump (30 m for 2.5 s, refused, and every other time for 10 s, re-anchored on), \
gnss-outage (20 s), reboot (autopilot clock back to 0, 1 s silent), link-drop (2 s). \
Joins (--joins): `continuous` (default) moves each path rigidly so it starts where and with the \
heading the previous one ended (the remaining speed step is absorbed through GNSS: no teleport, \
no re-anchoring needed); `teleport` keeps each path's coordinates, so every join is a persistent \
GNSS offset the daemon must re-anchor on (counted as reset_counter changes).\n\n\
Prints and writes to OUT/soak.json: estimates produced vs expected, the longest gap (overall and \
outside deliberate outages), the daemon's VmRSS at start, every --memory-every s of flight and at \
the end with its slope (kB per hour of flight, after the first 10 %), GNSS fixes rejected (the \
daemon's last health line) and recoveries (STATUSTEXT), re-anchorings, unjustified position jumps \
(output safety), faults survived per kind, and the wall time.\n\n\
Example (the issue's one-hour soak, about a minute of wall time on 2 cores):\n  \
mqnav-sitl soak --hours 1\n\
(default data ../shared/data/ansfl-quadrotor, IMU 1; exit status 1 if a fault is not survived \
or the daemon dies).";

#[derive(clap::Args)]
struct SoakArgs {
    /// Dataset folder(s).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "../shared/data/ansfl-quadrotor"
    )]
    data: Vec<PathBuf>,
    /// Paths (as for `fly`). Default: all.
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
    /// The IMU replayed.
    #[arg(long, default_value_t = 1)]
    imu: u32,
    /// Flight time, hours (at least; the last path is flown to its end).
    #[arg(long, default_value_t = 1.0)]
    hours: f64,
    /// How consecutive paths are joined.
    #[arg(long, value_enum, default_value = "continuous")]
    joins: mqnav_sitl::soak::Joins,
    /// The faults, one per segment, in turn (comma-separated). Default: all ten.
    #[arg(long, value_enum, value_delimiter = ',')]
    faults: Vec<mqnav_sitl::soak::FaultKind>,
    /// Flight seconds between two samples of the daemon's VmRSS.
    #[arg(long, default_value_t = 60.0)]
    memory_every: f64,
    /// GNSS noise draw.
    #[arg(long, default_value_t = 0)]
    draw: u32,
    /// Seed of the link faults.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, value_enum, default_value = "ardupilot")]
    autopilot: AutopilotKind,
    /// Stream IMU, GPS and ATTITUDE from boot (and after each reboot) without being asked.
    #[arg(long)]
    streams_at_boot: bool,
    /// PROTOCOL.md's S7 sensors throughout: the barometer and the receiver's velocity.
    #[arg(long)]
    s7: bool,
    /// Lockstep epochs per second of IMU time.
    #[arg(long, default_value_t = 30.0)]
    epoch_hz: f64,
    /// The daemon binary (default as for `fly`).
    #[arg(long)]
    daemon: Option<PathBuf>,
    /// Daemon configuration to use (default: generated, documented defaults plus the shipped
    /// model, the IMU source and a health line every second, which the soak's counts read).
    #[arg(long, conflicts_with_all = ["model", "max_sigma"])]
    daemon_config: Option<PathBuf>,
    /// Model for the generated configuration.
    #[arg(long)]
    model: Option<PathBuf>,
    /// `output.max_horizontal_sigma_m` of the generated configuration (default: 50 m).
    #[arg(long)]
    max_sigma: Option<f64>,
    /// Output folder (daemon configuration and log, soak.json).
    #[arg(long, default_value = "out/sitl-soak")]
    out: PathBuf,
    /// JSON report (default: OUT/soak.json).
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(clap::Args)]
struct FlyArgs {
    /// Dataset folder(s) in a published layout (ansfl-quadrotor CSV, morpinet-rccar .npy).
    #[arg(long, value_delimiter = ',', required = true)]
    data: Vec<PathBuf>,
    /// Paths: full names (Horizontal/path_1), bare names (path_1), sets (StraightLine) or RC-car
    /// missions (h). Default: all.
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
    /// IMU numbers to replay, one replay each. Default: the first IMU of each path.
    #[arg(long, value_delimiter = ',')]
    imus: Vec<u32>,
    /// GNSS noise draw (PROTOCOL.md seed "{dataset}/{path}/{imu}/{draw}", as `mqnav eval`).
    #[arg(long, default_value_t = 0)]
    draw: u32,
    /// GNSS receiver rate, Hz (the fixes keep PROTOCOL.md's noise).
    #[arg(long, default_value_t = 1.0)]
    gnss_rate: f64,

    /// Which autopilot to stand in for (HEARTBEAT, default IMU message).
    #[arg(long, value_enum, default_value = "ardupilot")]
    autopilot: AutopilotKind,
    /// IMU message (default: RAW_IMU for ArduPilot, HIGHRES_IMU for PX4).
    #[arg(long, value_enum)]
    imu_message: Option<ImuMessage>,
    /// Stream IMU, GPS and ATTITUDE from boot, without waiting for the daemon's requests.
    #[arg(long)]
    streams_at_boot: bool,
    /// Send a noise-free fix with this accuracy (m) at the replay start before the receiver's
    /// first: the protocol's initial state (reference at t0, `mqnav eval`'s 0.5 m), for comparing
    /// with the offline evaluation. Default: the daemon starts from the first noisy fix.
    #[arg(long)]
    initial_fix: Option<f64>,
    /// The autopilot's uptime at the replay start, s.
    #[arg(long, default_value_t = 20.0)]
    boot_offset: f64,

    /// GNSS outage: START (s after the replay start, to the end) or START+DURATION; repeatable;
    /// "none" for GNSS throughout. Default: 10 (PROTOCOL.md S6).
    #[arg(long)]
    outage: Vec<String>,
    /// In an outage send no GPS_RAW_INT at all (default: fixes with fix_type NO_FIX).
    #[arg(long)]
    outage_silent: bool,
    /// PROTOCOL.md's S7 sensors: --barometer and --receiver-velocity together.
    #[arg(long)]
    s7: bool,
    /// The autopilot streams the S7 barometer (SCALED_PRESSURE; PX4: in HIGHRES_IMU).
    #[arg(long)]
    barometer: bool,
    /// GPS_RAW_INT carries the S7 receiver's velocity with its accuracy (default: the reference
    /// velocity without one, which the daemon only initialises from).
    #[arg(long)]
    receiver_velocity: bool,
    /// Spoofing-like GNSS jump: START+DURATION:N[/E[/D]] metres, e.g. 15+2.5:30; repeatable.
    #[arg(long)]
    gnss_jump: Vec<Jump>,
    /// IMU dropout: START+DURATION; repeatable.
    #[arg(long)]
    imu_gap: Vec<Window>,
    /// Autopilot reboot at START (its clock restarts at 0), silent for DURATION (default 1 s).
    #[arg(long)]
    reboot: Vec<Reboot>,
    /// Link down both ways for START+DURATION, then back; repeatable.
    #[arg(long)]
    link_drop: Vec<Window>,
    /// Frames lost at random, percent.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// The simulated receiver's lag, ms: fixes are stamped (GPS_RAW_INT `time_usec`) this long
    /// after their measurement (ArduPilot SITL's SIM_GPS1_LAG_MS); the generated daemon
    /// configuration sets `estimator.gnss.receiver_delay_ms` to it.
    #[arg(long, default_value_t = 0.0)]
    gnss_lag: f64,
    /// Fixes leave the autopilot this long after their stamp (its stream's phase), ms.
    #[arg(long, default_value_t = 0.0)]
    gnss_send_delay: f64,
    /// Link latency, ms.
    #[arg(long, default_value_t = 0.0)]
    latency: f64,
    /// Extra latency uniform in [0, JITTER] ms (order kept).
    #[arg(long, default_value_t = 0.0)]
    jitter: f64,
    /// Frames swapped with the next one, percent.
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Frames delivered twice, percent.
    #[arg(long, default_value_t = 0.0)]
    duplicate: f64,
    /// Seed of the link faults.
    #[arg(long, default_value_t = 0)]
    seed: u64,

    /// Pace by the wall clock instead of lockstep.
    #[arg(long)]
    realtime: bool,
    /// Real-time speed factor (with --realtime).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Lockstep epochs per second of IMU time.
    #[arg(long, default_value_t = 30.0)]
    epoch_hz: f64,

    /// The daemon binary (default: $MQNAVD, next to this binary, target/{release,debug}).
    #[arg(long)]
    daemon: Option<PathBuf>,
    /// Daemon configuration to use (default: generated per replay, documented defaults plus the
    /// platform's shipped model and the IMU source).
    #[arg(long)]
    daemon_config: Option<PathBuf>,
    /// Model for the generated configuration (default: models/<platform>-compact.onnx).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Talk to a daemon already running instead (udpout:HOST:PORT, where it listens with udpin);
    /// one path and IMU only, as the daemon keeps its state.
    #[arg(long)]
    connection: Option<String>,
    /// Expected output rate of the daemon, Hz.
    #[arg(long, default_value_t = 30.0)]
    output_rate: f64,
    /// Ask the generated configuration for ODOMETRY as well.
    #[arg(long)]
    odometry: bool,
    /// `output.max_horizontal_sigma_m` of the generated configuration, m (default: its 50 m):
    /// a small bound shows the daemon withholding its position.
    #[arg(long)]
    max_sigma: Option<f64>,
    /// MAVLink 2 signing: the key file (64 hex digits, or a passphrase hashed with SHA-256, as
    /// the daemon's `link.signing_key_file`). The harness signs its frames, and the generated
    /// configuration gives the daemon the same key (with `link.require_signed`'s default, true).
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// With --signing-key: send the autopilot's frames unsigned (only the lockstep barrier is
    /// signed), to check that the daemon uses none of them and counts them (its final log line's
    /// unsigned_rejected). Implies --streams-at-boot (the daemon never hears it to ask).
    #[arg(long, requires = "signing_key")]
    unsigned: bool,

    /// Output folder (daemon configurations and logs, tlogs, report, plot).
    #[arg(long, default_value = "out/sitl")]
    out: PathBuf,
    /// JSON report (default: OUT/report.json).
    #[arg(long)]
    json: Option<PathBuf>,
    /// SVG plot (default: OUT/replay.svg; "none" to skip).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Plot at most this many replays.
    #[arg(long, default_value_t = 12)]
    plot_max: usize,
    /// Record tlogs of both sides of every replay into OUT.
    #[arg(long)]
    tlog: bool,
    /// Skip the offline `mqnav eval` comparison (S6; S7 with --s7).
    #[arg(long)]
    no_offline: bool,
    /// Write each replay's estimates beside the offline run's at the same times to
    /// OUT/<path>-imu<N>-points.csv (errors, covariances and NEES of both).
    #[arg(long)]
    points: bool,
    /// Replays run at once (each with its own daemon). Default: the number of cores.
    #[arg(long)]
    jobs: Option<usize>,
}

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let r = match Cli::parse().cmd {
        Cmd::Fly(a) => fly(*a),
        Cmd::Tlog(a) => replay::run_cli(a),
        Cmd::Soak(a) => soak(*a),
        Cmd::Copter(a) => mqnav_sitl::ardupilot::cli::run_cli(*a),
    };
    if let Err(e) = r {
        eprintln!("mqnav-sitl: {e:#}");
        std::process::exit(1);
    }
}

fn scenario(a: &FlyArgs) -> Result<Scenario> {
    let mut sc = Scenario::default();
    if !a.outage.is_empty() {
        sc.outages.clear();
        for o in &a.outage {
            if o.eq_ignore_ascii_case("none") {
                continue;
            }
            sc.outages
                .push(o.parse().map_err(|e| anyhow::anyhow!("--outage {e}"))?);
        }
    }
    sc.outage_silent = a.outage_silent;
    sc.barometer = a.barometer || a.s7;
    sc.receiver_velocity = a.receiver_velocity || a.s7;
    sc.jumps = a.gnss_jump.clone();
    sc.imu_gaps = a.imu_gap.clone();
    sc.reboots = a.reboot.clone();
    sc.reboots.sort_by(|x, y| x.at.total_cmp(&y.at));
    sc.link_drops = a.link_drop.clone();
    sc.link = LinkFaults {
        loss_pct: a.loss,
        latency_s: a.latency * 1e-3,
        jitter_s: a.jitter * 1e-3,
        reorder_pct: a.reorder,
        duplicate_pct: a.duplicate,
    };
    sc.seed = a.seed;
    sc.gnss_lag_s = a.gnss_lag * 1e-3;
    sc.gnss_send_delay_s = a.gnss_send_delay * 1e-3;
    sc.validate().map_err(anyhow::Error::msg)?;
    Ok(sc)
}

/// A model named on the command line must be there: a replay silently without the network would
/// score something else than what was asked for.
fn check_model(model: &Option<PathBuf>) -> Result<()> {
    if let Some(m) = model {
        if !m.is_file() {
            bail!("--model {}: no such file", m.display());
        }
    }
    Ok(())
}

/// A configuration named on the command line is checked at once, as the daemon would: else every
/// replay's daemon exits 78 and the harness waits for requests that never come.
fn check_daemon_config(config: &Option<PathBuf>) -> Result<()> {
    if let Some(c) = config {
        mqnav::mavlink::config::load_daemon(c)
            .map_err(|e| anyhow::anyhow!("--daemon-config {}: {e}", c.display()))?;
    }
    Ok(())
}

fn fly(a: FlyArgs) -> Result<()> {
    check_model(&a.model)?;
    check_daemon_config(&a.daemon_config)?;
    let sc = scenario(&a)?;
    if a.realtime && !(a.speed > 0.0 && a.speed <= 1000.0) {
        bail!("--speed must be in (0, 1000]");
    }
    if !(a.epoch_hz >= 1.0 && a.epoch_hz <= 1000.0) {
        bail!("--epoch-hz must be in [1, 1000]");
    }
    let started = Instant::now();
    let sel = Selection {
        paths: a.paths.clone(),
        imus: a.imus.clone(),
    };
    let mut paths: Vec<FlightPath> = Vec::new();
    for d in &a.data {
        paths.extend(
            dataset::load_dir(d, &sel).with_context(|| format!("loading {}", d.display()))?,
        );
    }
    // One replay per (path, IMU): the selected IMUs, or each path's first.
    let jobs_list: Vec<(usize, usize)> = paths
        .iter()
        .enumerate()
        .flat_map(|(pi, p)| {
            let idx: Vec<usize> = if a.imus.is_empty() {
                vec![0]
            } else {
                (0..p.imus.len())
                    .filter(|&i| a.imus.contains(&p.imus[i].id))
                    .collect()
            };
            idx.into_iter().map(move |i| (pi, i))
        })
        .collect();
    let target = match &a.connection {
        Some(c) => {
            if jobs_list.len() != 1 {
                bail!(
                    "--connection: an external daemon keeps its state between replays; select one \
                     path and IMU ({} selected)",
                    jobs_list.len()
                );
            }
            Target::External(mqnav_sitl::parse_udpout(c)?)
        }
        None => Target::Spawn {
            bin: match &a.daemon {
                Some(d) => d.clone(),
                None => mqnav_sitl::daemon::locate()?,
            },
            config: a.daemon_config.clone(),
            model: a.model.clone(),
        },
    };
    let opts = FlightOptions {
        autopilot: AutopilotConfig {
            kind: a.autopilot,
            imu_message: a
                .imu_message
                .unwrap_or(ImuMessage::for_autopilot(a.autopilot)),
            boot_offset_s: a.boot_offset,
            // An unsigned autopilot is never heard, so never asked for its streams.
            streams_at_boot: a.streams_at_boot || a.unsigned,
            ..Default::default()
        },
        scenario: sc,
        run: RunOptions {
            timing: if a.realtime {
                Timing::RealTime { speed: a.speed }
            } else {
                Timing::Lockstep {
                    epoch_hz: a.epoch_hz,
                }
            },
            signing: match &a.signing_key {
                Some(k) => Some(mqnav_sitl::runner::Signing {
                    key: mqnav::mavlink::config::signing_key(k)
                        .map_err(|e| anyhow::anyhow!("{e}"))?,
                    link_id: 0,
                    autopilot_unsigned: a.unsigned,
                }),
                None => None,
            },
            ..Default::default()
        },
        gnss: mqnav::nav::aiding::gnss::GnssModel {
            rate_hz: a.gnss_rate,
            ..Default::default()
        },
        draw: a.draw,
        target,
        work_dir: a.out.clone(),
        tlogs: a.tlog,
        offline: !a.no_offline,
        output_rate_hz: a.output_rate,
        odometry: a.odometry,
        initial_fix_m: a.initial_fix,
        max_horizontal_sigma_m: a.max_sigma,
        daemon_signing_key: a.signing_key.clone(),
        health_interval_s: 10.0,
    };
    let loaded_s = started.elapsed().as_secs_f64();
    // Progress in tenths of a replay second, over all replays.
    let total: f64 = jobs_list
        .iter()
        .map(|&(p, _)| {
            let r = &paths[p].reference;
            r.last().map_or(0.0, |x| x.t) - r.first().map_or(0.0, |x| x.t)
        })
        .sum();
    let bar = ProgressBar::new((total * 10.0) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} replayed {msg} [{bar:40}] {percent}% of the flights' time, {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .max(1);
    let next = Mutex::new(0usize);
    let results: Mutex<Vec<(usize, Result<FlightReport>)>> = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.min(jobs_list.len()) {
            s.spawn(|| loop {
                let k = {
                    let mut n = next.lock().expect("not poisoned");
                    let k = *n;
                    *n += 1;
                    k
                };
                let Some(&(pi, ii)) = jobs_list.get(k) else {
                    return;
                };
                let last = Mutex::new(0.0f64);
                let progress = |done: f64, _total: f64| {
                    let mut l = last.lock().expect("not poisoned");
                    let d = ((done - *l) * 10.0).max(0.0) as u64;
                    if d > 0 {
                        bar.inc(d);
                        *l += d as f64 / 10.0;
                    }
                };
                let r = harness::replay_flight(&paths[pi], ii, &opts, &progress);
                bar.set_message(format!(
                    "{}/{}",
                    results.lock().expect("not poisoned").len() + 1,
                    jobs_list.len()
                ));
                results.lock().expect("not poisoned").push((k, r));
            });
        }
    });
    bar.finish_and_clear();
    let mut results = results.into_inner().expect("not poisoned");
    results.sort_by_key(|r| r.0);
    let mut reports = Vec::new();
    let mut failed = Vec::new();
    for (k, r) in results {
        let (pi, ii) = jobs_list[k];
        match r {
            Ok(rep) => reports.push(rep),
            Err(e) => failed.push(format!(
                "{} IMU {}: {e:#}",
                paths[pi].name, paths[pi].imus[ii].id
            )),
        }
    }
    let wall_s = started.elapsed().as_secs_f64();
    let pooled = harness::pool(&reports);
    print!("{}", report::table(&reports, &pooled));
    println!(
        "{} replays in {:.1} s wall ({:.1} s loading the data, {} at once, {}); {:.0} s of flight",
        reports.len(),
        wall_s,
        loaded_s,
        jobs,
        match opts.run.timing {
            Timing::Lockstep { epoch_hz } => format!("lockstep at {epoch_hz} epochs/s"),
            Timing::RealTime { speed } => format!("real time × {speed}"),
        },
        reports.iter().map(|r| r.duration_s).sum::<f64>()
    );
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    if a.points {
        for r in &reports {
            let f = a
                .out
                .join(format!("{}-points.csv", harness::slug(&r.recording)));
            std::fs::write(&f, report::points_csv(r))
                .with_context(|| format!("writing {}", f.display()))?;
        }
    }
    let json = a.json.clone().unwrap_or_else(|| a.out.join("report.json"));
    report::write_json(&json, &a.data, &opts, &reports, &pooled, &failed, wall_s)?;
    println!("report: {}", json.display());
    let plot_file = a.plot.clone().unwrap_or_else(|| a.out.join("replay.svg"));
    if plot_file.as_os_str() != "none" && !reports.is_empty() {
        let rows: Vec<plot::PathPlot> = reports
            .iter()
            .take(a.plot_max)
            .map(|r| report::plot_row(r, &opts.scenario))
            .collect();
        let title = format!(
            "mqnavd replayed by mqnav-sitl: {}",
            report::scenario_summary(&opts.scenario)
        );
        plot::write(&plot_file, &title, &rows).map_err(anyhow::Error::msg)?;
        println!(
            "plot: {}{}",
            plot_file.display(),
            if reports.len() > a.plot_max {
                format!(" (the first {} of {} replays)", a.plot_max, reports.len())
            } else {
                String::new()
            }
        );
    }
    if !failed.is_empty() {
        for f in &failed {
            eprintln!("mqnav-sitl: {f}");
        }
        bail!("{} of {} replays failed", failed.len(), jobs_list.len());
    }
    Ok(())
}

fn soak(a: SoakArgs) -> Result<()> {
    use mqnav_sitl::soak::{self, FaultKind, SoakOptions};
    check_model(&a.model)?;
    check_daemon_config(&a.daemon_config)?;
    if !(a.hours > 0.0 && a.hours <= 100.0) {
        bail!("--hours must be in (0, 100]");
    }
    let sel = Selection {
        paths: a.paths.clone(),
        imus: vec![a.imu],
    };
    let mut paths: Vec<FlightPath> = Vec::new();
    for d in &a.data {
        paths.extend(
            dataset::load_dir(d, &sel).with_context(|| format!("loading {}", d.display()))?,
        );
    }
    let chosen: Vec<(&FlightPath, usize)> = paths
        .iter()
        .filter_map(|p| p.imus.iter().position(|i| i.id == a.imu).map(|i| (p, i)))
        .collect();
    if chosen.is_empty() {
        bail!("no path with IMU {} in {:?}", a.imu, a.data);
    }
    let target = Target::Spawn {
        bin: match &a.daemon {
            Some(d) => d.clone(),
            None => mqnav_sitl::daemon::locate()?,
        },
        config: a.daemon_config.clone(),
        model: a.model.clone(),
    };
    let mut flight = FlightOptions::new(target, a.out.clone());
    flight.autopilot = AutopilotConfig {
        kind: a.autopilot,
        imu_message: ImuMessage::for_autopilot(a.autopilot),
        streams_at_boot: a.streams_at_boot,
        ..Default::default()
    };
    flight.run.timing = Timing::Lockstep {
        epoch_hz: a.epoch_hz,
    };
    flight.scenario.seed = a.seed;
    flight.scenario.barometer = a.s7;
    flight.scenario.receiver_velocity = a.s7;
    flight.draw = a.draw;
    flight.max_horizontal_sigma_m = a.max_sigma;
    flight.health_interval_s = 1.0;
    let o = SoakOptions {
        flight,
        flight_s: a.hours * 3600.0,
        joins: a.joins,
        faults: if a.faults.is_empty() {
            FaultKind::ALL.to_vec()
        } else {
            a.faults.clone()
        },
        memory_every_s: a.memory_every,
    };
    let bar = ProgressBar::new((o.flight_s * 10.0) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} soak [{bar:40}] {percent}% of the flight time, {elapsed} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let progress = |done: f64, _total: f64| bar.set_position((done * 10.0) as u64);
    let r = soak::run(&chosen, &o, &progress);
    bar.finish_and_clear();
    let r = r?;
    print!("{}", soak::summary(&r));
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let json = a.json.clone().unwrap_or_else(|| a.out.join("soak.json"));
    let v = serde_json::json!({
        "tool": "mqnav-sitl soak",
        "version": env!("CARGO_PKG_VERSION"),
        "data": a.data,
        "imu": a.imu,
        "hours_asked": a.hours,
        "faults": o.faults,
        "autopilot": o.flight.autopilot,
        "timing": o.flight.run.timing,
        "report": r,
    });
    std::fs::write(&json, serde_json::to_string_pretty(&v)?)
        .with_context(|| format!("writing {}", json.display()))?;
    println!("report: {}", json.display());
    if r.faults_survived < r.faults_injected {
        bail!(
            "{} of {} faults not survived",
            r.faults_injected - r.faults_survived,
            r.faults_injected
        );
    }
    Ok(())
}
