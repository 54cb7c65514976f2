//! One replay of one recorded flight, end to end: prepare the recording, start the daemon (or use
//! one already running), run the shell, score, and compute the offline `mqnav eval` S6 figure (S7
//! where the autopilot streams the S7 sensors) on the same path, IMU, draw and configuration for
//! comparison.

use crate::autopilot::{Autopilot, AutopilotConfig, AutopilotStats};
use crate::daemon::{self, Daemon, GeneratedConfig};
use crate::impair::{Impairment, LinkStats};
use crate::observe::Observed;
use crate::recording::{AttitudeSource, Recording};
use crate::runner::{self, RunOptions, ShellStats};
use crate::scenario::{Scenario, Window};
use crate::score::{self, PhaseScore, Score};
use anyhow::{Context, Result};
use mqnav::dataset::FlightPath;
use mqnav::eval::{RunContext, TrackPoint};
use mqnav::nav::aiding::gnss::GnssModel;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// Which daemon to talk to.
#[derive(Debug, Clone)]
pub enum Target {
    /// Start `bin` per replay with `config` (or a generated one using `model`).
    Spawn {
        bin: PathBuf,
        config: Option<PathBuf>,
        model: Option<PathBuf>,
    },
    /// A daemon already listening there (udpin).
    External(SocketAddr),
}

#[derive(Debug, Clone)]
pub struct FlightOptions {
    pub autopilot: AutopilotConfig,
    pub scenario: Scenario,
    pub run: RunOptions,
    pub gnss: GnssModel,
    pub draw: u32,
    pub target: Target,
    /// Folder for the daemon's configuration, logs and tlogs.
    pub work_dir: PathBuf,
    /// Record the harness's side of the link to a tlog (and ask the daemon for its own).
    pub tlogs: bool,
    /// Compute the offline S6 figure for comparison (when the outage is S6's; S7 with the S7
    /// sensors).
    pub offline: bool,
    /// The daemon's output rate, for the expected number of estimates.
    pub output_rate_hz: f64,
    /// Ask the generated configuration for ODOMETRY too.
    pub odometry: bool,
    /// Send a noise-free fix of this accuracy at t0 (the protocol's initial state).
    pub initial_fix_m: Option<f64>,
    /// The generated configuration's `output.max_horizontal_sigma_m` (None: its 50-m default).
    pub max_horizontal_sigma_m: Option<f64>,
    /// The generated configuration's `link.signing_key_file` (the harness signs with
    /// `run.signing`).
    pub daemon_signing_key: Option<PathBuf>,
    /// The generated configuration's `health.interval_s` (wall clock), s.
    pub health_interval_s: f64,
}

impl FlightOptions {
    /// Defaults for a spawned daemon: ArduPilot, S6, lockstep, draw 0, no tlogs, no offline.
    pub fn new(target: Target, work_dir: PathBuf) -> Self {
        Self {
            autopilot: AutopilotConfig::default(),
            scenario: Scenario::default(),
            run: RunOptions::default(),
            gnss: GnssModel::default(),
            draw: 0,
            target,
            work_dir,
            tlogs: false,
            offline: false,
            output_rate_hz: 30.0,
            odometry: false,
            initial_fix_m: None,
            max_horizontal_sigma_m: None,
            daemon_signing_key: None,
            health_interval_s: 10.0,
        }
    }
}

/// The daemon a replay talks to: started here (and stopped on drop) or already running.
pub struct Prepared {
    pub daemon: Option<Daemon>,
    pub addr: SocketAddr,
    pub config: Option<PathBuf>,
    pub daemon_tlog: Option<PathBuf>,
}

/// Start the daemon of `o.target` for a replay named `name` of a recording of `platform`
/// (IMU `imu`, the ATTITUDE it is sent from `attitude`), with the generated configuration unless
/// one is given.
pub fn prepare_daemon(
    o: &FlightOptions,
    name: &str,
    platform: mqnav::dataset::Platform,
    imu: u32,
    attitude: AttitudeSource,
) -> Result<Prepared> {
    std::fs::create_dir_all(&o.work_dir)
        .with_context(|| format!("creating {}", o.work_dir.display()))?;
    match &o.target {
        Target::External(a) => Ok(Prepared {
            daemon: None,
            addr: *a,
            config: None,
            daemon_tlog: None,
        }),
        Target::Spawn { bin, config, model } => {
            let cfg = match config {
                Some(c) => c.clone(),
                None => {
                    let f = o.work_dir.join(format!("{name}-mqnavd.yaml"));
                    let model = model
                        .clone()
                        .unwrap_or_else(|| daemon::default_model(platform));
                    daemon::write_config(
                        &f,
                        &GeneratedConfig {
                            imu_source: match o.autopilot.imu_message {
                                crate::autopilot::ImuMessage::RawImu => "RAW_IMU",
                                crate::autopilot::ImuMessage::ScaledImu => "SCALED_IMU",
                                crate::autopilot::ImuMessage::HighresImu => "HIGHRES_IMU",
                            },
                            model: model.exists().then_some(model),
                            model_imu: Some(imu),
                            ekf_source_switching: o.autopilot.kind
                                == crate::autopilot::AutopilotKind::ArduPilot,
                            odometry: o.odometry,
                            max_horizontal_sigma_m: o.max_horizontal_sigma_m,
                            signing_key_file: o.daemon_signing_key.clone(),
                            health_interval_s: o.health_interval_s,
                            gnss_receiver_delay_ms: o.scenario.gnss_lag_s * 1e3,
                            yaw_not_a_heading: attitude == AttitudeSource::LevelledGyroYaw,
                        },
                    )?;
                    f
                }
            };
            let dt = o
                .tlogs
                .then(|| o.work_dir.join(format!("{name}-mqnavd.tlog")));
            let log = o.work_dir.join(format!("{name}-mqnavd.log"));
            let d = Daemon::start(bin, &cfg, dt.as_deref(), &log)?;
            let a = d.addr();
            Ok(Prepared {
                daemon: Some(d),
                addr: a,
                config: Some(cfg),
                daemon_tlog: dt,
            })
        }
    }
}

/// The offline evaluation on the same path, IMU, draw and configuration.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Offline {
    /// The `mqnav eval` scenario: "S6", or "S7" with the S7 sensors.
    pub scenario: &'static str,
    /// Over the whole outage (t0 + 10 s to the end), as `mqnav eval` reports it.
    pub outage_rmse_m: f64,
    pub outage_hrmse_m: f64,
    pub outage_max_m: f64,
    pub samples: u64,
    /// Over the reference samples at which the daemon sent an estimate (within 1/60 s): the
    /// daemon withholds its output above its uncertainty bound, where the offline error is
    /// largest, so only these samples compare like with like.
    pub matched_rmse_m: f64,
    pub matched_samples: u64,
    /// Over the matched samples: the horizontal RMSE, the mean horizontal NEES and the mean
    /// horizontal variance σ_N² + σ_E² (m²) of the offline filter, beside the daemon's outage
    /// figures (`outage.hrmse_m`, `mean_h_nees`, `mean_h_var_m2`): whether the two differ by the
    /// error or by the covariance.
    pub matched_hrmse_m: f64,
    pub matched_mean_h_nees: Option<f64>,
    pub matched_mean_h_var_m2: Option<f64>,
    /// The mean horizontal NEES over the whole outage, as `mqnav eval` reports it.
    pub outage_mean_h_nees: Option<f64>,
    #[serde(skip)]
    pub matched: mqnav::eval::metrics::ErrorStats,
    #[serde(skip)]
    pub matched_var_sum: f64,
    #[serde(skip)]
    pub all: mqnav::eval::metrics::ErrorStats,
    #[serde(skip)]
    pub track: Vec<TrackPoint>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct FlightReport {
    pub dataset: String,
    pub path: String,
    pub imu: u32,
    pub draw: u32,
    pub t0: f64,
    pub duration_s: f64,
    pub attitude_source: AttitudeSource,
    #[serde(flatten)]
    pub score: Score,
    pub offline_s6: Option<Offline>,
    /// Daemon outage RMSE / offline S6 outage RMSE − 1, percent.
    pub outage_vs_offline_pct: Option<f64>,
    pub autopilot: AutopilotStats,
    pub daemon: Observed,
    pub link: LinkStats,
    pub shell: ShellStats,
    pub daemon_log: Option<PathBuf>,
    /// The fields of the daemon's final log line ("mqnavd stopped poses=… unsigned_rejected=…").
    pub daemon_final: std::collections::BTreeMap<String, String>,
    pub tlog: Option<PathBuf>,
    pub daemon_tlog: Option<PathBuf>,
    #[serde(skip)]
    pub recording: Arc<Recording>,
}

/// A file-name-safe name for a path and IMU.
pub fn slug(rec: &Recording) -> String {
    format!("{}-imu{}", rec.path.replace(['/', ' '], "_"), rec.imu)
}

/// Replay IMU `imu_index` of `path`.
pub fn replay_flight(
    path: &FlightPath,
    imu_index: usize,
    o: &FlightOptions,
    progress: runner::Progress<'_>,
) -> Result<FlightReport> {
    o.scenario.validate().map_err(anyhow::Error::msg)?;
    let mut rec = Recording::new(path, imu_index, &o.gnss, o.draw).map_err(anyhow::Error::msg)?;
    if let Some(s) = o.initial_fix_m {
        rec.add_initial_fix(s).map_err(anyhow::Error::msg)?;
    }
    let rec = Arc::new(rec);
    let name = slug(&rec);
    std::fs::create_dir_all(&o.work_dir)
        .with_context(|| format!("creating {}", o.work_dir.display()))?;
    let tlog = o
        .tlogs
        .then(|| o.work_dir.join(format!("{name}-sitl.tlog")));
    let Prepared {
        mut daemon,
        addr,
        config: config_used,
        daemon_tlog,
    } = prepare_daemon(o, &name, rec.platform, rec.imu, rec.attitude_source)?;
    let seed = format!(
        "mqnav-sitl/{}/{}/{}/{}/{}",
        rec.dataset, rec.path, rec.imu, rec.draw, o.scenario.seed
    );
    let link = Impairment::new(o.scenario.link, &o.scenario.link_drops, rec.t0, &seed);
    let mut ap = Autopilot::new(o.autopilot, &rec, &o.scenario);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let result = rt.block_on(runner::run(
        &mut ap,
        link,
        addr,
        o.run,
        tlog.clone(),
        progress,
    ));
    let result = result.map_err(|e| Daemon::explain(daemon.as_mut(), e))?;
    if let Some(d) = &mut daemon {
        d.stop();
    }
    let daemon_final = daemon
        .as_ref()
        .and_then(|d| daemon::log_fields(&d.log, "mqnavd stopped"))
        .unwrap_or_default();
    let estimates = result.observed.scored();
    let score = score::score(
        &rec,
        &o.scenario,
        ap.boots(),
        ap.stats().first_fix_t,
        &estimates,
        o.output_rate_hz,
    );
    let s6 = o.scenario.outages
        == [Window {
            start: mqnav::eval::OUTAGE_AFTER_S,
            dur: None,
        }];
    // The offline run with the same sensors: S6 (position-only GNSS), or S7 where the autopilot
    // streams PROTOCOL.md's barometer and receiver velocity.
    let s7 = o.scenario.barometer && o.scenario.receiver_velocity;
    let partial_s7 = o.scenario.barometer != o.scenario.receiver_velocity;
    let offline = if o.offline && s6 && !partial_s7 {
        let scenario = if s7 {
            mqnav::eval::Scenario::FieldOutage
        } else {
            mqnav::eval::Scenario::Outage
        };
        let mut f = offline_s6(
            scenario,
            path,
            imu_index,
            o.draw,
            config_used.as_deref(),
            &o.target,
            rec.t0 - o.autopilot.boot_offset_s,
        )?;
        match_offline(&mut f, &score, rec.t0 + mqnav::eval::OUTAGE_AFTER_S);
        Some(f)
    } else {
        None
    };
    let outage_vs_offline_pct = offline.as_ref().and_then(|f| {
        (f.matched_rmse_m > 0.0 && score.outage.samples > 0)
            .then(|| 100.0 * (score.outage.rmse_m / f.matched_rmse_m - 1.0))
    });
    Ok(FlightReport {
        dataset: rec.dataset.clone(),
        path: rec.path.clone(),
        imu: rec.imu,
        draw: rec.draw,
        t0: rec.t0,
        duration_s: rec.t_end - rec.t0,
        attitude_source: rec.attitude_source,
        score,
        offline_s6: offline,
        outage_vs_offline_pct,
        autopilot: ap.stats().clone(),
        daemon: result.observed,
        link: result.link,
        shell: result.shell,
        daemon_log: daemon.as_ref().map(|d| d.log.clone()),
        daemon_final,
        tlog,
        daemon_tlog,
        recording: rec.clone(),
    })
}

/// The offline errors at the reference samples (from `from`) where the daemon sent an outage
/// estimate within 1/60 s.
fn match_offline(f: &mut Offline, score: &Score, from: f64) {
    let outage_t: Vec<f64> = score
        .points
        .iter()
        .filter(|p| p.phase == score::Phase::Outage)
        .map(|p| p.t)
        .collect();
    for q in f.track.iter().filter(|q| q.t >= from - 1e-9) {
        let i = outage_t.partition_point(|&t| t < q.t);
        let near = [i.wrapping_sub(1), i]
            .iter()
            .filter_map(|&k| outage_t.get(k))
            .any(|&t| (t - q.t).abs() <= 1.0 / 60.0);
        if near {
            let e = q.estimate - q.reference;
            match &q.cov_h {
                Some(c) => {
                    f.matched.add_with_covariance(&e, c);
                    if mqnav::eval::metrics::horizontal_nees(&e, c).is_some() {
                        f.matched_var_sum += c.trace();
                    }
                }
                None => f.matched.add(&e),
            }
        }
    }
    f.matched_rmse_m = f.matched.rmse();
    f.matched_samples = f.matched.n;
    f.matched_hrmse_m = f.matched.hrmse();
    f.matched_mean_h_nees = f.matched.mean_nees();
    f.matched_mean_h_var_m2 =
        (f.matched.nees_n > 0).then(|| f.matched_var_sum / f.matched.nees_n as f64);
}

/// `mqnav eval`'s S6 ("ours") or S7 (INS + network, with the constraints the configuration has)
/// on the same path, IMU and draw, with the estimator, navigator and model of the daemon's
/// configuration (its documented defaults when it has none). `boot_t`: the dataset time at which
/// the autopilot's clock reads 0.
fn offline_s6(
    scenario: mqnav::eval::Scenario,
    path: &FlightPath,
    imu_index: usize,
    draw: u32,
    config: Option<&std::path::Path>,
    target: &Target,
    boot_t: f64,
) -> Result<Offline> {
    let cfg = match config {
        Some(c) => mqnav::mavlink::config::load_daemon(c).map_err(|e| anyhow::anyhow!("{e}"))?,
        None => mqnav::mavlink::config::DaemonConfig::default(),
    };
    let model_path = cfg.model.path.clone().or_else(|| match target {
        Target::External(_) => Some(daemon::default_model(path.platform)),
        Target::Spawn { .. } => None,
    });
    let model = match model_path {
        Some(p) => Some(Arc::new(mqnav::mqn::model::Model::load(&p).map_err(
            |e| anyhow::anyhow!("loading the model {}: {e}", p.display()),
        )?)),
        None => None,
    };
    // The navigator starts its 1-s network windows on whole seconds (plus `window_phase_s`) of its
    // own clock: the autopilot's in the daemon, the dataset's offline. Offline they start where the
    // daemon's do, else each replay compares another set of windows (on the held-out session the
    // daemon's outage variance moved 0.85-1.29x the offline one's with the boot offset's fraction
    // alone, Horizontal/path_17).
    let mut navigator = cfg.navigator;
    navigator.window_phase_s = (boot_t + navigator.window_phase_s).rem_euclid(1.0);
    let ctx = RunContext {
        estimator: cfg.estimator,
        navigator,
        model,
    };
    let imu = &path.imus[imu_index];
    // S7's InsNetwork keeps the configuration's constraints (InsNetworkConstraints would switch
    // them on whatever the daemon has).
    let variant = match scenario {
        mqnav::eval::Scenario::FieldOutage => mqnav::eval::Variant::InsNetwork,
        _ => mqnav::eval::Variant::Ours,
    };
    let out = mqnav::eval::run(scenario, variant, path, imu, draw, &ctx, true)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(Offline {
        scenario: scenario.id(),
        outage_rmse_m: out.errors.rmse(),
        outage_hrmse_m: out.errors.hrmse(),
        outage_max_m: out.errors.max,
        samples: out.errors.n,
        matched_rmse_m: 0.0,
        matched_samples: 0,
        matched_hrmse_m: 0.0,
        matched_mean_h_nees: None,
        matched_mean_h_var_m2: None,
        outage_mean_h_nees: out.errors.mean_nees(),
        matched: Default::default(),
        matched_var_sum: 0.0,
        all: out.errors,
        track: out.track,
    })
}

/// Pooled figures over several replays (RMS over all samples, PROTOCOL.md's pooling).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Pooled {
    pub flights: usize,
    pub aided: PhaseScore,
    pub outage: PhaseScore,
    pub spoofed: PhaseScore,
    pub produced: u64,
    pub expected: u64,
    pub longest_gap_s: f64,
    pub safety: score::Safety,
    /// Offline S6 over the samples where the daemon had output (see [`Offline`]), and the whole.
    pub offline_outage_rmse_m: Option<f64>,
    pub offline_outage_rmse_all_m: Option<f64>,
    pub outage_vs_offline_pct: Option<f64>,
    /// The offline filter over the matched samples (see [`Offline`]): horizontal RMSE, mean
    /// horizontal NEES and variance; and its mean NEES over the whole outage.
    pub offline_matched_hrmse_m: Option<f64>,
    pub offline_matched_mean_h_nees: Option<f64>,
    pub offline_matched_mean_h_var_m2: Option<f64>,
    pub offline_outage_mean_h_nees_all: Option<f64>,
    /// The outage curve over every replay's outages.
    pub curve: score::CurveSummary,
}

pub fn pool(reports: &[FlightReport]) -> Pooled {
    let mut p = Pooled {
        flights: reports.len(),
        ..Default::default()
    };
    let mut off = mqnav::eval::metrics::ErrorStats::default();
    let mut off_all = mqnav::eval::metrics::ErrorStats::default();
    let mut off_var_sum = 0.0;
    let mut all_offline = !reports.is_empty();
    for r in reports {
        p.aided.merge(&r.score.aided);
        p.outage.merge(&r.score.outage);
        p.spoofed.merge(&r.score.spoofed);
        p.produced += r.score.coverage.produced;
        p.expected += r.score.coverage.expected;
        p.longest_gap_s = p.longest_gap_s.max(r.score.coverage.longest_gap_s);
        p.safety.merge(&r.score.safety);
        match &r.offline_s6 {
            Some(o) => {
                off.merge(&o.matched);
                off_all.merge(&o.all);
                off_var_sum += o.matched_var_sum;
            }
            None => all_offline = false,
        }
    }
    p.curve = score::summarise_curves(reports.iter().flat_map(|r| &r.score.curves));
    if all_offline && off.n > 0 {
        p.offline_outage_rmse_m = Some(off.rmse());
        p.offline_outage_rmse_all_m = Some(off_all.rmse());
        p.offline_matched_hrmse_m = Some(off.hrmse());
        p.offline_matched_mean_h_nees = off.mean_nees();
        p.offline_matched_mean_h_var_m2 = (off.nees_n > 0).then(|| off_var_sum / off.nees_n as f64);
        p.offline_outage_mean_h_nees_all = off_all.mean_nees();
        if p.outage.samples > 0 {
            p.outage_vs_offline_pct = Some(100.0 * (p.outage.rmse_m / off.rmse() - 1.0));
        }
    }
    p
}
