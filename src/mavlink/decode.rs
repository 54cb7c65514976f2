//! MAVLink → navigator, sans-IO: decoded messages from the autopilot become IMU samples, GNSS
//! fixes, headings and the EKF origin (`mavlink` crate 0.21, ardupilotmega dialect with message
//! extensions; see `shared/AUTOPILOTS.md`). The other direction is [`super::encode`].
//!
//! Time: the IMU's own timestamps (µs since the autopilot booted) are the clock. A fix and a
//! heading carry their message's own time (GPS_RAW_INT `time_usec`, ATTITUDE `time_boot_ms`), on
//! that clock for ArduPilot but possibly UNIX time for PX4's GPS_RAW_INT: the caller
//! ([`super::companion`], through [`super::clock`]) maps it or falls back to the arrival time.
//! A barometer reading keeps its autopilot boot-clock stamp ([`Input::Baro`]) likewise.

use super::imu_stream::{from_scaled_imu, Resampler, ResamplerStats};
use crate::config::{Problems, Validate};
use crate::earth::Geodetic;
use crate::frames::{ImuSample, Vec3};
use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};

/// Which IMU message feeds the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum ImuSource {
    /// ArduPilot: milli-g and milli-rad/s (`time_usec`).
    RawImu,
    /// SCALED_IMU / SCALED_IMU2 / SCALED_IMU3 (same scaling, `time_boot_ms`).
    ScaledImu,
    ScaledImu2,
    ScaledImu3,
    /// PX4: SI floats (`time_usec`).
    HighresImu,
}

/// Which barometer feeds the estimator: one sensor, never a mix (two barometers differ by
/// metres of their own bias, which a mix would turn into jumps).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum BaroSource {
    /// No barometer.
    None,
    /// ArduPilot: SCALED_PRESSURE is its primary barometer (`BARO_PRIMARY`), 2 and 3 the others.
    ScaledPressure,
    ScaledPressure2,
    ScaledPressure3,
    /// PX4: HIGHRES_IMU's `abs_pressure` (else `pressure_alt`), only when `fields_updated` marks it.
    HighresImu,
}

impl BaroSource {
    /// The message carrying it.
    pub fn message_id(self) -> Option<u32> {
        use mavlink::MessageData;
        match self {
            BaroSource::None => None,
            BaroSource::ScaledPressure => Some(ap::SCALED_PRESSURE_DATA::ID),
            BaroSource::ScaledPressure2 => Some(ap::SCALED_PRESSURE2_DATA::ID),
            BaroSource::ScaledPressure3 => Some(ap::SCALED_PRESSURE3_DATA::ID),
            BaroSource::HighresImu => Some(ap::HIGHRES_IMU_DATA::ID),
        }
    }
}

/// The static pressures a barometer on a vehicle can read, hPa (issue 11: outside is a fault).
pub const BARO_PRESSURE_RANGE_HPA: (f64, f64) = (300.0, 1100.0);

/// What the autopilot's HEARTBEAT says it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum AutopilotKind {
    ArduPilot,
    Px4,
    Other,
}

/// One thing the navigator must hear about.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// Resampled IMU samples (body FRD, SI, seconds since the autopilot booted).
    Imu(Vec<ImuSample>),
    /// A fix and its message's `time_usec`, s.
    Gnss {
        fix: GnssReading,
        time_s: f64,
    },
    /// Heading from the autopilot's AHRS, rad clockwise from north, and ATTITUDE's
    /// `time_boot_ms`, s.
    Heading {
        psi: f64,
        time_s: f64,
    },
    /// Attitude from the autopilot's AHRS (for initialisation).
    Attitude {
        roll: f64,
        pitch: f64,
        yaw: f64,
    },
    /// The autopilot's EKF origin.
    Origin(Geodetic),
    /// Pressure altitude (ISA, m up) stamped `raw_t` s on the autopilot's boot clock (the IMU's).
    Baro {
        raw_t: f64,
        alt_m: f64,
    },
    Heartbeat(AutopilotKind),
    /// The served autopilot's HEARTBEAT says it is armed (MAV_MODE_FLAG_SAFETY_ARMED) or not;
    /// after [`Input::Heartbeat`].
    Armed(bool),
    /// EXTENDED_SYS_STATE's `landed_state`.
    Landed(ap::MavLandedState),
}

/// A usable 3-D GNSS fix as the receiver reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GnssReading {
    pub pos: Geodetic,
    /// 1-σ accuracy, m (the receiver's, or the configured default when it reports none).
    pub h_acc: f64,
    pub v_acc: f64,
    /// Ground velocity in NED (vertical unknown: 0), m/s, when the receiver reports it.
    pub vel_n: Option<Vec3>,
    /// The receiver's 1-σ speed accuracy (GPS_RAW_INT `vel_acc`), m/s; None when it reports
    /// none: the velocity then only initialises, it is never fused.
    pub vel_acc: Option<f64>,
}

/// Counts of everything received, for the health line.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LinkStats {
    pub messages: u64,
    pub imu_messages: u64,
    pub gnss_messages: u64,
    /// Fixes without a 3-D fix or with unusable values.
    pub gnss_unusable: u64,
    pub ignored_messages: u64,
    pub from_other_systems: u64,
    /// Receiver velocities not fused: no (or a zero) accuracy, or an unknown course while moving.
    pub gnss_velocity_refused: u64,
    /// Messages of the configured barometer, and those refused (NaN, outside 300–1100 hPa).
    pub baro_messages: u64,
    pub baro_refused: u64,
    /// EXTENDED_SYS_STATE messages of the served autopilot (its landed state).
    pub landed_state_messages: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    pub imu_source: ImuSource,
    /// Rate the IMU is resampled to (the model's), Hz.
    pub imu_rate_hz: f64,
    /// Longest IMU gap bridged by interpolation, s.
    pub max_imu_gap_s: f64,
    /// Sensor-to-body rotation as roll, pitch, yaw in degrees (applied to the IMU).
    pub sensor_to_body_deg: [f64; 3],
    /// Only messages from this system id are used (0: the first autopilot heard).
    pub autopilot_system_id: u8,
    /// GNSS accuracy assumed when the receiver reports none, m (horizontal, vertical).
    pub default_h_acc_m: f64,
    pub default_v_acc_m: f64,
    /// Receiver speed accuracy assumed where GPS_RAW_INT reports none (`vel_acc` 0), m/s.
    /// None (the default): such a velocity is not fused, a guess could be smaller than the real
    /// error. ArduPilot SITL's simulated receiver reports none.
    pub default_vel_acc_m_s: Option<f64>,
    pub baro_source: BaroSource,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            imu_source: ImuSource::RawImu,
            imu_rate_hz: crate::mqn::window::RATE_HZ,
            max_imu_gap_s: 0.1,
            sensor_to_body_deg: [0.0; 3],
            autopilot_system_id: 0,
            default_h_acc_m: 3.0,
            default_v_acc_m: 5.0,
            default_vel_acc_m_s: None,
            baro_source: BaroSource::ScaledPressure,
        }
    }
}

impl Validate for InputConfig {
    fn check(&self, p: &mut Problems) {
        p.positive("imu_rate_hz", self.imu_rate_hz);
        p.positive("max_imu_gap_s", self.max_imu_gap_s);
        p.positive("default_h_acc_m", self.default_h_acc_m);
        p.positive("default_v_acc_m", self.default_v_acc_m);
        if let Some(v) = self.default_vel_acc_m_s {
            p.positive("default_vel_acc_m_s", v);
        }
        // Resampling at 2·10⁹ Hz hung the daemon (a fuzz finding).
        p.within("imu_rate_hz", self.imu_rate_hz, 1.0, 1000.0);
        p.within("max_imu_gap_s", self.max_imu_gap_s, 0.0, 10.0);
    }
}

/// Decodes the autopilot's messages.
#[derive(Debug, Clone)]
pub struct InputDecoder {
    cfg: InputConfig,
    resampler: Resampler,
    system_id: Option<u8>,
    last_imu_t: Option<f64>,
    stats: LinkStats,
}

impl InputDecoder {
    pub fn new(cfg: InputConfig) -> Self {
        let [r, p, y] = cfg.sensor_to_body_deg.map(f64::to_radians);
        let mount = crate::frames::Euler {
            roll: r,
            pitch: p,
            yaw: y,
        }
        .to_quat();
        Self {
            resampler: Resampler::new(cfg.imu_rate_hz, cfg.max_imu_gap_s, mount),
            cfg,
            system_id: (cfg.autopilot_system_id != 0).then_some(cfg.autopilot_system_id),
            last_imu_t: None,
            stats: LinkStats::default(),
        }
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }
    pub fn imu_stats(&self) -> &ResamplerStats {
        self.resampler.stats()
    }
    /// The timestamp of the last IMU message, s on the autopilot's clock.
    pub fn last_imu_time(&self) -> Option<f64> {
        self.last_imu_t
    }
    /// The system id of the autopilot served.
    pub fn system_id(&self) -> Option<u8> {
        self.system_id
    }

    /// Decode one message from system `sysid`, component `compid`.
    pub fn on_message(&mut self, sysid: u8, compid: u8, msg: &MavMessage) -> Vec<Input> {
        self.stats.messages += 1;
        let mut out = Vec::new();
        if let MavMessage::HEARTBEAT(h) = msg {
            if compid == ap::MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8 && self.system_id.is_none()
            {
                self.system_id = Some(sysid);
            }
            let kind = match h.autopilot {
                ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => AutopilotKind::ArduPilot,
                ap::MavAutopilot::MAV_AUTOPILOT_PX4 => AutopilotKind::Px4,
                _ => AutopilotKind::Other,
            };
            if Some(sysid) == self.system_id && kind != AutopilotKind::Other {
                out.push(Input::Heartbeat(kind));
                let armed = h
                    .base_mode
                    .contains(ap::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                out.push(Input::Armed(armed));
            }
            return out;
        }
        if self.system_id.is_some_and(|s| s != sysid) {
            self.stats.from_other_systems += 1;
            return out;
        }
        let imu = |t: f64, f: Vec3, w: Vec3, me: &mut Self, out: &mut Vec<Input>| {
            me.stats.imu_messages += 1;
            if t.is_finite() {
                me.last_imu_t = Some(t);
            }
            let mut samples = Vec::new();
            // A restart only resets the resampling here; the companion's clock maps it.
            me.resampler.push(t, f, w, &mut samples);
            if !samples.is_empty() {
                out.push(Input::Imu(samples));
            }
        };
        let baro = self.baro(msg);
        match (msg, self.cfg.imu_source) {
            (MavMessage::RAW_IMU(m), ImuSource::RawImu) => {
                let (f, w) = from_scaled_imu([m.xacc, m.yacc, m.zacc], [m.xgyro, m.ygyro, m.zgyro]);
                imu(m.time_usec as f64 * 1e-6, f, w, self, &mut out);
            }
            (MavMessage::SCALED_IMU(m), ImuSource::ScaledImu) => {
                let (f, w) = from_scaled_imu([m.xacc, m.yacc, m.zacc], [m.xgyro, m.ygyro, m.zgyro]);
                imu(m.time_boot_ms as f64 * 1e-3, f, w, self, &mut out);
            }
            (MavMessage::SCALED_IMU2(m), ImuSource::ScaledImu2) => {
                let (f, w) = from_scaled_imu([m.xacc, m.yacc, m.zacc], [m.xgyro, m.ygyro, m.zgyro]);
                imu(m.time_boot_ms as f64 * 1e-3, f, w, self, &mut out);
            }
            (MavMessage::SCALED_IMU3(m), ImuSource::ScaledImu3) => {
                let (f, w) = from_scaled_imu([m.xacc, m.yacc, m.zacc], [m.xgyro, m.ygyro, m.zgyro]);
                imu(m.time_boot_ms as f64 * 1e-3, f, w, self, &mut out);
            }
            (MavMessage::HIGHRES_IMU(m), ImuSource::HighresImu) => {
                let f = Vec3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64);
                let w = Vec3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64);
                imu(m.time_usec as f64 * 1e-6, f, w, self, &mut out);
            }
            (MavMessage::GPS_RAW_INT(m), _) => {
                self.stats.gnss_messages += 1;
                match self.fix(m) {
                    Some(fix) => out.push(Input::Gnss {
                        fix,
                        time_s: m.time_usec as f64 * 1e-6,
                    }),
                    None => self.stats.gnss_unusable += 1,
                }
            }
            (MavMessage::ATTITUDE(m), _) => {
                let (r, p, y) = (m.roll as f64, m.pitch as f64, m.yaw as f64);
                if r.is_finite() && p.is_finite() && y.is_finite() {
                    out.push(Input::Attitude {
                        roll: r,
                        pitch: p,
                        yaw: y,
                    });
                    out.push(Input::Heading {
                        psi: crate::frames::wrap_pi(y),
                        time_s: m.time_boot_ms as f64 * 1e-3,
                    });
                }
            }
            (MavMessage::GPS_GLOBAL_ORIGIN(m), _) => {
                let g = Geodetic::from_degrees(
                    m.latitude as f64 * 1e-7,
                    m.longitude as f64 * 1e-7,
                    m.altitude as f64 * 1e-3,
                );
                if g.lat.is_finite() && g.lat.abs() <= std::f64::consts::FRAC_PI_2 {
                    out.push(Input::Origin(g));
                } else {
                    self.stats.ignored_messages += 1;
                }
            }
            (MavMessage::EXTENDED_SYS_STATE(m), _) => {
                self.stats.landed_state_messages += 1;
                out.push(Input::Landed(m.landed_state));
            }
            // The configured barometer's message, handled below.
            _ if baro.is_some() => {}
            _ => self.stats.ignored_messages += 1,
        }
        // After the IMU samples of the same HIGHRES_IMU, so the clock has them.
        match baro {
            Some(Ok((raw_t, alt_m))) => out.push(Input::Baro { raw_t, alt_m }),
            Some(Err(why)) => {
                self.stats.baro_refused += 1;
                if self.stats.baro_refused.is_power_of_two() {
                    tracing::warn!(count = self.stats.baro_refused, "barometer refused: {why}");
                }
            }
            None => {}
        }
        out
    }

    /// The configured barometer's reading in `msg` as (boot-clock s, pressure altitude m), an
    /// error for a reading that no barometer can give, None for any other message (and for a
    /// HIGHRES_IMU whose pressure fields are not marked updated).
    fn baro(&mut self, msg: &MavMessage) -> Option<Result<(f64, f64), String>> {
        use ap::HighresImuUpdatedFlags as F;
        let (hpa, t_ms) = match (msg, self.cfg.baro_source) {
            (MavMessage::SCALED_PRESSURE(m), BaroSource::ScaledPressure) => {
                (m.press_abs, m.time_boot_ms)
            }
            (MavMessage::SCALED_PRESSURE2(m), BaroSource::ScaledPressure2) => {
                (m.press_abs, m.time_boot_ms)
            }
            (MavMessage::SCALED_PRESSURE3(m), BaroSource::ScaledPressure3) => {
                (m.press_abs, m.time_boot_ms)
            }
            (MavMessage::HIGHRES_IMU(m), BaroSource::HighresImu) => {
                let t = m.time_usec as f64 * 1e-6;
                return if m
                    .fields_updated
                    .contains(F::HIGHRES_IMU_UPDATED_ABS_PRESSURE)
                {
                    self.stats.baro_messages += 1;
                    Some(pressure_altitude(m.abs_pressure).map(|a| (t, a)))
                } else if m
                    .fields_updated
                    .contains(F::HIGHRES_IMU_UPDATED_PRESSURE_ALT)
                {
                    self.stats.baro_messages += 1;
                    let alt = m.pressure_alt as f64;
                    // The altitudes of the same pressure range.
                    let (lo, hi) = (
                        crate::earth::pressure_altitude_m(BARO_PRESSURE_RANGE_HPA.1),
                        crate::earth::pressure_altitude_m(BARO_PRESSURE_RANGE_HPA.0),
                    );
                    Some(if (lo..=hi).contains(&alt) {
                        Ok((t, alt))
                    } else {
                        Err(format!(
                            "HIGHRES_IMU pressure_alt {alt} m outside {lo:.0}..{hi:.0} m"
                        ))
                    })
                } else {
                    None
                };
            }
            _ => return None,
        };
        self.stats.baro_messages += 1;
        Some(pressure_altitude(hpa).map(|a| (t_ms as f64 * 1e-3, a)))
    }

    fn fix(&mut self, m: &ap::GPS_RAW_INT_DATA) -> Option<GnssReading> {
        if (m.fix_type as u8) < ap::GpsFixType::GPS_FIX_TYPE_3D_FIX as u8
            || (m.lat == 0 && m.lon == 0)
        {
            return None;
        }
        let g = Geodetic::from_degrees(
            m.lat as f64 * 1e-7,
            m.lon as f64 * 1e-7,
            m.alt as f64 * 1e-3,
        );
        if !(g.lat.abs() <= std::f64::consts::FRAC_PI_2 && g.lon.abs() <= std::f64::consts::PI) {
            return None;
        }
        // Accuracy: h_acc/v_acc (mm) when reported, else eph/epv (cm, HDOP-like), else defaults.
        let h_acc = if m.h_acc > 0 {
            m.h_acc as f64 * 1e-3
        } else if m.eph != u16::MAX && m.eph > 0 {
            m.eph as f64 * 1e-2
        } else {
            self.cfg.default_h_acc_m
        };
        let v_acc = if m.v_acc > 0 {
            m.v_acc as f64 * 1e-3
        } else if m.epv != u16::MAX && m.epv > 0 {
            m.epv as f64 * 1e-2
        } else {
            self.cfg.default_v_acc_m
        };
        // Ground speed (cm/s) and course over ground (cdeg); UINT16_MAX means unknown. At a
        // standstill the course is undefined (receivers send anything, or UINT16_MAX), and the
        // velocity is zero whatever it says.
        let vel_n = match (m.vel, m.cog) {
            (u16::MAX, _) => None,
            (0, _) => Some(Vec3::zeros()),
            (_, u16::MAX) => None,
            (v, c) => {
                let (v, c) = (v as f64 * 1e-2, (c as f64 * 1e-2).to_radians());
                Some(Vec3::new(v * c.cos(), v * c.sin(), 0.0))
            }
        };
        // A velocity is fused only with the receiver's own accuracy (mm/s; 0 is "absent"), or
        // one configured for a receiver that reports none.
        let vel_acc = (m.vel_acc > 0)
            .then_some(m.vel_acc as f64 * 1e-3)
            .or(self.cfg.default_vel_acc_m_s);
        let reported = m.vel != u16::MAX;
        if reported && (vel_n.is_none() || vel_acc.is_none()) {
            self.stats.gnss_velocity_refused += 1;
            if self.stats.gnss_velocity_refused.is_power_of_two() {
                tracing::warn!(
                    count = self.stats.gnss_velocity_refused,
                    vel_acc_mm_s = m.vel_acc,
                    cog_cdeg = m.cog,
                    "GNSS velocity not fused: no accuracy reported, or no course while moving"
                );
            }
        }
        Some(GnssReading {
            pos: g,
            h_acc,
            v_acc,
            vel_n,
            vel_acc: vel_n.and(vel_acc),
        })
    }
}

/// Pressure altitude of a static pressure, refused outside what a barometer on a vehicle reads.
fn pressure_altitude(hpa: f32) -> Result<f64, String> {
    let p = hpa as f64;
    let (lo, hi) = BARO_PRESSURE_RANGE_HPA;
    if (lo..=hi).contains(&p) {
        Ok(crate::earth::pressure_altitude_m(p))
    } else {
        Err(format!("pressure {p} hPa outside {lo}..{hi} hPa"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw_imu(t_us: u64, zacc: i16) -> MavMessage {
        MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
            time_usec: t_us,
            zacc,
            ..Default::default()
        })
    }

    fn gps(lat: f64, lon: f64, fix: ap::GpsFixType, h_acc_mm: u32) -> MavMessage {
        MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
            lat: (lat * 1e7) as i32,
            lon: (lon * 1e7) as i32,
            alt: 100_000,
            fix_type: fix,
            h_acc: h_acc_mm,
            vel: 500,
            cog: 9000,
            eph: u16::MAX,
            epv: u16::MAX,
            ..Default::default()
        })
    }

    fn autopilot_heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(ap::HEARTBEAT_DATA {
            autopilot: ap::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavtype: ap::MavType::MAV_TYPE_QUADROTOR,
            base_mode: ap::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        })
    }

    #[test]
    fn raw_imu_becomes_resampled_si_samples_and_gps_a_fix() {
        let mut d = InputDecoder::new(InputConfig::default());
        assert_eq!(
            d.on_message(1, 1, &autopilot_heartbeat()),
            vec![
                Input::Heartbeat(AutopilotKind::ArduPilot),
                Input::Armed(false)
            ]
        );
        assert_eq!(d.system_id(), Some(1));
        let mut n = 0;
        for k in 0..=100 {
            for i in d.on_message(1, 1, &raw_imu(5_000_000 + k * 10_000, -1000)) {
                if let Input::Imu(s) = i {
                    n += s.len();
                    assert!(s
                        .iter()
                        .all(|x| (x.f_b.z + crate::mavlink::imu_stream::G0).abs() < 1e-9));
                }
            }
        }
        assert_eq!(n, 121, "1 s at 120 Hz plus the first sample");
        let fix = d.on_message(
            1,
            1,
            &gps(32.77, 35.02, ap::GpsFixType::GPS_FIX_TYPE_3D_FIX, 1500),
        );
        match &fix[..] {
            [Input::Gnss { fix: f, .. }] => {
                assert!((f.pos.lat.to_degrees() - 32.77).abs() < 1e-7);
                assert!((f.h_acc - 1.5).abs() < 1e-12 && (f.v_acc - 5.0).abs() < 1e-12);
                // 5 m/s on a course of 90°: east.
                let v = f.vel_n.unwrap();
                assert!((v.x).abs() < 1e-9 && (v.y - 5.0).abs() < 1e-9, "{v:?}");
            }
            other => panic!("{other:?}"),
        }
        // No accuracy reported: the configured default.
        match &d.on_message(
            1,
            1,
            &gps(32.77, 35.02, ap::GpsFixType::GPS_FIX_TYPE_3D_FIX, 0),
        )[..]
        {
            [Input::Gnss { fix: f, .. }] => assert!((f.h_acc - 3.0).abs() < 1e-12, "{:?}", f),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn unusable_fixes_other_systems_and_unknown_messages_are_counted() {
        let mut d = InputDecoder::new(InputConfig::default());
        d.on_message(1, 1, &autopilot_heartbeat());
        d.on_message(1, 1, &raw_imu(1_000_000, -1000));
        assert!(d
            .on_message(
                1,
                1,
                &gps(32.77, 35.02, ap::GpsFixType::GPS_FIX_TYPE_2D_FIX, 1000)
            )
            .is_empty());
        assert!(d.on_message(2, 1, &raw_imu(1_010_000, -1000)).is_empty());
        let status = MavMessage::SYS_STATUS(Default::default());
        assert!(d.on_message(1, 1, &status).is_empty());
        let s = d.stats();
        assert_eq!(
            (s.gnss_unusable, s.from_other_systems, s.ignored_messages),
            (1, 1, 1),
            "{s:?}"
        );
    }

    #[test]
    fn the_configured_barometer_becomes_pressure_altitude_and_bad_readings_are_refused() {
        let mut d = InputDecoder::new(InputConfig::default());
        d.on_message(1, 1, &autopilot_heartbeat());
        let sp = |hpa: f32, ms: u32| {
            MavMessage::SCALED_PRESSURE(ap::SCALED_PRESSURE_DATA {
                time_boot_ms: ms,
                press_abs: hpa,
                ..Default::default()
            })
        };
        // ISA: 1013.25 hPa at 0 m, 898.76 hPa at 1000 m (ICAO Doc 7488).
        assert_eq!(
            d.on_message(1, 1, &sp(1013.25, 1500)),
            vec![Input::Baro {
                raw_t: 1.5,
                alt_m: 0.0
            }]
        );
        match &d.on_message(1, 1, &sp(898.76, 1600))[..] {
            [Input::Baro { alt_m, .. }] => assert!((alt_m - 1000.0).abs() < 0.5, "{alt_m}"),
            other => panic!("{other:?}"),
        }
        for bad in [f32::NAN, 299.9, 1100.1, f32::INFINITY] {
            assert!(d.on_message(1, 1, &sp(bad, 1700)).is_empty(), "{bad}");
        }
        // The other barometers are not mixed in.
        let other = MavMessage::SCALED_PRESSURE2(ap::SCALED_PRESSURE2_DATA {
            press_abs: 1000.0,
            ..Default::default()
        });
        assert!(d.on_message(1, 1, &other).is_empty());
        let s = d.stats();
        assert_eq!(
            (s.baro_messages, s.baro_refused, s.ignored_messages),
            (6, 4, 1)
        );
    }

    #[test]
    fn px4s_pressure_is_taken_only_where_fields_updated_marks_it() {
        use ap::HighresImuUpdatedFlags as F;
        let mut d = InputDecoder::new(InputConfig {
            imu_source: ImuSource::HighresImu,
            baro_source: BaroSource::HighresImu,
            ..InputConfig::default()
        });
        let h = |flags: F, p: f32, alt: f32| {
            MavMessage::HIGHRES_IMU(ap::HIGHRES_IMU_DATA {
                time_usec: 2_000_000,
                zacc: -9.8,
                abs_pressure: p,
                pressure_alt: alt,
                fields_updated: F::HIGHRES_IMU_UPDATED_ZACC | flags,
                ..Default::default()
            })
        };
        let baro = |v: Vec<Input>| -> Vec<f64> {
            v.into_iter()
                .filter_map(|i| match i {
                    Input::Baro { alt_m, .. } => Some(alt_m),
                    _ => None,
                })
                .collect()
        };
        // Not marked: a stale value, ignored.
        assert!(baro(d.on_message(1, 1, &h(F::empty(), 898.76, 5.0))).is_empty());
        let a = baro(d.on_message(1, 1, &h(F::HIGHRES_IMU_UPDATED_ABS_PRESSURE, 898.76, 5.0)));
        assert!(a.len() == 1 && (a[0] - 1000.0).abs() < 0.5, "{a:?}");
        let a = baro(d.on_message(1, 1, &h(F::HIGHRES_IMU_UPDATED_PRESSURE_ALT, 0.0, 321.0)));
        assert_eq!(a, vec![321.0f32 as f64]);
        assert!(
            baro(d.on_message(1, 1, &h(F::HIGHRES_IMU_UPDATED_PRESSURE_ALT, 0.0, 2e4))).is_empty()
        );
        assert_eq!(d.stats().baro_refused, 1);
    }

    #[test]
    fn receiver_velocity_needs_its_accuracy_and_a_standstill_has_no_course() {
        let mut d = InputDecoder::new(InputConfig::default());
        d.on_message(1, 1, &autopilot_heartbeat());
        let fix = |vel: u16, cog: u16, vel_acc: u32| {
            let mut m = gps(32.77, 35.02, ap::GpsFixType::GPS_FIX_TYPE_3D_FIX, 1500);
            if let MavMessage::GPS_RAW_INT(g) = &mut m {
                (g.vel, g.cog, g.vel_acc) = (vel, cog, vel_acc);
            }
            m
        };
        let read = |d: &mut InputDecoder, m| match &d.on_message(1, 1, &m)[..] {
            [Input::Gnss { fix: g, .. }] => (g.vel_n, g.vel_acc),
            other => panic!("{other:?}"),
        };
        // 3 m/s on 180°, 0.2 m/s accuracy: south.
        let (v, acc) = read(&mut d, fix(300, 18000, 200));
        assert!((v.unwrap() - Vec3::new(-3.0, 0.0, 0.0)).norm() < 1e-9 && acc == Some(0.2));
        // Standing still with an unknown course: zero, with its accuracy.
        assert_eq!(
            read(&mut d, fix(0, u16::MAX, 100)),
            (Some(Vec3::zeros()), Some(0.1))
        );
        // No accuracy (0 = absent): initialises, never fused; moving without a course: nothing.
        assert_eq!(read(&mut d, fix(300, 9000, 0)).1, None);
        assert_eq!(read(&mut d, fix(300, u16::MAX, 200)), (None, None));
        // Not reported at all: not a refusal.
        assert_eq!(read(&mut d, fix(u16::MAX, u16::MAX, 0)), (None, None));
        assert_eq!(d.stats().gnss_velocity_refused, 2);
        // With an accuracy configured for a receiver that reports none: that one, and the
        // receiver's own where it reports it.
        let mut d = InputDecoder::new(InputConfig {
            default_vel_acc_m_s: Some(0.5),
            ..InputConfig::default()
        });
        d.on_message(1, 1, &autopilot_heartbeat());
        assert_eq!(read(&mut d, fix(300, 9000, 0)).1, Some(0.5));
        assert_eq!(read(&mut d, fix(300, 9000, 200)).1, Some(0.2));
        assert_eq!(d.stats().gnss_velocity_refused, 0);
    }

    #[test]
    fn the_armed_flag_and_the_landed_state_are_passed_on() {
        let mut d = InputDecoder::new(InputConfig::default());
        let mut hb = autopilot_heartbeat();
        if let MavMessage::HEARTBEAT(h) = &mut hb {
            h.base_mode |= ap::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        assert_eq!(
            d.on_message(1, 1, &hb),
            vec![
                Input::Heartbeat(AutopilotKind::ArduPilot),
                Input::Armed(true)
            ]
        );
        let state = |landed_state| {
            MavMessage::EXTENDED_SYS_STATE(ap::EXTENDED_SYS_STATE_DATA {
                vtol_state: ap::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state,
            })
        };
        let l = ap::MavLandedState::MAV_LANDED_STATE_IN_AIR;
        assert_eq!(d.on_message(1, 1, &state(l)), vec![Input::Landed(l)]);
        // Another system's: not ours.
        assert!(d.on_message(2, 1, &state(l)).is_empty());
        assert!(d.on_message(2, 1, &hb).is_empty());
        let s = d.stats();
        assert_eq!((s.landed_state_messages, s.from_other_systems), (1, 1));
    }

    #[test]
    fn an_autopilot_reboot_restarts_the_imu_stream() {
        let mut d = InputDecoder::new(InputConfig::default());
        d.on_message(1, 1, &raw_imu(90_000_000, -1000));
        d.on_message(1, 1, &raw_imu(90_010_000, -1000));
        d.on_message(1, 1, &raw_imu(100_000, -1000));
        assert_eq!(d.imu_stats().clock_restarts, 1);
    }
}
