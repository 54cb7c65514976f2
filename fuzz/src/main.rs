//! `mqnav-fuzz <target|all> --seconds N [--seed S]`: run fuzz targets for a fixed time each.

use clap::Parser;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(
    name = "mqnav-fuzz",
    about = "Fuzz mqnav's input paths for a fixed time per target (stable toolchain, seeded)"
)]
struct Args {
    /// A target (frames, config, model-metadata, tlog, navigator), `all`, or `list`.
    target: String,
    /// Seconds per target.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Generator seed (the same seed and time give comparable runs).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where crashing inputs are written (one folder per target).
    #[arg(long, default_value = "fuzz/crashes")]
    crashes: PathBuf,
    /// Replay one file through the target instead of fuzzing.
    #[arg(long)]
    replay: Option<PathBuf>,
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    let targets = if args.target == "all" || args.target == "list" {
        mqnav_fuzz::all()
    } else {
        match mqnav_fuzz::by_name(&args.target) {
            Some(t) => vec![t],
            None => {
                let names: Vec<_> = mqnav_fuzz::all().iter().map(|t| t.name).collect();
                eprintln!(
                    "unknown target {:?}; targets: {}",
                    args.target,
                    names.join(", ")
                );
                return std::process::ExitCode::from(2);
            }
        }
    };
    if args.target == "list" {
        for t in &targets {
            println!("{:<16} {}", t.name, t.about);
        }
        return std::process::ExitCode::SUCCESS;
    }
    mqnav_fuzz::engine::quiet_panics();
    if let Some(file) = &args.replay {
        let data = match std::fs::read(file) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("{}: {e}", file.display());
                return std::process::ExitCode::from(2);
            }
        };
        let mut bad = false;
        for t in &targets {
            let v = mqnav_fuzz::execute(t, &data);
            println!("{}: {:?}", t.name, v);
            bad |= v.is_crash();
        }
        return if bad {
            std::process::ExitCode::FAILURE
        } else {
            std::process::ExitCode::SUCCESS
        };
    }
    println!(
        "{:<16} {:>12} {:>9} {:>10} {:>8}",
        "target", "executions", "seconds", "exec/s", "crashes"
    );
    let (mut total_exec, mut total_s, mut crashed) = (0u64, 0.0, 0usize);
    for t in &targets {
        mqnav_fuzz::engine::watchdog(t.name, args.crashes.clone());
        let r = mqnav_fuzz::fuzz(t, Duration::from_secs_f64(args.seconds), args.seed);
        println!(
            "{:<16} {:>12} {:>9.1} {:>10.0} {:>8}",
            r.target,
            r.executions,
            r.seconds,
            r.executions as f64 / r.seconds,
            r.crashes.len()
        );
        for (input, v) in &r.crashes {
            let dir = args.crashes.join(t.name);
            let _ = std::fs::create_dir_all(&dir);
            let file = dir.join(format!("{:016x}.bin", mqnav_fuzz::engine::fnv(input)));
            match std::fs::write(&file, input) {
                Ok(()) => println!("  crash {}: {:?}", file.display(), v),
                Err(e) => println!("  crash (not saved: {e}): {v:?}"),
            }
        }
        total_exec += r.executions;
        total_s += r.seconds;
        crashed += r.crashes.len();
    }
    println!(
        "{:<16} {:>12} {:>9.1} {:>10.0} {:>8}  (seed {})",
        "total",
        total_exec,
        total_s,
        total_exec as f64 / total_s.max(1e-9),
        crashed,
        args.seed
    );
    if crashed > 0 {
        std::process::ExitCode::FAILURE
    } else {
        std::process::ExitCode::SUCCESS
    }
}
