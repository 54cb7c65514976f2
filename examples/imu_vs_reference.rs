//! How well an IMU's specific force agrees with its reference trajectory: per path and IMU, the
//! RMS over 1-s windows of the horizontal difference between the mean of C_b^n·f_b + g (the
//! reference attitude, the loader's lag applied) and the reference's velocity change over the
//! same second (central differences of the reference positions), beside the RMS of that change.
//! That difference is the velocity error an INS gathers in one second from everything the IMU
//! gets wrong (noise, vibration, scale factor, misalignment) and the reference's own error: what
//! the filter's process noise must cover (a velocity random walk of about that many m/s/√s),
//! where the datasheet's 120 µg/√Hz × `vibration_factor` 10 gives 0.012 m/s/√s.
//!
//! `cargo run --example imu_vs_reference -- DATA_DIR [PATHS,…] [SHIFT_S]` (SHIFT_S moves the
//! reference's velocity window against the IMU's, to check the time alignment: 0 should be best).

use mqnav::dataset::{self, Selection};
use mqnav::eval::gnss_sim::reference_velocity;
use mqnav::frames::Vec3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = args
        .first()
        .ok_or("usage: imu_vs_reference DATA_DIR [PATHS,…] [SHIFT_S]")?;
    let sel = Selection {
        paths: args
            .get(1)
            .map(|s| s.split(',').map(String::from).collect())
            .unwrap_or_default(),
        ..Default::default()
    };
    let shift: f64 = args.get(2).map_or(Ok(0.0), |s| s.parse())?;
    let g = Vec3::new(0.0, 0.0, mqnav::earth::gravity(0.0, 0.0));
    println!(
        "path\timu\tdisagreement m/s per s (RMS)\treference change (RMS)\twindows\t\
         c0\tc1\tc2 (per-axis autocovariance at lags 0, 1, 2 windows, (m/s)²)"
    );
    for path in dataset::load_dir(std::path::Path::new(dir), &sel)? {
        let r = &path.reference;
        if r.iter().any(|x| x.att.is_none()) {
            println!("{}\t-\tno reference attitude", path.name);
            continue;
        }
        for imu in &path.imus {
            let (mut e2, mut d2, mut n) = (0.0, 0.0, 0u32);
            // The windows' disagreements in time order (None: a window not scored).
            let mut seq: Vec<Option<nalgebra::Vector2<f64>>> = Vec::new();
            let mut t = r[0].t + 2.0;
            while t + 3.0 < r[r.len() - 1].t {
                let (mut acc, mut k) = (Vec3::zeros(), 0u32);
                for s in imu.samples.iter().filter(|s| s.t >= t && s.t < t + 1.0) {
                    let i = r.partition_point(|x| x.t <= s.t).min(r.len() - 1);
                    let q = r[i].att.expect("checked above").to_quat();
                    acc += q * s.f_b + g;
                    k += 1;
                }
                let dv = reference_velocity(r, t + 1.0 + shift)
                    .zip(reference_velocity(r, t + shift))
                    .map(|(b, a)| b - a);
                match (k > 100, dv) {
                    (true, Some(dv)) => {
                        let e = (acc / f64::from(k) - dv).xy();
                        e2 += e.norm_squared();
                        d2 += dv.xy().norm_squared();
                        n += 1;
                        seq.push(Some(e));
                    }
                    _ => seq.push(None),
                }
                t += 1.0;
            }
            if n > 0 {
                let rms = |x: f64| (x / f64::from(n)).sqrt();
                let [c0, c1, c2] = [0, 1, 2].map(|lag| autocovariance(&seq, lag));
                println!(
                    "{}\t{}\t{:.3}\t{:.3}\t{n}\t{c0:.4}\t{c1:.4}\t{c2:.4}",
                    path.name,
                    imu.id,
                    rms(e2),
                    rms(d2)
                );
            }
        }
    }
    Ok(())
}

/// The mean over both horizontal axes of e_k·e_{k+lag} (no mean removed: a constant error is
/// part of it), over the pairs of scored windows `lag` apart. With e_k = b + w_k + n_{k+1} − n_k
/// (b a constant such as a bias, w a random walk's 1-s increment of variance σ_w², n a bounded
/// error on the reference's velocity at each second of variance σ_n²): c0 = b² + σ_w² + 2σ_n²,
/// c1 = b² − σ_n², c2 = b², so σ_n² = c2 − c1 and σ_w² = c0 − c2 − 2σ_n².
fn autocovariance(seq: &[Option<nalgebra::Vector2<f64>>], lag: usize) -> f64 {
    let (mut s, mut n) = (0.0, 0u32);
    for (a, b) in seq.iter().zip(seq.iter().skip(lag)) {
        if let (Some(a), Some(b)) = (a, b) {
            s += a.dot(b) / 2.0;
            n += 1;
        }
    }
    s / f64::from(n.max(1))
}
