//! `mqnav`: offline tools around the navigation core.

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use mqnav::config::{self, EstimatorConfig};
use mqnav::dataset::{self, FlightPath, Selection};
use mqnav::eval::report::{self, Aggregator, PathMeta, Report, RunRecord};
use mqnav::eval::{self, plot, Scenario};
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
    /// Runs S1 (INS/GNSS with simulated 1-Hz GNSS, 20 seeded noise draws) and S2 (pure INS) on
    /// every path and IMU found under each --data folder (quadrotor CSV or RC-car .npy layout),
    /// prints per-path, per-IMU and pooled RMSE / horizontal RMSE / max error and the paper's
    /// tables, and writes a JSON report and SVG trajectory plots.
    ///
    /// Example: mqnav eval --data ../shared/data/ansfl-quadrotor --scenario S1 --json out/eval.json
    Eval(EvalArgs),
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
    /// Scenarios by id or name: S1/ins-gnss, S2/ins. Default: all.
    #[arg(long, value_delimiter = ',')]
    scenario: Vec<String>,
    /// GNSS noise draws for GNSS-aided scenarios (PROTOCOL.md: 20).
    #[arg(long, default_value_t = 20)]
    draws: u32,
    /// Estimator configuration (YAML); defaults are the documented ones (config/estimator.yaml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the JSON report here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Folder for the SVG trajectory plots ("none" to skip).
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
    }
}

fn run_eval(a: EvalArgs) -> Result<()> {
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .ok();
    }
    let cfg = match &a.config {
        Some(p) => config::load_estimator(p)?,
        None => EstimatorConfig::default(),
    };
    let scenarios: Vec<Scenario> = if a.scenario.is_empty() {
        Scenario::ALL.to_vec()
    } else {
        a.scenario
            .iter()
            .map(|s| {
                Scenario::parse(s)
                    .with_context(|| format!("unknown scenario {s:?} (known: S1/ins-gnss, S2/ins)"))
            })
            .collect::<Result<_>>()?
    };
    if a.draws == 0 {
        bail!("--draws must be at least 1");
    }
    let sel = Selection {
        paths: a.paths.clone(),
        imus: a.imus.clone(),
    };
    let mut paths: Vec<FlightPath> = Vec::new();
    for d in &a.data {
        let loaded =
            dataset::load_dir(d, &sel).with_context(|| format!("loading {}", d.display()))?;
        paths.extend(loaded);
    }
    if paths.is_empty() {
        bail!("no paths selected");
    }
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

    // Every (scenario, path, IMU, draw) is an independent run.
    let mut tasks = Vec::new();
    for &s in &scenarios {
        let draws = if s.uses_gnss() { a.draws } else { 1 };
        for (pi, p) in paths.iter().enumerate() {
            for (ii, _) in p.imus.iter().enumerate() {
                for d in 0..draws {
                    tasks.push((s, pi, ii, d));
                }
            }
        }
    }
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
        .map(|&(s, pi, ii, d)| {
            let p = &paths[pi];
            let imu = &p.imus[ii];
            // Tracks are kept for the plots: first IMU, draw 0.
            let keep = plot_dir.is_some() && ii == 0 && d == 0;
            let out = eval::run(s, p, imu, d, &cfg, keep);
            bar.inc(1);
            (s, pi, imu.id, d, out)
        })
        .collect();
    bar.finish_and_clear();
    let elapsed = started.elapsed().as_secs_f64();

    let mut runs = Vec::new();
    let mut tracks = std::collections::BTreeMap::new();
    for (s, pi, imu, d, out) in outputs {
        match out {
            Ok(o) => {
                runs.push(RunRecord {
                    scenario: s,
                    path: pi,
                    imu,
                    draw: d,
                    errors: o.errors,
                    filter: o.filter,
                });
                if !o.track.is_empty() {
                    tracks.insert((s, pi), o);
                }
            }
            Err(e) => eprintln!("skipped: {e}"),
        }
    }
    let metas: Vec<PathMeta> = paths.iter().map(PathMeta::of).collect();
    let agg = Aggregator {
        paths: &metas,
        runs: &runs,
    };
    let rep = Report {
        tool: "mqnav eval".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        data: a.data.iter().map(|d| d.display().to_string()).collect(),
        draws: a.draws,
        config: cfg,
        scenarios: agg.scenarios(&scenarios),
        tables: agg.tables(),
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
        let datasets: Vec<String> = {
            let mut v: Vec<String> = paths.iter().map(|p| p.dataset.clone()).collect();
            v.dedup();
            v
        };
        for ds in datasets {
            let main = if scenarios.contains(&Scenario::InsGnss) {
                Scenario::InsGnss
            } else {
                Scenario::Ins
            };
            let panels: Vec<plot::Panel> = paths
                .iter()
                .enumerate()
                .filter(|(_, p)| p.dataset == ds)
                .filter_map(|(pi, p)| {
                    let o = tracks.get(&(main, pi))?;
                    let other = (main != Scenario::Ins)
                        .then(|| {
                            tracks
                                .get(&(Scenario::Ins, pi))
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
                        estimate_label: if main == Scenario::InsGnss {
                            "INS/GNSS (S1, draw 0)"
                        } else {
                            "pure INS (S2)"
                        },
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
        }
    }
    Ok(())
}
