//! The autopilot's side of the decoder's scalings (RAW_IMU, SCALED_IMU, GPS_RAW_INT,
//! SCALED_PRESSURE): what the
//! simulated autopilot sends, the inverse of [`mqnav::mavlink::decode`] and
//! [`mqnav::mavlink::imu_stream::from_scaled_imu`].

use mavlink::dialects::ardupilotmega::{self as ap, MavMessage};
use mqnav::frames::Vec3;
use mqnav::mavlink::decode::GnssReading;
use mqnav::mavlink::imu_stream::G0;

/// The inverse of [`mqnav::mavlink::imu_stream::from_scaled_imu`], rounded and saturated to i16
/// (milli-g, milli-rad/s).
pub fn to_scaled_imu(f_b: &Vec3, w_b: &Vec3) -> ([i16; 3], [i16; 3]) {
    let q = |v: f64| (v * 1000.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
    let a = f_b / G0;
    ([q(a.x), q(a.y), q(a.z)], [q(w_b.x), q(w_b.y), q(w_b.z)])
}

/// RAW_IMU as ArduPilot sends it (body FRD, SI in), the inverse of the decoder's scaling.
pub fn raw_imu(time_usec: u64, f_b: &Vec3, w_b: &Vec3) -> MavMessage {
    let ([xacc, yacc, zacc], [xgyro, ygyro, zgyro]) = to_scaled_imu(f_b, w_b);
    MavMessage::RAW_IMU(ap::RAW_IMU_DATA {
        time_usec,
        xacc,
        yacc,
        zacc,
        xgyro,
        ygyro,
        zgyro,
        ..Default::default()
    })
}

/// SCALED_IMU (ArduPilot's milli-g and milli-rad/s, `time_boot_ms`).
pub fn scaled_imu(time_boot_ms: u32, f_b: &Vec3, w_b: &Vec3) -> MavMessage {
    let ([xacc, yacc, zacc], [xgyro, ygyro, zgyro]) = to_scaled_imu(f_b, w_b);
    MavMessage::SCALED_IMU(ap::SCALED_IMU_DATA {
        time_boot_ms,
        xacc,
        yacc,
        zacc,
        xgyro,
        ygyro,
        zgyro,
        ..Default::default()
    })
}

/// HIGHRES_IMU as PX4 sends it (SI floats, the updated fields marked).
pub fn highres_imu(time_usec: u64, f_b: &Vec3, w_b: &Vec3) -> MavMessage {
    use ap::HighresImuUpdatedFlags as F;
    MavMessage::HIGHRES_IMU(ap::HIGHRES_IMU_DATA {
        time_usec,
        xacc: f_b.x as f32,
        yacc: f_b.y as f32,
        zacc: f_b.z as f32,
        xgyro: w_b.x as f32,
        ygyro: w_b.y as f32,
        zgyro: w_b.z as f32,
        fields_updated: F::HIGHRES_IMU_UPDATED_XACC
            | F::HIGHRES_IMU_UPDATED_YACC
            | F::HIGHRES_IMU_UPDATED_ZACC
            | F::HIGHRES_IMU_UPDATED_XGYRO
            | F::HIGHRES_IMU_UPDATED_YGYRO
            | F::HIGHRES_IMU_UPDATED_ZGYRO,
        ..Default::default()
    })
}

/// GPS_RAW_INT for a 3-D fix as a receiver reports it, the inverse of the decoder: h_acc/v_acc
/// in mm, eph/epv as the 1-σ in cm (what decoders without h_acc fall back to), ground speed and
/// course from the velocity (unknown: UINT16_MAX), its accuracy in mm/s (none: 0).
pub fn gps_raw_int(time_usec: u64, r: &GnssReading) -> MavMessage {
    let cm16 = |m: f64| (m * 100.0).round().clamp(0.0, u16::MAX as f64 - 1.0) as u16;
    let (vel, cog) = match r.vel_n {
        Some(v) => (
            cm16(v.xy().norm()),
            ((v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u32 % 36000) as u16,
        ),
        None => (u16::MAX, u16::MAX),
    };
    let mm = |m: f64| (m * 1000.0).round().clamp(0.0, u32::MAX as f64) as u32;
    let alt = (r.pos.h * 1e3).round() as i32;
    MavMessage::GPS_RAW_INT(ap::GPS_RAW_INT_DATA {
        time_usec,
        lat: (r.pos.lat.to_degrees() * 1e7).round() as i32,
        lon: (r.pos.lon.to_degrees() * 1e7).round() as i32,
        alt,
        eph: cm16(r.h_acc),
        epv: cm16(r.v_acc),
        vel,
        cog,
        fix_type: ap::GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: 12,
        alt_ellipsoid: alt,
        h_acc: mm(r.h_acc),
        v_acc: mm(r.v_acc),
        vel_acc: r.vel_acc.map_or(0, mm),
        ..Default::default()
    })
}

/// SCALED_PRESSURE as ArduPilot sends its primary barometer: the ISA static pressure of a pressure
/// altitude (m), the inverse of the decoder's [`mqnav::earth::pressure_altitude_m`].
pub fn scaled_pressure(time_boot_ms: u32, alt_m: f64) -> MavMessage {
    MavMessage::SCALED_PRESSURE(ap::SCALED_PRESSURE_DATA {
        time_boot_ms,
        press_abs: mqnav::earth::isa_pressure_hpa(alt_m) as f32,
        temperature: 2500,
        ..Default::default()
    })
}

/// HIGHRES_IMU with PX4's barometer: `abs_pressure` and `pressure_alt` marked updated.
pub fn highres_imu_with_pressure(time_usec: u64, f_b: &Vec3, w_b: &Vec3, alt_m: f64) -> MavMessage {
    use ap::HighresImuUpdatedFlags as F;
    let mut msg = highres_imu(time_usec, f_b, w_b);
    if let MavMessage::HIGHRES_IMU(m) = &mut msg {
        m.abs_pressure = mqnav::earth::isa_pressure_hpa(alt_m) as f32;
        m.pressure_alt = alt_m as f32;
        m.fields_updated |=
            F::HIGHRES_IMU_UPDATED_ABS_PRESSURE | F::HIGHRES_IMU_UPDATED_PRESSURE_ALT;
    }
    msg
}
