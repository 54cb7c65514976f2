//! `mqnav`: offline tools around the navigation core.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mqnav::config;
use mqnav::dataset::{self, FlightPath, Selection};
use mqnav::eval::plan::{self, Models};
use mqnav::eval::report::{self, Aggregator, Case, PathMeta, Report, RunRecord};
use mqnav::eval::{self, plot, RunContext, Scenario, Variant};
use mqnav::nav::config::EstimatorConfig;
use mqnav::nav::navigator::NavigatorConfig;
use rayon::prelude::*;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "mqnav",
    version,
    about = "Inertial navigation for drones and robots that lose GNSS: offline tools"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Evaluate PROTOCOL.md scenarios on recorded flights and print/write the figures.
    ///
    /// Runs S1 (INS/GNSS with simulated 1-Hz GNSS, 20 seeded noise draws), S2 (pure INS), S3
    /// (network dead reckoning), S4 (INS + network updates), S5 (GNSS + network updates), S6
    /// (GNSS for 10 s, then an outage the navigator handles) and S7 (the product's outage: as S6
    /// with a receiver that also reports velocity and a barometer throughout, for the INS alone
    /// and the INS + network) on every path and IMU found under each --data folder (quadrotor CSV
    /// or RC-car .npy layout). Prints per-path, per-IMU and pooled RMSE / horizontal RMSE / max
    /// error / mean horizontal NEES, the outage figures of S6 and S7 (horizontal error 5, 10, 20
    /// and 30 s after the loss, time to 10 m, share under 10 m), the network's distance error on
    /// the test windows and the paper's tables beside ours, and writes a JSON report, SVG
    /// trajectory plots and the outage curve (error against time since the loss, median and
    /// 10–90 % band per configuration).
    ///
    /// Example: mqnav eval --data ../shared/data/ansfl-quadrotor --scenario S1 --json out/eval.json
    Eval(EvalArgs),
    /// Export labelled 1-s IMU windows (PROTOCOL.md) for training the networks in Python.
    ///
    /// Writes, into --out: inputs.npy (float32 [N, 6, 120]: f_x f_y f_z [m/s²] w_x w_y w_z [rad/s],
    /// FRD, on the reference clock), labels.npy (float64 [N, 5]: d, dh, dx_h, dy_h, dz_h in metres;
    /// the last three in the heading frame at the window start) and windows.jsonl (one JSON object
    /// per row: dataset, path, session, trajectory, imu, start, t_a, t_b, psi_a, label, frame,
    /// time_scale). `frame` is what the last three are in: `heading` (the reference's or the
    /// smoother's heading at the window start) or `chord` (a reference without attitude: the
    /// course over the window, lateral 0); the training export copies it into the model's
    /// `output.label_frame`.
    Windows(WindowsArgs),
    /// Fit the out-of-distribution statistics of a model's input (the OOD gate's, issue 12 item
    /// 5) and write them beside the model.
    ///
    /// Takes the windows of the model's training sessions (its metadata's
    /// `training.train_sessions`; every other path selected is skipped, so a validation or test
    /// session never enters) every --stride samples, their per-channel mean and log standard
    /// deviation under the model's normalisation, and writes their mean and covariance
    /// (`mqnav-ood/1`) to `<model>.ood.json`, keyed by the model's sha256. A fitted model
    /// (`python -m mqnav_training.fit`, which runs this) takes the windows it was fitted on:
    /// `--windows DIR` (from `mqnav windows`, tlogs included) and its `training.flights`.
    ///
    /// Example: mqnav ood-stats --data ../shared/data/ansfl-quadrotor --paths Horizontal --model models/quadrotor-compact.onnx
    /// or: mqnav ood-stats --windows out/windows/mine-s60 --model models/mine-compact.onnx
    OodStats(OodStatsArgs),
}

#[derive(clap::Args)]
struct OodStatsArgs {
    /// Dataset folder(s) in a published layout.
    #[arg(long, value_delimiter = ',', required_unless_present = "windows")]
    data: Vec<PathBuf>,
    /// Instead of datasets: folders written by `mqnav windows` (a fitted model's fitting
    /// windows, a vehicle's tlog windows). Only the windows of the flights the model was fitted
    /// on (its metadata's `training.flights`; without them, of its training sessions) are used.
    #[arg(long, value_delimiter = ',', conflicts_with_all = ["data", "stride"])]
    windows: Vec<PathBuf>,
    /// Paths to consider (the model's training set, e.g. Horizontal); only those of its
    /// training sessions are used. With --windows: a path or its set (`Horizontal`).
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
    /// The model (.onnx with its .json metadata beside it).
    #[arg(long)]
    model: PathBuf,
    /// Samples between window starts (the training windows' stride; --windows: as exported).
    #[arg(long)]
    stride: Option<usize>,
    /// Output file (default: beside the model, `<model>.ood.json`).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(clap::Args)]
struct WindowsArgs {
    /// Dataset folder(s) in a published layout.
    #[arg(long, value_delimiter = ',', required_unless_present = "tlog")]
    data: Vec<PathBuf>,
    /// The daemon's tlogs instead of datasets: windows labelled by the smoother (no reference).
    #[arg(long, value_delimiter = ',', conflicts_with = "data")]
    tlog: Vec<PathBuf>,
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
    #[arg(long, value_delimiter = ',')]
    imus: Vec<u32>,
    /// Samples between window starts (PROTOCOL.md: 60 for training, 120 for test).
    #[arg(long, default_value_t = mqnav::mqn::window::TRAIN_STRIDE)]
    stride: usize,
    /// Label source: `reference` (the dataset's ground truth) or `smoothed` (PROTOCOL.md
    /// "Without ground truth": the S7 receiver and barometer over the whole path, the GNSS-aided
    /// solution smoothed forward and backward; the reference only scores it).
    #[arg(long, default_value = "reference")]
    labels: LabelSource,
    /// GNSS noise draw of the simulated receiver (smoothed labels).
    #[arg(long, default_value_t = 0)]
    draw: u32,
    /// Estimator configuration (YAML) the smoothed labels start from.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Speed augmentation in time: for each factor a, every window also as if the recording had
    /// been flown a times faster along the same path (`mqnav::dataset::windows::scaled_windows`:
    /// rates × a, kinematic specific force × a² about the reference attitude's gravity, label over
    /// a seconds). 1 is the recording itself. Needs the reference's attitude (quadrotor) and
    /// reference labels. windows.jsonl records each row's `time_scale` and `space_scale`.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0])]
    time_scale: Vec<f64>,
    /// Speed augmentation in space: for each factor b, the path b times larger in the same time
    /// (kinematic specific force and label × b, rates unchanged). Every pair of --time-scale and
    /// --space-scale factors is written.
    #[arg(long, value_delimiter = ',', default_values_t = [1.0])]
    space_scale: Vec<f64>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Clone, Copy, PartialEq, clap::ValueEnum)]
enum LabelSource {
    Reference,
    Smoothed,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Dataset folder(s) in a published layout; repeat or comma-separate for several.
    #[arg(long, value_delimiter = ',', required = true)]
    data: Vec<PathBuf>,
    /// Paths to run: full names (Horizontal/path_1), bare names (path_1), sets (StraightLine) or
    /// RC-car missions (h). Default: all.
    #[arg(long, value_delimiter = ',')]
    paths: Vec<String>,
    /// IMU numbers to run. Default: all.
    #[arg(long, value_delimiter = ',')]
    imus: Vec<u32>,
    /// Scenarios by id or name: S1/ins-gnss, S2/ins, S3/mqn-dr, S4/mqn-ekf, S5/mqn-ins-gnss,
    /// S6/outage, S7/field-outage (PROTOCOL.md). S3–S6 run both the paper's method and ours; S7
    /// the INS alone and the INS + network (ours), each with the S7 receiver velocity and
    /// barometer. Default: all.
    #[arg(long, value_delimiter = ',')]
    scenario: Vec<String>,
    /// GNSS noise draws for GNSS-aided scenarios (PROTOCOL.md: 20).
    #[arg(long, default_value_t = 20)]
    draws: u32,
    /// Network model(s) (.onnx with its .json metadata beside it). The first drives the network
    /// scenarios; every one gets a distance-regression row. Default: the shipped model of each
    /// dataset's platform (models/quadrotor-compact.onnx, models/rccar-compact.onnx; installed:
    /// /usr/share/mqnav/models).
    #[arg(long, value_delimiter = ',')]
    model: Vec<PathBuf>,
    /// Estimator configuration (YAML); defaults are the documented ones (config/estimator.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Navigator configuration (YAML: the keys of the daemon file's `navigator` section, e.g.
    /// `require_periodic: false`); defaults are the documented ones (config/default.yaml). The
    /// scenarios still set what they define (network use, update model).
    #[arg(long)]
    navigator: Option<PathBuf>,
    /// Write the JSON report here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Folder for the SVG plots ("none" to skip): DATASET-tracks.svg and, with S6 or S7,
    /// DATASET-outage.svg.
    #[arg(long, default_value = "out")]
    plots: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match Cli::parse().cmd {
        Cmd::Eval(a) => run_eval(a),
        Cmd::Windows(a) => run_windows(a),
        Cmd::OodStats(a) => run_ood_stats(a),
    }
}

fn run_ood_stats(a: OodStatsArgs) -> Result<()> {
    use mqnav::mqn::model::{ood_path, Model};
    use mqnav::mqn::ood::{self, OodFile, OodStats};
    let model = Model::load(&a.model)?;
    let list = |key: &str| -> Vec<String> {
        model.metadata_json["training"][key]
            .as_array()
            .map(|v| {
                v.iter()
                    .filter_map(|s| s.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default()
    };
    let sessions = list("train_sessions");
    let (feats, source, used, skipped) = if a.windows.is_empty() {
        ood_features_of_datasets(&a, &model, &sessions)?
    } else {
        let fitted = (list("flights"), list("sessions"));
        ood_features_of_windows(&a, &model, &fitted, &sessions)?
    };
    let (mean, covariance) = OodStats::fit(&feats)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("the model's training windows ({source})"))?;
    let file = OodFile {
        format: ood::FORMAT.into(),
        model: model.meta.name.clone(),
        model_sha256: model.meta.sha256.clone(),
        source,
        windows: feats.len(),
        features: ood::feature_names(),
        mean,
        covariance,
    };
    // The file must load as the model will load it.
    OodStats::from_file(&file).map_err(anyhow::Error::msg)?;
    let out = a.out.unwrap_or_else(|| ood_path(&a.model));
    let text = serde_json::to_string_pretty(&file)? + "\n";
    std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{} windows of {used} paths ({skipped} skipped: not a training {} of the model) -> {}",
        feats.len(),
        if a.windows.is_empty() {
            "session"
        } else {
            "flight"
        },
        out.display()
    );
    Ok(())
}

/// Statistics, description, paths used and skipped.
type OodFeatures = (Vec<[f64; mqnav::mqn::ood::FEATURES]>, String, usize, usize);

/// `mqnav ood-stats --data`: every window (every --stride samples) of the selected paths of the
/// model's training sessions.
fn ood_features_of_datasets(
    a: &OodStatsArgs,
    model: &mqnav::mqn::model::Model,
    sessions: &[String],
) -> Result<OodFeatures> {
    use mqnav::dataset::windows::windows;
    let stride = a.stride.unwrap_or(mqnav::mqn::window::TRAIN_STRIDE);
    if stride == 0 {
        bail!("--stride must be at least 1");
    }
    if sessions.is_empty() {
        bail!(
            "{}: the metadata names no training.train_sessions, so the training windows are unknown",
            a.model.display()
        );
    }
    let paths = load_all(&a.data, &a.paths, &[])?;
    let (used, skipped): (Vec<&FlightPath>, Vec<&FlightPath>) = paths
        .iter()
        .partition(|p| p.session.as_ref().is_some_and(|s| sessions.contains(s)));
    let mut feats = Vec::new();
    for p in &used {
        for (ii, imu) in p.imus.iter().enumerate() {
            let norm = model.normaliser(Some(imu.id));
            feats.extend(
                windows(p, ii, stride)
                    .iter()
                    .map(|w| mqnav::mqn::ood::features(&w.input, norm)),
            );
        }
    }
    let datasets: std::collections::BTreeSet<&str> =
        used.iter().map(|p| p.dataset.as_str()).collect();
    let source = format!(
        "{}: sessions {} ({} paths, all IMUs), stride {stride}",
        datasets.into_iter().collect::<Vec<_>>().join(", "),
        sessions.join(", "),
        used.len(),
    );
    Ok((feats, source, used.len(), skipped.len()))
}

/// `mqnav ood-stats --windows`: the exported windows of the flights the model was fitted on
/// (`fitted`: its `training.flights`, `dataset/path`, and `training.sessions`, the sessions of
/// those windows, where listed; where no flight is listed, the windows of its training sessions).
fn ood_features_of_windows(
    a: &OodStatsArgs,
    model: &mqnav::mqn::model::Model,
    fitted: &(Vec<String>, Vec<String>),
    sessions: &[String],
) -> Result<OodFeatures> {
    let (flights, fit_sessions) = fitted;
    use mqnav::dataset::exported;
    use std::collections::BTreeSet;
    if flights.is_empty() && sessions.is_empty() {
        bail!(
            "{}: the metadata names neither training.flights nor training.train_sessions, so the \
             training windows are unknown",
            a.model.display()
        );
    }
    let in_paths = |path: &str| {
        a.paths.is_empty()
            || a.paths
                .iter()
                .any(|p| path == p || path.starts_with(&format!("{}/", p.trim_end_matches('/'))))
    };
    let (mut feats, mut used, mut skipped) = (Vec::new(), BTreeSet::new(), BTreeSet::new());
    for dir in &a.windows {
        for w in exported::read_dir(dir)? {
            let flight = w.flight();
            let fitted = if flights.is_empty() {
                w.session.as_ref().is_some_and(|s| sessions.contains(s))
            } else {
                // A path name may recur in another session; a window without one cannot tell.
                flights.contains(&flight)
                    && (fit_sessions.is_empty()
                        || w.session.as_ref().is_none_or(|s| fit_sessions.contains(s)))
            };
            if fitted && in_paths(&w.path) {
                feats.push(mqnav::mqn::ood::features(
                    &w.input,
                    model.normaliser(Some(w.imu)),
                ));
                used.insert(flight);
            } else {
                skipped.insert(flight);
            }
        }
    }
    let dirs: Vec<String> = a.windows.iter().map(|d| d.display().to_string()).collect();
    if feats.is_empty() {
        bail!(
            "no window of the model's {} in {}",
            if flights.is_empty() {
                format!("training sessions ({})", sessions.join(", "))
            } else {
                format!("fitting flights ({})", flights.join(", "))
            },
            dirs.join(", ")
        );
    }
    let source = format!(
        "windows {}: flights {} (all IMUs)",
        dirs.join(", "),
        used.iter().cloned().collect::<Vec<_>>().join(", ")
    );
    Ok((feats, source, used.len(), skipped.len()))
}

/// Load the selected paths and IMUs of every dataset folder.
fn load_all(data: &[PathBuf], paths: &[String], imus: &[u32]) -> Result<Vec<FlightPath>> {
    let sel = Selection {
        paths: paths.to_vec(),
        imus: imus.to_vec(),
    };
    let mut paths: Vec<FlightPath> = Vec::new();
    for d in data {
        let loaded =
            dataset::load_dir(d, &sel).with_context(|| format!("loading {}", d.display()))?;
        paths.extend(loaded);
    }
    if paths.is_empty() {
        bail!("no paths selected");
    }
    Ok(paths)
}

/// Write a C-ordered .npy array.
fn write_npy<T: npyz::AutoSerialize + Copy>(
    file: &std::path::Path,
    shape: &[u64],
    data: &[T],
) -> Result<()> {
    use npyz::WriterBuilder;
    let go = || -> std::io::Result<()> {
        let f = std::io::BufWriter::new(std::fs::File::create(file)?);
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(f)
            .begin_nd()?;
        w.extend(data.iter().copied())?;
        w.finish()
    };
    go().with_context(|| format!("writing {} {shape:?}", file.display()))
}

fn run_windows(a: WindowsArgs) -> Result<()> {
    use mqnav::dataset::windows::{reference_frame, scaled_windows, Scaling, Window};
    use mqnav::eval::labels::{self, LabelErrors};
    use mqnav::mqn::model::LabelFrame;
    use mqnav::mqn::window::WINDOW;
    use std::collections::BTreeMap;
    use std::io::Write as _;
    if a.stride == 0 {
        bail!("--stride must be at least 1");
    }
    let scaled = a.time_scale != [1.0] || a.space_scale != [1.0];
    if scaled && (a.labels != LabelSource::Reference || !a.tlog.is_empty()) {
        bail!(
            "--time-scale/--space-scale need the reference's attitude and labels (--data with \
             --labels reference)"
        );
    }
    if a.time_scale.is_empty() || a.space_scale.is_empty() {
        bail!("--time-scale, --space-scale: give at least one factor (1 is the recording itself)");
    }
    let range = mqnav::dataset::windows::SCALE_RANGE;
    if let Some(k) = a
        .time_scale
        .iter()
        .chain(&a.space_scale)
        .find(|k| !range.contains(k))
    {
        bail!(
            "--time-scale, --space-scale: {k} is not in [{}, {}]",
            range.start(),
            range.end()
        );
    }
    if !a.tlog.is_empty() {
        return run_windows_tlog(&a);
    }
    let paths = load_all(&a.data, &a.paths, &a.imus)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let jobs: Vec<(usize, usize)> = paths
        .iter()
        .enumerate()
        .flat_map(|(pi, p)| (0..p.imus.len()).map(move |ii| (pi, ii)))
        .collect();
    // Per (path, IMU): the windows, and for smoothed labels what the smoother did.
    type Job = (Vec<Window>, Option<labels::PathLabels>);
    let done: Vec<Result<Job>> = match a.labels {
        LabelSource::Reference => jobs
            .iter()
            .map(|&(pi, ii)| {
                let mut ws = Vec::new();
                for &time in &a.time_scale {
                    for &space in &a.space_scale {
                        let s = Scaling { time, space };
                        ws.extend(scaled_windows(&paths[pi], ii, a.stride, s)?);
                    }
                }
                Ok((ws, None))
            })
            .collect(),
        LabelSource::Smoothed => {
            let base = match &a.config {
                Some(p) => config::load::<EstimatorConfig>(p)?,
                None => EstimatorConfig::default(),
            };
            let est = labels::label_estimator(&base);
            let nav = NavigatorConfig::default();
            jobs.par_iter()
                .map(|&(pi, ii)| {
                    let mut l =
                        labels::smoothed_windows(&paths[pi], ii, a.stride, &est, &nav, a.draw)?;
                    Ok((std::mem::take(&mut l.windows), Some(l)))
                })
                .collect()
        }
    };
    let source = match a.labels {
        LabelSource::Reference => "reference",
        LabelSource::Smoothed => "smoothed",
    };
    let mut inputs: Vec<f32> = Vec::new();
    let mut labels_out: Vec<f64> = Vec::new();
    let meta_file = a.out.join("windows.jsonl");
    let mut meta = std::io::BufWriter::new(
        std::fs::File::create(&meta_file)
            .with_context(|| format!("creating {}", meta_file.display()))?,
    );
    let mut n = 0u64;
    let mut per_dataset: BTreeMap<String, (LabelErrors, BTreeMap<String, u64>)> = BTreeMap::new();
    let mut per_path = Vec::new();
    for (&(pi, ii), job) in jobs.iter().zip(done) {
        let (p, imu) = (&paths[pi], &paths[pi].imus[ii]);
        let (ws, smoothed) = match job {
            Ok(j) => j,
            Err(e) => {
                eprintln!("skipped {} IMU {}: {e:#}", p.name, imu.id);
                continue;
            }
        };
        for w in &ws {
            for ch in &w.input {
                inputs.extend_from_slice(ch);
            }
            labels_out.extend_from_slice(&[w.d, w.dh, w.disp_h.x, w.disp_h.y, w.disp_h.z]);
            // The smoother's labels are in its own heading; the reference's in its heading
            // where it has one, else in the chord.
            let frame = match a.labels {
                LabelSource::Reference => reference_frame(p, w.t_a),
                LabelSource::Smoothed => LabelFrame::Heading,
            };
            let row = serde_json::json!({
                "dataset": p.dataset, "platform": p.platform, "path": p.name, "session": p.session,
                "trajectory": p.trajectory, "imu": imu.id, "start": w.start, "t_a": w.t_a, "t_b": w.t_b,
                "psi_a": w.psi_a, "label": source, "frame": frame.name(),
                "time_scale": w.scaling.time, "space_scale": w.scaling.space,
            });
            writeln!(meta, "{row}")?;
            n += 1;
        }
        if let Some(l) = smoothed {
            let e = per_dataset.entry(p.dataset.clone()).or_default();
            e.0.add(&l.errors);
            for (r, c) in &l.refused {
                *e.1.entry(r.describe().to_string()).or_default() += c;
            }
            per_path.push(serde_json::json!({
                "dataset": p.dataset, "path": p.name, "imu": imu.id, "windows": ws.len(),
                "label_disp_rms_m": l.errors.disp_rms(), "label_d_rms_m": l.errors.d_rms(),
                "imu_shift_samples": l.alignment.imu_shift,
                "lever_arm_down_m": l.alignment.lever_arm.z,
                "refused": l.refused, "splits": l.splits.iter().map(|s| serde_json::json!({"t": s.t, "reason": s.reason})).collect::<Vec<_>>(),
            }));
        }
    }
    meta.flush()?;
    write_npy(&a.out.join("inputs.npy"), &[n, 6, WINDOW as u64], &inputs)?;
    write_npy(&a.out.join("labels.npy"), &[n, 5], &labels_out)?;
    println!(
        "{n} windows (stride {}, labels: {source}{}) from {} paths written to {}",
        a.stride,
        if scaled {
            format!(
                ", time scales {:?} x space scales {:?}",
                a.time_scale, a.space_scale
            )
        } else {
            String::new()
        },
        paths.len(),
        a.out.display()
    );
    if a.labels == LabelSource::Smoothed {
        let mut summary = Vec::new();
        for (ds, (e, refused)) in &per_dataset {
            println!(
                "{ds}: smoothed labels vs reference over {} windows: horizontal displacement RMS \
                 {:.3} m (forward filter alone {:.3} m), distance d {:.3} m, height change {:.3} m, \
                 heading-frame vector {:.3} m; the smoother claims {:.3} m (NEES per axis {:.2})",
                e.windows,
                e.disp_rms(),
                e.disp_filtered_rms(),
                e.d_rms(),
                e.dh_rms(),
                e.heading_frame_rms(),
                e.disp_claimed_rms(),
                e.disp_nees_per_dof()
            );
            let total: u64 = refused.values().sum();
            if total > 0 {
                let why: Vec<String> = refused.iter().map(|(r, c)| format!("{c} {r}")).collect();
                println!("  {total} windows dropped: {}", why.join(", "));
            }
            summary.push(serde_json::json!({
                "dataset": ds, "windows": e.windows, "disp_rms_m": e.disp_rms(),
                "disp_filtered_rms_m": e.disp_filtered_rms(), "d_rms_m": e.d_rms(),
                "dh_rms_m": e.dh_rms(), "heading_frame_rms_m": e.heading_frame_rms(),
                "disp_claimed_rms_m": e.disp_claimed_rms(), "disp_nees_per_dof": e.disp_nees_per_dof(),
                "dropped": refused,
            }));
        }
        let file = a.out.join("labels-report.json");
        let rep = serde_json::json!({
            "tool": "mqnav windows --labels smoothed", "draw": a.draw, "stride": a.stride,
            "vibration_factor": labels::LABEL_VIBRATION_FACTOR, "datasets": summary, "paths": per_path,
        });
        std::fs::write(&file, serde_json::to_string_pretty(&rep)?)
            .with_context(|| format!("writing {}", file.display()))?;
        println!("Label report: {}", file.display());
    }
    Ok(())
}

/// `mqnav windows --tlog FILE…`: smoothed windows of the daemon's own recordings.
fn run_windows_tlog(a: &WindowsArgs) -> Result<()> {
    use mqnav::dataset::windows::label_windows;
    use mqnav::mavlink::flight_log;
    use mqnav::mqn::model::LabelFrame;
    use mqnav::mqn::window::{RATE_HZ, WINDOW};
    use std::io::Write as _;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let base = match &a.config {
        Some(p) => config::load::<EstimatorConfig>(p)?,
        None => EstimatorConfig::default(),
    };
    let nav = NavigatorConfig::default();
    let (mut inputs, mut labels_out) = (Vec::<f32>::new(), Vec::<f64>::new());
    let meta_file = a.out.join("windows.jsonl");
    let mut meta = std::io::BufWriter::new(
        std::fs::File::create(&meta_file)
            .with_context(|| format!("creating {}", meta_file.display()))?,
    );
    let mut n = 0u64;
    for file in &a.tlog {
        let log = flight_log::read_tlog_file(file)
            .with_context(|| format!("reading {}", file.display()))?;
        let mut w = flight_log::smooth_log(&log, a.stride, RATE_HZ, &base, &nav);
        let name = file.display().to_string();
        let mut count = 0u64;
        for sp in &w.parts {
            let mut refused = std::collections::BTreeMap::new();
            let samples = &log.parts[sp.part].samples;
            let part = sp.part;
            for win in label_windows(samples, a.stride, sp.smoothed.labeller(&mut refused)) {
                for ch in &win.input {
                    inputs.extend_from_slice(ch);
                }
                labels_out.extend_from_slice(&[
                    win.d,
                    win.dh,
                    win.disp_h.x,
                    win.disp_h.y,
                    win.disp_h.z,
                ]);
                let row = serde_json::json!({
                    "dataset": "tlog", "path": format!("{name}#{part}"), "session": name, "imu": 0,
                    "start": win.start, "t_a": win.t_a, "t_b": win.t_b, "psi_a": win.psi_a, "label": "smoothed",
                    "frame": LabelFrame::Heading.name(),
                });
                writeln!(meta, "{row}")?;
                count += 1;
            }
            for (r, c) in refused {
                *w.dropped.entry(r.describe().to_string()).or_default() += c;
            }
        }
        n += count;
        println!("{name}: {count} windows from {} part(s)", log.parts.len());
        let dropped: u64 = w.dropped.values().sum();
        if dropped > 0 {
            let why: Vec<String> = w.dropped.iter().map(|(r, c)| format!("{c} {r}")).collect();
            println!("  {dropped} windows dropped: {}", why.join(", "));
        }
        for note in &w.notes {
            println!("  note: {note}");
        }
    }
    meta.flush()?;
    write_npy(&a.out.join("inputs.npy"), &[n, 6, WINDOW as u64], &inputs)?;
    write_npy(&a.out.join("labels.npy"), &[n, 5], &labels_out)?;
    println!(
        "{n} windows (stride {}, labels: smoothed) written to {}",
        a.stride,
        a.out.display()
    );
    Ok(())
}

fn run_eval(a: EvalArgs) -> Result<()> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .ok();
    }
    let estimator = match &a.config {
        Some(p) => config::load::<EstimatorConfig>(p)?,
        None => EstimatorConfig::default(),
    };
    let scenarios: Vec<Scenario> = if a.scenario.is_empty() {
        Scenario::ALL.to_vec()
    } else {
        a.scenario
            .iter()
            .map(|s| Scenario::parse(s).with_context(|| format!("unknown scenario {s:?} (known: S1/ins-gnss, S2/ins, S3/mqn-dr, S4/mqn-ekf, S5/mqn-ins-gnss, S6/outage, S7/field-outage)")))
            .collect::<Result<_>>()?
    };
    if a.draws == 0 {
        bail!("--draws must be at least 1");
    }
    let paths = load_all(&a.data, &a.paths, &a.imus)?;
    let needs_net = scenarios.iter().any(|s| s.uses_network());
    let models = Models::choose(&a.model, &paths, needs_net)?;
    let navigator = match &a.navigator {
        Some(p) => config::load::<NavigatorConfig>(p)?,
        None => NavigatorConfig::default(),
    };
    println!(
        "Loaded {} paths. IMU-vs-reference lag L found (reference time = IMU time − L):",
        paths.len()
    );
    for p in &paths {
        let per: Vec<String> = p
            .imus
            .iter()
            .map(|i| format!("IMU{} {:+.2}", i.id, i.lag_s))
            .collect();
        println!(
            "  {:<22} {:<22} L = {:+.2} s   ({})",
            p.dataset,
            p.name,
            p.lag_s,
            per.join(", ")
        );
    }
    for m in models.driving() {
        let meta = &m.model.meta;
        println!(
            "Model {}: {} ({}, {} parameters)",
            m.label, meta.name, meta.architecture, meta.parameters
        );
    }
    if needs_net && paths.iter().any(|p| models.held_out(p) == Some(false)) {
        let inside: Vec<&str> = paths
            .iter()
            .filter(|p| models.held_out(p) == Some(false))
            .map(|p| p.name.as_str())
            .collect();
        println!(
            "Note: {} path(s) are from sessions the network was trained on (in-sample): {}",
            inside.len(),
            inside.join(", ")
        );
    }

    // Every (scenario, variant, path, IMU, draw) is an independent run.
    let cases = plan::cases(&scenarios);
    let tasks = plan::tasks(&cases, &paths, a.draws);
    let bar = ProgressBar::new(tasks.len() as u64).with_style(
        ProgressStyle::with_template(
            "{spinner} eval [{bar:40}] {pos}/{len} runs  {elapsed} (eta {eta})",
        )
        .expect("static template")
        .progress_chars("=> "),
    );
    let plot_dir = (a.plots.as_os_str() != "none").then(|| a.plots.clone());
    let started = std::time::Instant::now();
    let outputs: Vec<_> = tasks
        .par_iter()
        .map(|t| {
            let p = &paths[t.path];
            let imu = &p.imus[t.imu_index];
            let ctx = RunContext {
                estimator,
                navigator,
                model: models.for_path(p).map(|m| m.model.clone()),
            };
            // Tracks are kept for the plots: first IMU, draw 0.
            let keep = plot_dir.is_some() && t.imu_index == 0 && t.draw == 0;
            let c = t.case;
            let variant = c.variant.unwrap_or(Variant::Ours);
            let out = eval::run(c.scenario, variant, p, imu, t.draw, &ctx, keep);
            bar.inc(1);
            (c, t.path, imu.id, t.draw, out)
        })
        .collect();
    bar.finish_and_clear();

    // Distance regression on the test windows, per model.
    let distance = if needs_net {
        models.distance_rows(&paths)
    } else {
        Vec::new()
    };
    let elapsed = started.elapsed().as_secs_f64();

    let mut runs = Vec::new();
    let mut tracks = std::collections::BTreeMap::new();
    for (c, pi, imu, d, out) in outputs {
        match out {
            Ok(o) => {
                runs.push(RunRecord {
                    case: c,
                    path: pi,
                    imu,
                    draw: d,
                    errors: o.errors,
                    filter: o.filter,
                    nav: o.nav,
                    outage: o.outage.clone(),
                });
                if !o.track.is_empty() {
                    tracks.insert((c, pi), o);
                }
            }
            Err(e) => eprintln!("skipped: {e}"),
        }
    }
    let metas: Vec<PathMeta> = paths
        .iter()
        .map(|p| PathMeta::of(p, models.held_out(p)))
        .collect();
    let agg = Aggregator {
        paths: &metas,
        runs: &runs,
    };
    let rep = Report {
        tool: "mqnav eval".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        data: a.data.iter().map(|d| d.display().to_string()).collect(),
        draws: a.draws,
        config: estimator,
        navigator,
        models: models.all().iter().map(|m| m.label.clone()).collect(),
        scenarios: agg.scenarios(&cases),
        tables: agg.tables(distance),
        paths: metas.clone(),
    };
    print!("{}", report::render_text(&rep));
    println!("\n{} runs in {:.1} s wall.", runs.len(), elapsed);
    if let Some(j) = &a.json {
        if let Some(dir) = j.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(j, serde_json::to_string_pretty(&rep)?)
            .with_context(|| format!("writing {}", j.display()))?;
        println!("JSON report: {}", j.display());
    }
    if let Some(dir) = plot_dir {
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut datasets: Vec<String> = paths.iter().map(|p| p.dataset.clone()).collect();
        datasets.dedup();
        // The main estimate drawn: the product's own case (S7 INS + network, else S6 ours) when
        // run, else S1, else S2;
        // pure INS beside it for scale.
        let main: Case = [
            Case::new(Scenario::FieldOutage, Some(Variant::InsNetwork)),
            Case::new(Scenario::Outage, Some(Variant::Ours)),
            Case::new(Scenario::InsGnss, None),
            Case::new(Scenario::Ins, None),
        ]
        .into_iter()
        .find(|c| cases.contains(c))
        .unwrap_or(cases[0]);
        let label = match main.scenario {
            Scenario::FieldOutage => "INS + network (S7: receiver for 10 s, barometer throughout)",
            Scenario::Outage => "ours (S6: GNSS for 10 s, then outage)",
            Scenario::InsGnss => "INS/GNSS (S1, draw 0)",
            _ => "estimate",
        };
        for ds in datasets {
            let panels: Vec<plot::Panel> = paths
                .iter()
                .enumerate()
                .filter(|(_, p)| p.dataset == ds)
                .filter_map(|(pi, p)| {
                    let o = tracks.get(&(main, pi))?;
                    let other = (main.scenario != Scenario::Ins)
                        .then(|| {
                            tracks
                                .get(&(Case::new(Scenario::Ins, None), pi))
                                .map(|x| ("pure INS (S2)", x.track.as_slice()))
                        })
                        .flatten();
                    Some(plot::Panel {
                        title: format!(
                            "{} IMU {}: RMSE {:.1} m",
                            p.name,
                            p.imus[0].id,
                            o.errors.rmse()
                        ),
                        track: &o.track,
                        fixes: &o.fixes,
                        other,
                        estimate_label: label,
                    })
                })
                .collect();
            let file = dir.join(format!("{ds}-tracks.svg"));
            plot::write_tracks(
                &file,
                &format!("{ds}: reference, GNSS fixes and estimates"),
                &panels,
            )
            .map_err(anyhow::Error::msg)?;
            println!("Trajectory plot: {}", file.display());
            let curves: Vec<plot::Curve> = rep
                .scenarios
                .iter()
                .flat_map(|sc| sc.datasets.iter().map(move |d| (sc, d)))
                .filter(|(_, d)| d.dataset == ds)
                .filter_map(|(sc, d)| {
                    let o = d.outage.as_ref()?;
                    Some(plot::Curve {
                        label: format!(
                            "{} {}{}",
                            sc.id,
                            sc.name,
                            sc.variant.map(|v| format!(" ({v})")).unwrap_or_default()
                        ),
                        points: &o.curve,
                    })
                })
                .collect();
            if !curves.is_empty() {
                let file = dir.join(format!("{ds}-outage.svg"));
                plot::write_outage_curves(
                    &file,
                    &format!("{ds}: horizontal error after GNSS is lost (median, 10–90 % band)"),
                    &curves,
                )
                .map_err(anyhow::Error::msg)?;
                println!("Outage curve: {}", file.display());
            }
        }
    }
    Ok(())
}
