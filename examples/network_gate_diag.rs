//! Is the network's displacement error predictable from what the network and its input say
//! (issue 12 item 5)? Per non-overlapping 1-s window of every path and IMU selected: the
//! network's horizontal displacement error against the reference label, its predicted σ, the
//! periodicity detector's score at the window's end, the out-of-distribution score
//! ([`mqnav::mqn::ood`], where the model has its statistics) and the window's summary statistics
//! (per-channel mean and standard deviation of the raw FRD/SI input), as CSV on stdout; on
//! stderr, per trajectory type: the error's RMS, the predicted σ's RMS, the rank correlation
//! (Spearman) of the error with σ, with the OOD score and with the periodicity score, and the
//! share of windows at an OOD score within the gate's `admit_below` with their error and that of
//! the rest.
//!
//! `cargo run --example network_gate_diag -- DATA_DIR MODEL.onnx [PATHS] > windows.csv`
//! (only some IMUs with `OUTAGE_IMUS=1,2`). Use it on training and validation sessions only,
//! never on a test session.

// Only the selection of paths and IMUs is shared here.
#[allow(dead_code)]
mod common;

use mqnav::dataset::{self, windows::reference_label};
use mqnav::mqn::model::Model;
use mqnav::mqn::periodicity::{PeriodicityConfig, PeriodicityDetector};
use mqnav::mqn::window::{ned_to_heading, pack, WINDOW};
use mqnav::nav::navigator::Regressor;

fn main() -> Result<(), common::Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err("usage: network_gate_diag DATA MODEL.onnx [paths,…]".into());
    }
    let sel = common::selection(args.get(2))?;
    let paths = dataset::load_dir(std::path::Path::new(&args[0]), &sel)?;
    let model = Model::load(std::path::Path::new(&args[1]))?;
    let mut cols = vec![
        "path",
        "trajectory",
        "session",
        "imu",
        "t_a",
        "ref_x",
        "ref_y",
        "net_x",
        "net_y",
        "err_h",
        "sigma_x",
        "sigma_y",
        "periodicity",
        "ood",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    for stat in ["mean", "std"] {
        for ch in mqnav::mqn::model::CHANNELS {
            cols.push(format!("{stat}_{ch}"));
        }
    }
    println!("{}", cols.join(","));
    // Per trajectory type: (error, σ, OOD score, periodicity score) of every window.
    let mut by_type: std::collections::BTreeMap<String, Vec<[f64; 4]>> = Default::default();
    for path in &paths {
        let t0 = path.reference[0].t;
        for imu in &path.imus {
            let s = &imu.samples;
            let Some(k0) = s.iter().position(|x| x.t >= t0) else {
                continue;
            };
            let mut det = PeriodicityDetector::new(PeriodicityConfig::default());
            let mut fed = 0;
            let mut k = k0;
            while k + WINDOW <= s.len() {
                let w = &s[k..k + WINDOW];
                while fed < k + WINDOW {
                    det.push(&s[fed]);
                    fed += 1;
                }
                let (t_a, t_b) = (w[0].t, w[WINDOW - 1].t);
                k += WINDOW;
                let Some((dp, psi)) = reference_label(path, t_a, t_b) else {
                    continue;
                };
                let input = pack(w);
                let pred = model.predict(&input, Some(imu.id))?;
                let (Some(net), Some(var)) = (pred.disp_h, pred.var_h) else {
                    return Err("the model gives no displacement with variance".into());
                };
                let r = ned_to_heading(&dp, psi);
                let score = det.score().map_or(f64::NAN, |x| x);
                let ood = model.ood_distance(&input, Some(imu.id)).unwrap_or(f64::NAN);
                let mut row = vec![
                    path.name.clone(),
                    format!("{:?}", path.trajectory),
                    path.session.clone().unwrap_or_default(),
                    imu.id.to_string(),
                ];
                for x in [
                    t_a,
                    r.x,
                    r.y,
                    net.x,
                    net.y,
                    (net - r).xy().norm(),
                    var.x.sqrt(),
                    var.y.sqrt(),
                    score,
                    ood,
                ] {
                    row.push(format!("{x:.5}"));
                }
                by_type
                    .entry(format!("{:?}", path.trajectory))
                    .or_default()
                    .push([(net - r).xy().norm(), var.xy().sum().sqrt(), ood, score]);
                let n = WINDOW as f64;
                for ch in &input {
                    row.push(format!(
                        "{:.5}",
                        ch.iter().map(|&x| x as f64).sum::<f64>() / n
                    ));
                }
                for ch in &input {
                    let m = ch.iter().map(|&x| x as f64).sum::<f64>() / n;
                    let v = ch.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n;
                    row.push(format!("{:.5}", v.sqrt()));
                }
                println!("{}", row.join(","));
            }
        }
    }
    let admit = mqnav::mqn::ood::OodGateConfig::default().admit_below;
    let all: Vec<[f64; 4]> = by_type.values().flatten().copied().collect();
    by_type.insert("all types".into(), all);
    for (kind, w) in &by_type {
        let rms = |v: &mut dyn Iterator<Item = f64>| {
            let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
            (s / n.max(1) as f64).sqrt()
        };
        let col = |k: usize| w.iter().map(move |x| x[k]);
        let within: Vec<f64> = w.iter().filter(|x| x[2] <= admit).map(|x| x[0]).collect();
        let rest: Vec<f64> = w
            .iter()
            .filter(|x| x[2] > admit || x[2].is_nan())
            .map(|x| x[0])
            .collect();
        eprintln!(
            "{kind}: {} windows, error RMS {:.2} m, σ RMS {:.2} m; Spearman of the error with σ {:+.2}, \
             with the OOD score {:+.2}, with the periodicity score {:+.2}; OOD score <= {admit}: \
             {:.0} % (error RMS {:.2} m), the rest {:.2} m",
            w.len(),
            rms(&mut col(0)),
            rms(&mut col(1)),
            spearman(w, 1),
            spearman(w, 2),
            spearman(w, 3),
            100.0 * within.len() as f64 / w.len() as f64,
            rms(&mut within.iter().copied()),
            rms(&mut rest.iter().copied()),
        );
    }
    Ok(())
}

/// Spearman's rank correlation of the error (column 0) with column `k`, over the rows where
/// both are finite (tied values share their mean rank: the periodicity score is often exactly 0).
fn spearman(rows: &[[f64; 4]], k: usize) -> f64 {
    let rows: Vec<&[f64; 4]> = rows
        .iter()
        .filter(|r| r[0].is_finite() && r[k].is_finite())
        .collect();
    let ranks = |c: usize| {
        let mut idx: Vec<usize> = (0..rows.len()).collect();
        idx.sort_by(|&a, &b| rows[a][c].total_cmp(&rows[b][c]));
        let mut r = vec![0.0; rows.len()];
        let mut j = 0;
        while j < idx.len() {
            let mut e = j;
            while e + 1 < idx.len() && rows[idx[e + 1]][c] == rows[idx[j]][c] {
                e += 1;
            }
            for &i in &idx[j..=e] {
                r[i] = (j + e) as f64 / 2.0;
            }
            j = e + 1;
        }
        r
    };
    let (a, b) = (ranks(0), ranks(k));
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(&b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}
