//! Integration tests on the real datasets in `../shared/data` (skipped when absent).
use mqnav::dataset::*;
use std::path::PathBuf;
use std::sync::OnceLock;

fn shared(name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(name);
    if p.is_dir() {
        Some(p)
    } else {
        println!("skipped: {} not found", p.display());
        None
    }
}

fn quad() -> Option<&'static Vec<FlightPath>> {
    static Q: OnceLock<Vec<FlightPath>> = OnceLock::new();
    let dir = shared("ansfl-quadrotor")?;
    Some(Q.get_or_init(|| load_dir(&dir, &Selection::default()).expect("load quadrotor")))
}

fn car() -> Option<&'static Vec<FlightPath>> {
    static C: OnceLock<Vec<FlightPath>> = OnceLock::new();
    let dir = shared("morpinet-rccar")?;
    Some(C.get_or_init(|| load_dir(&dir, &Selection::default()).expect("load rc car")))
}

#[test]
fn print_tables() {
    for set in [quad(), car()].into_iter().flatten() {
        for p in set {
            let lags: Vec<String> = p
                .imus
                .iter()
                .map(|i| format!("{}:{:+.3}/{:.3}", i.id, i.lag_s, i.lag_score))
                .collect();
            println!(
                "{:22} {:18} L={:+.3}  {}  n_ref={} n_imu={}",
                p.name,
                p.session.clone().unwrap_or_default(),
                p.lag_s,
                lags.join(" "),
                p.reference.len(),
                p.imus[0].samples.len()
            );
            for i in &p.imus {
                let r = &i.report;
                if r.repeated_time_rows
                    + r.backward_time_rows
                    + r.time_wraps
                    + r.bad_value_rows
                    + r.interpolated_samples
                    > 0
                {
                    println!("    IMU_{} {:?}", i.id, r);
                }
            }
        }
    }
}
