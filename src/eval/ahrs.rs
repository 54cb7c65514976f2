//! The IMU's own orientation output as a heading source for the evaluation.

use crate::dataset::{FlightPath, ImuStream};
use crate::frames::wrap_pi;

/// The IMU's own yaw output aligned to the reference heading over the first second of the
/// reference (PROTOCOL.md "AHRS heading"): per IMU sample, wrapped to (−π, π]. None where the
/// dataset has no orientation output or no reference heading.
pub fn calibrated_ahrs_yaw(path: &FlightPath, imu: &ImuStream) -> Option<Vec<f64>> {
    let raw = imu.ahrs_yaw.as_ref()?;
    let r = &path.reference;
    let t0 = r.first()?.t.max(imu.samples.first()?.t);
    let (mut c, mut s) = (0.0, 0.0);
    for x in r.iter().filter(|x| x.t >= t0 && x.t <= t0 + 1.0) {
        let k = imu.samples.partition_point(|v| v.t < x.t);
        let d = wrap_pi(x.att?.yaw - *raw.get(k)?);
        c += d.cos();
        s += d.sin();
    }
    if c == 0.0 && s == 0.0 {
        return None;
    }
    let offset = s.atan2(c);
    Some(raw.iter().map(|y| wrap_pi(y + offset)).collect())
}
