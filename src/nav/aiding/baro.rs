//! Barometric altitude aiding: the sample type the filter consumes.
//!
//! A barometer measures pressure altitude (ISA, [`crate::earth::pressure_altitude_m`]), which
//! differs from the geodetic height by the weather and the sensor's own drift; the filter will
//! carry that difference as a bias state.

/// One barometer reading on the IMU clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaroSample {
    /// Seconds, on the same clock as the IMU samples.
    pub t: f64,
    /// Pressure altitude, m (up).
    pub alt_m: f64,
}
