//! Where an outage's covariance stops covering the error (issue 11 item 4): S7 through
//! `mqnav::eval::run` (the navigator `mqnav eval` drives), and per bin of time since the loss the
//! mean horizontal NEES split along and across the reference's direction of travel. An error
//! across the track that outgrows its σ is a heading the filter believes it knows; one along the
//! track is a distance (the network's scale, the forward speed).
//!
//! `cargo run --example outage_nees_diag -- DATA_DIR MODEL.onnx ins|insc|net|netc [DRAWS] [PATHS]`
//! (the estimator's configuration from `OUTAGE_CONFIG=file.yaml`, the navigator's from
//! `OUTAGE_NAV_CONFIG=file.yaml`, else the defaults; only some IMUs with `OUTAGE_IMUS=1,2`).
//! Use it on training and validation sessions only, never on a test session.

mod common;

use mqnav::dataset;
use mqnav::eval::{self, Scenario, TrackPoint, Variant, OUTAGE_AFTER_S};
use rayon::prelude::*;

/// Bin edges, s since the loss (the last bin is open).
const BINS: [f64; 8] = [0.0, 5.0, 10.0, 20.0, 30.0, 60.0, 120.0, 240.0];

#[derive(Default, Clone, Copy)]
struct Bin {
    n: f64,
    nees: f64,
    along: f64,
    across: f64,
    e2: f64,
    var_h: f64,
    /// Samples with a yaw, Σ (Δ(yaw − course) since the loss)², Σ σ_ψ² (rad²).
    n_psi: f64,
    dpsi2: f64,
    var_psi: f64,
}

impl Bin {
    fn add(&mut self, o: &Bin) {
        self.n += o.n;
        self.nees += o.nees;
        self.along += o.along;
        self.across += o.across;
        self.e2 += o.e2;
        self.var_h += o.var_h;
        self.n_psi += o.n_psi;
        self.dpsi2 += o.dpsi2;
        self.var_psi += o.var_psi;
    }
}

/// The bins of one run's track from the loss at `t_loss` on.
fn bins(track: &[TrackPoint], t_loss: f64) -> [Bin; BINS.len()] {
    let mut out = [Bin::default(); BINS.len()];
    let psi = yaw_minus_course(track);
    // The slip and the mounting make yaw − course nonzero in truth: its 10-s mean over the 30 s
    // before the loss (GNSS-aided) is the reference the heading error is counted from.
    let before: Vec<f64> = track
        .iter()
        .zip(&psi)
        .filter(|(x, _)| x.t < t_loss && x.t >= t_loss - 30.0)
        .filter_map(|(_, p)| *p)
        .collect();
    let psi0 = circular_mean(&before);
    for (i, w) in track.windows(3).enumerate() {
        let (a, x, b) = (&w[0], &w[1], &w[2]);
        let Some(c) = x.cov_h else { continue };
        let dt = x.t - t_loss;
        if dt < 0.0 {
            continue;
        }
        let e = (x.estimate - x.reference).xy();
        let dir = (b.reference - a.reference).xy();
        let u = match dir.norm() {
            l if l > 1e-3 => dir / l,
            _ => continue,
        };
        let v = nalgebra::Vector2::new(-u.y, u.x);
        let Some(ci) = c.try_inverse() else { continue };
        let k = BINS.iter().rposition(|&e| dt >= e).unwrap_or(0);
        let bin = &mut out[k];
        bin.n += 1.0;
        bin.nees += (e.transpose() * ci * e)[(0, 0)];
        bin.along += e.dot(&u).powi(2) / (u.transpose() * c * u)[(0, 0)];
        bin.across += e.dot(&v).powi(2) / (v.transpose() * c * v)[(0, 0)];
        bin.e2 += e.norm_squared();
        bin.var_h += c.trace();
        if let (Some(p0), Some(p), Some((_, sp))) = (psi0, psi[i + 1], x.yaw_sigma) {
            bin.n_psi += 1.0;
            bin.dpsi2 += wrap(p - p0).powi(2);
            bin.var_psi += sp * sp;
        }
    }
    out
}

/// One run every 30 s after the loss (`OUTAGE_TRACE=1`): the error against the covariance's
/// axes, the distance travelled (estimate − reference) and the z gyro bias with its σ.
fn trace(name: &str, imu: u32, track: &[TrackPoint], t_loss: f64) {
    let (mut l_est, mut l_ref, mut next) = (0.0, 0.0, 30.0);
    for w in track.windows(2) {
        let (a, x) = (&w[0], &w[1]);
        if x.t < t_loss {
            continue;
        }
        l_est += (x.estimate - a.estimate).xy().norm();
        l_ref += (x.reference - a.reference).xy().norm();
        let Some(c) = x.cov_h else { continue };
        if x.t - t_loss < next {
            continue;
        }
        next += 30.0;
        let e = (x.estimate - x.reference).xy();
        let eig = c.symmetric_eigen();
        let (i_max, i_min) = if eig.eigenvalues[0] > eig.eigenvalues[1] {
            (0, 1)
        } else {
            (1, 0)
        };
        let z = |i: usize| e.dot(&eig.eigenvectors.column(i)) / eig.eigenvalues[i].sqrt();
        let nees = c
            .try_inverse()
            .map_or(f64::NAN, |ci| (e.transpose() * ci * e)[(0, 0)]);
        let (psi, s_psi) = x.yaw_sigma.unwrap_or((f64::NAN, f64::NAN));
        let bz = x.gyro_bias.map_or(f64::NAN, |b| b.z.to_degrees());
        let s_bz = x.gyro_bias_sigma.map_or(f64::NAN, |b| b.z.to_degrees());
        println!(
            "trace {name} {imu} t+{:.0}\t|e| {:.1}\tsig_max {:.1} z {:+.2}\tsig_min {:.1} z {:+.2}\tNEES {:.2}\tdL {:+.1} of {:.0}\tpsi {:.0} sig {:.1}\tbz {:+.3} sig {:.3}",
            x.t - t_loss,
            e.norm(),
            eig.eigenvalues[i_max].sqrt(),
            z(i_max),
            eig.eigenvalues[i_min].sqrt(),
            z(i_min),
            nees,
            l_est - l_ref,
            l_ref,
            psi.to_degrees(),
            s_psi.to_degrees(),
            bz,
            s_bz
        );
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn circular_mean(a: &[f64]) -> Option<f64> {
    let (s, c) = a
        .iter()
        .fold((0.0, 0.0), |(s, c), x| (s + x.sin(), c + x.cos()));
    (!a.is_empty()).then(|| s.atan2(c))
}

/// Per track point, the estimated yaw less the reference's course, averaged over ±5 s (the
/// slalom's slip averages out; what is left is the heading error plus a constant offset).
fn yaw_minus_course(track: &[TrackPoint]) -> Vec<Option<f64>> {
    let raw: Vec<Option<f64>> = (0..track.len())
        .map(|i| {
            let (a, b) = (track.get(i.checked_sub(1)?)?, track.get(i + 1)?);
            let d = (b.reference - a.reference).xy();
            let (yaw, _) = track[i].yaw_sigma?;
            (d.norm() > 1e-3).then(|| wrap(yaw - d.y.atan2(d.x)))
        })
        .collect();
    (0..track.len())
        .map(|i| {
            let t = track[i].t;
            let w: Vec<f64> = (0..track.len())
                .filter(|&j| (track[j].t - t).abs() <= 5.0)
                .filter_map(|j| raw[j])
                .collect();
            circular_mean(&w)
        })
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err(
            "usage: outage_nees_diag DATA MODEL.onnx ins|insc|net|netc [draws] [paths,…]".into(),
        );
    }
    let variant = match args[2].as_str() {
        "ins" => Variant::Ins,
        "insc" => Variant::InsConstraints,
        "net" => Variant::InsNetwork,
        "netc" => Variant::InsNetworkConstraints,
        v => return Err(format!("unknown configuration {v}").into()),
    };
    let draws: u32 = args.get(3).map_or(Ok(3), |s| s.parse())?;
    let sel = common::selection(args.get(4))?;
    let ctx = common::run_context(&args[1])?;
    let paths = dataset::load_dir(std::path::Path::new(&args[0]), &sel)?;
    let jobs = common::jobs(&paths, draws);
    let runs: Vec<_> = jobs
        .par_iter()
        .filter_map(|&(p, imu, d)| {
            let out = eval::run(Scenario::FieldOutage, variant, p, imu, d, &ctx, true).ok()?;
            let t_loss = out.track.first()?.t + OUTAGE_AFTER_S;
            Some((
                p.name.clone(),
                imu.id,
                bins(&out.track, t_loss),
                out.nav,
                out.track,
                t_loss,
            ))
        })
        .collect();
    let (runs, traces): (Vec<_>, Vec<_>) = runs
        .into_iter()
        .map(|(n, i, b, nav, tr, t)| ((n.clone(), i, b, nav), (n, i, tr, t)))
        .unzip();
    if std::env::var("OUTAGE_TRACE").is_ok() {
        for (name, imu, track, t_loss) in &traces {
            trace(name, *imu, track, *t_loss);
        }
    }
    println!("path\timu\tmean NEES_h\tnet upd/rej\tnhc fused/rej\tfwd fused/rej\tscale k");
    let mut total = [Bin::default(); BINS.len()];
    for (name, imu, b, nav) in &runs {
        let mut all = Bin::default();
        for (t, x) in total.iter_mut().zip(b) {
            t.add(x);
            all.add(x);
        }
        let c = &nav.constraints;
        println!(
            "{name}\t{imu}\t{:.2}\t{}/{}\t{}/{}\t{}/{}\t{:.2}",
            all.nees / all.n.max(1.0),
            nav.network_updates,
            nav.network_rejected,
            c.nhc.fused,
            c.nhc.rejected,
            c.forward_speed.fused,
            c.forward_speed.rejected,
            nav.outage_covariance_scale
        );
    }
    println!("\nfrom s\tsamples\tNEES_h\talong\tacross\tRMS err m\tRMS sigma_h m\tRMS dpsi deg\tRMS sigma_psi deg");
    let mut all = Bin::default();
    for (e, b) in BINS.iter().zip(&total) {
        all.add(b);
        let n = b.n.max(1.0);
        let np = b.n_psi.max(1.0);
        println!(
            "{e:.0}\t{:.0}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.1}\t{:.1}",
            b.n,
            b.nees / n,
            b.along / n,
            b.across / n,
            (b.e2 / n).sqrt(),
            (b.var_h / n).sqrt(),
            (b.dpsi2 / np).sqrt().to_degrees(),
            (b.var_psi / np).sqrt().to_degrees()
        );
    }
    let n = all.n.max(1.0);
    println!(
        "all\t{:.0}\t{:.2}\t{:.2}\t{:.2}\t{:.2}\t{:.2}",
        all.n,
        all.nees / n,
        all.along / n,
        all.across / n,
        (all.e2 / n).sqrt(),
        (all.var_h / n).sqrt()
    );
    Ok(())
}
