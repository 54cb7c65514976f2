//! Is the network's displacement error predictable from what the network and its input say
//! (issue 12 item 5)? Per non-overlapping 1-s window of every path and IMU selected: the
//! network's horizontal displacement error against the reference label, its predicted σ, the
//! periodicity detector's score at the window's end, the out-of-distribution score
//! ([`mqnav::mqn::ood`], where the model has its statistics) and the window's summary statistics
//! (per-channel mean and standard deviation of the raw FRD/SI input), as CSV on stdout.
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
    Ok(())
}
