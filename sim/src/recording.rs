//! A recorded flight prepared for replay: what the simulated autopilot's sensors "measure".
//!
//! Built from a dataset path and one of its IMUs with the library's own rules, so a replay starts
//! where `mqnav eval` starts and sees the same GNSS noise:
//! * the IMU samples from the protocol's t0 ([`mqnav::eval::initial_state`]: the first reference
//!   sample inside the IMU's span) to the end of the shorter of IMU and reference;
//! * the receiver's fixes from [`mqnav::eval::gnss_sim::simulate`] with the PROTOCOL seed of (path, IMU,
//!   draw), i.e. exactly the fixes of `mqnav eval` draw `draw`;
//! * the attitude an AHRS reports (ATTITUDE): roll and pitch from the reference, yaw from the IMU's
//!   own yaw output calibrated like `eval` does ([`mqnav::eval::ahrs::calibrated_ahrs_yaw`]), so the
//!   daemon gets the heading the offline evaluation uses. Without a reference attitude (RC car),
//!   roll/pitch come from accelerometer levelling and yaw from integrating the gyro from the
//!   initial heading: an AHRS without a compass, never the true heading;
//! * PROTOCOL.md's S7 sensors ([`mqnav::eval::gnss_sim::simulate_receiver`],
//!   [`mqnav::eval::gnss_sim::simulate_baro`]: `mqnav eval --scenario S7`'s draws): the receiver's
//!   velocity at every fix and a 10-Hz barometer, sent only where the scenario asks for them.

use mqnav::dataset::{FlightPath, Platform, IMU_RATE_HZ};
use mqnav::earth::Origin;
use mqnav::eval::gnss_sim;
use mqnav::frames::{wrap_pi, Euler, ImuSample, RefSample, Vec3};
use mqnav::nav::aiding::baro::BaroSample;
use mqnav::nav::aiding::gnss::{GnssFix, GnssModel};

/// Where the ATTITUDE stream's angles come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AttitudeSource {
    /// Reference roll/pitch, the IMU's calibrated yaw output.
    ReferenceWithAhrsYaw,
    /// Reference roll/pitch/heading (the IMU has no yaw output).
    Reference,
    /// Accelerometer levelling and gyro-integrated yaw (no reference attitude).
    LevelledGyroYaw,
}

#[derive(Debug, Clone)]
pub struct Recording {
    pub dataset: String,
    pub path: String,
    pub platform: Platform,
    pub imu: u32,
    /// GNSS noise draw (PROTOCOL.md seed).
    pub draw: u32,
    /// IMU samples (FRD, SI) on the reference clock, from t0 to `t_end`.
    pub samples: Vec<ImuSample>,
    /// The AHRS attitude at each sample.
    pub attitude: Vec<Euler>,
    pub attitude_source: AttitudeSource,
    pub reference: Vec<RefSample>,
    /// The receiver's fixes before any fault, each with the S7 receiver's velocity.
    pub fixes: Vec<GnssFix>,
    /// The S7 barometer (pressure altitude on the reference clock).
    pub baro: Vec<BaroSample>,
    pub gnss: GnssModel,
    /// Replay start (the protocol's t0) and end, reference clock, s.
    pub t0: f64,
    pub t_end: f64,
}

/// Why a path cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: no IMU at index {index}")]
    NoImu { path: String, index: usize },
    #[error("GNSS rate {0} Hz: must be in (0, {IMU_RATE_HZ}]")]
    GnssRate(f64),
    #[error(transparent)]
    Initial(#[from] mqnav::eval::EvalError),
    #[error("{path} IMU {imu}: fewer than two IMU samples overlap the reference")]
    TooShort { path: String, imu: u32 },
    #[error("initial fix accuracy {0} m: must be positive")]
    InitialSigma(f64),
    #[error("no reference position at t0")]
    NoPositionAtT0,
}

impl Recording {
    /// Prepare IMU `imu_index` of `path` with GNSS draw `draw`.
    pub fn new(
        path: &FlightPath,
        imu_index: usize,
        gnss_model: &GnssModel,
        draw: u32,
    ) -> Result<Self, RecordingError> {
        let imu = path
            .imus
            .get(imu_index)
            .ok_or_else(|| RecordingError::NoImu {
                path: path.name.clone(),
                index: imu_index,
            })?;
        if !(gnss_model.rate_hz > 0.0 && gnss_model.rate_hz <= IMU_RATE_HZ) {
            return Err(RecordingError::GnssRate(gnss_model.rate_hz));
        }
        let origin = Origin::protocol_default();
        let (k0, init, t_end) = mqnav::eval::run_span(path, imu, &origin)?;
        let t0 = init.t;
        let samples: Vec<ImuSample> = imu.samples[k0..]
            .iter()
            .take_while(|s| s.t <= t_end + 1e-9)
            .copied()
            .collect();
        if samples.len() < 2 {
            return Err(RecordingError::TooShort {
                path: path.name.clone(),
                imu: imu.id,
            });
        }
        let has_ref_att = path.reference.iter().all(|r| r.att.is_some());
        let ahrs = mqnav::eval::ahrs::calibrated_ahrs_yaw(path, imu);
        let (attitude, attitude_source) = match (has_ref_att, ahrs) {
            (true, Some(yaw)) => (
                samples
                    .iter()
                    .zip(&yaw[k0..])
                    .map(|(s, y)| Euler {
                        yaw: *y,
                        ..reference_attitude(&path.reference, s.t)
                    })
                    .collect(),
                AttitudeSource::ReferenceWithAhrsYaw,
            ),
            (true, None) => (
                samples
                    .iter()
                    .map(|s| reference_attitude(&path.reference, s.t))
                    .collect(),
                AttitudeSource::Reference,
            ),
            (false, _) => (
                levelled_gyro_attitude(&samples, Euler::from_quat(&init.q).yaw),
                AttitudeSource::LevelledGyroYaw,
            ),
        };
        let s7 = gnss_sim::FieldSensors::PROTOCOL;
        let fixes =
            gnss_sim::simulate_receiver(gnss_model, Some(&s7), path, imu.id, draw, t0, t_end);
        let baro = pressure_altitude(
            gnss_sim::simulate_baro(&s7, path, imu.id, draw, t0, t_end),
            origin.geo.h,
        );
        Ok(Self {
            dataset: path.dataset.clone(),
            path: path.name.clone(),
            platform: path.platform,
            imu: imu.id,
            draw,
            samples,
            attitude,
            attitude_source,
            reference: path.reference.clone(),
            fixes,
            baro,
            gnss: *gnss_model,
            t0,
            t_end,
        })
    }

    /// Add a noise-free fix at t0 with accuracy `sigma_m`, before the receiver's first: the
    /// protocol's initial state (the reference at t0, `mqnav eval`'s position σ), for replays meant
    /// to compare with the offline evaluation rather than with a receiver's first fix.
    pub fn add_initial_fix(&mut self, sigma_m: f64) -> Result<(), RecordingError> {
        if !(sigma_m > 0.0 && sigma_m.is_finite()) {
            return Err(RecordingError::InitialSigma(sigma_m));
        }
        let p = self
            .position(self.t0)
            .ok_or(RecordingError::NoPositionAtT0)?;
        self.fixes.insert(
            0,
            GnssFix {
                t: self.t0,
                p_n: p,
                h_acc: sigma_m,
                v_acc: sigma_m,
                vel: None,
            },
        );
        Ok(())
    }

    pub fn rate_hz(&self) -> f64 {
        IMU_RATE_HZ
    }

    /// Reference position at t (interpolated; None outside the reference).
    pub fn position(&self, t: f64) -> Option<Vec3> {
        mqnav::dataset::interpolate_reference(&self.reference, t)
    }

    /// Reference velocity at t by central differences over one reference sample spacing
    /// (PROTOCOL.md's S7 receiver), one-sided at the ends.
    pub fn velocity(&self, t: f64) -> Option<Vec3> {
        reference_velocity(&self.reference, t)
    }
}

/// See [`Recording::velocity`].
pub use gnss_sim::reference_velocity;

/// The S7 barometer's heights above the origin as the pressure altitudes the autopilot reports.
pub fn pressure_altitude(mut baro: Vec<BaroSample>, origin_h: f64) -> Vec<BaroSample> {
    for b in &mut baro {
        b.alt_m += origin_h;
    }
    baro
}

/// Reference attitude at t, interpolated (yaw across the ±π cut). Requires every sample to carry
/// an attitude (checked by the caller).
fn reference_attitude(r: &[RefSample], t: f64) -> Euler {
    let i = r.partition_point(|x| x.t <= t);
    let at = |k: usize| r[k].att.unwrap_or_default();
    if i == 0 {
        return at(0);
    }
    if i >= r.len() {
        return at(r.len() - 1);
    }
    let (a, b) = (at(i - 1), at(i));
    let dt = r[i].t - r[i - 1].t;
    let w = if dt > 0.0 {
        ((t - r[i - 1].t) / dt).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Euler {
        roll: a.roll + (b.roll - a.roll) * w,
        pitch: a.pitch + (b.pitch - a.pitch) * w,
        yaw: wrap_pi(a.yaw + wrap_pi(b.yaw - a.yaw) * w),
    }
}

/// A compass-less AHRS: roll/pitch by levelling the accelerometer averaged over the last 0.5 s
/// (Groves eq. 5.101), yaw integrated from the gyro through the Euler-rate relation.
fn levelled_gyro_attitude(samples: &[ImuSample], yaw0: f64) -> Vec<Euler> {
    let n = (0.5 * IMU_RATE_HZ) as usize;
    let mut out = Vec::with_capacity(samples.len());
    let mut sum = Vec3::zeros();
    let mut yaw = yaw0;
    for (k, s) in samples.iter().enumerate() {
        sum += s.f_b;
        if k >= n {
            sum -= samples[k - n].f_b;
        }
        let f = sum / (k + 1).min(n) as f64;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        if k > 0 {
            let dt = s.t - samples[k - 1].t;
            let yaw_rate = (roll.sin() * s.w_b.y + roll.cos() * s.w_b.z) / pitch.cos();
            yaw = wrap_pi(yaw + yaw_rate * dt);
        }
        out.push(Euler { roll, pitch, yaw });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flights::synthetic_path;

    #[test]
    fn recording_starts_at_t0_with_eval_fixes_and_calibrated_yaw() {
        let p = synthetic_path(true);
        let r = Recording::new(&p, 0, &GnssModel::default(), 3).unwrap();
        assert_eq!(r.t0, 0.0);
        assert_eq!(r.samples.len(), 2401);
        assert!((r.t_end - 20.0).abs() < 1e-9);
        // Same fixes as eval's draw 3: whole seconds 1..=20.
        let want = gnss_sim::simulate(&GnssModel::default(), &p, 1, 3, 0.0, 20.0);
        let no_vel = |f: &[GnssFix]| -> Vec<GnssFix> {
            f.iter().map(|x| GnssFix { vel: None, ..*x }).collect()
        };
        assert_eq!(no_vel(&r.fixes), want);
        assert_eq!(r.fixes.len(), 20);
        // The IMU yaw (0.5 rad) is calibrated onto the reference heading (30°).
        assert_eq!(r.attitude_source, AttitudeSource::ReferenceWithAhrsYaw);
        assert!((r.attitude[100].yaw - 30f64.to_radians()).abs() < 1e-9);
        let v = r.velocity(5.0).unwrap();
        assert!((v - Vec3::new(2.0, 0.0, 0.0)).norm() < 1e-9, "{v}");
        assert!((r.velocity(0.0).unwrap().x - 2.0).abs() < 1e-9);
        let mut r = r;
        r.add_initial_fix(0.5).unwrap();
        assert_eq!(
            (r.fixes[0].t, r.fixes[0].p_n, r.fixes[0].h_acc),
            (0.0, Vec3::zeros(), 0.5)
        );
        assert_eq!(no_vel(&r.fixes[1..2]), want[..1]);
        assert!(r.add_initial_fix(0.0).is_err());
    }

    #[test]
    fn s7_sensors_are_the_draws_of_mqnav_eval() {
        // The statistics of the draws are tested in the library (`gnss_sim`); here, that a
        // replay sends exactly `mqnav eval --scenario S7`'s receiver velocity and barometer,
        // the latter as a pressure altitude above the origin's height.
        let p = synthetic_path(true);
        let r = Recording::new(&p, 0, &GnssModel::default(), 2).unwrap();
        let s7 = gnss_sim::FieldSensors::PROTOCOL;
        let fixes =
            gnss_sim::simulate_receiver(&GnssModel::default(), Some(&s7), &p, 1, 2, r.t0, r.t_end);
        assert!(!fixes.is_empty() && fixes.iter().all(|f| f.vel.is_some()));
        assert_eq!(r.fixes, fixes);
        let baro = gnss_sim::simulate_baro(&s7, &p, 1, 2, r.t0, r.t_end);
        assert_eq!(r.baro.len(), baro.len());
        let h0 = Origin::protocol_default().geo.h;
        for (a, b) in r.baro.iter().zip(&baro) {
            assert_eq!(a.t, b.t);
            assert!((a.alt_m - (b.alt_m + h0)).abs() < 1e-9);
        }
    }

    #[test]
    fn without_reference_attitude_the_ahrs_levels_and_integrates_the_gyro() {
        let p = synthetic_path(false);
        let r = Recording::new(&p, 0, &GnssModel::default(), 0).unwrap();
        assert_eq!(r.attitude_source, AttitudeSource::LevelledGyroYaw);
        let a = r.attitude.last().unwrap();
        // f = (0.01, −0.02, −9.8): roll = atan2(0.02, 9.8), pitch = atan2(0.01, ~9.8).
        assert!((a.roll - (0.02f64).atan2(9.8)).abs() < 1e-6);
        assert!((a.pitch - 0.01f64.atan2(9.8)).abs() < 1e-5);
        // Initial yaw from the course (north), plus 0.01 rad/s for 20 s.
        assert!((a.yaw - 0.2).abs() < 1e-3, "{}", a.yaw);
        assert!(Recording::new(
            &p,
            0,
            &GnssModel {
                rate_hz: 0.0,
                ..Default::default()
            },
            0
        )
        .is_err());
        assert!(Recording::new(&p, 5, &GnssModel::default(), 0).is_err());
    }
}
