//! WGS-84 Earth model: curvature radii, normal gravity, earth and transport rates, and the exact
//! conversion between geodetic coordinates and the NED tangent plane about an [`Origin`].
//! Equations from Groves, "Principles of GNSS, Inertial, and Multisensor Integrated Navigation
//! Systems", 2nd ed. (2013), chapter 2.

use crate::frames::Vec3;

/// Semi-major axis, m (Groves eq. 2.76 ff.).
pub const A: f64 = 6_378_137.0;
/// Flattening.
pub const F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared.
pub const E2: f64 = F * (2.0 - F);
/// Earth rotation rate, rad/s.
pub const OMEGA_IE: f64 = 7.292_115e-5;
/// Gravitational constant GM, m³/s².
pub const MU: f64 = 3.986_004_418e14;

/// Geodetic position: latitude and longitude in radians, ellipsoidal height in metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Geodetic {
    pub lat: f64,
    pub lon: f64,
    pub h: f64,
}

impl Geodetic {
    pub fn from_degrees(lat_deg: f64, lon_deg: f64, h: f64) -> Self {
        Self {
            lat: lat_deg.to_radians(),
            lon: lon_deg.to_radians(),
            h,
        }
    }
}

/// Meridian radius R_N and transverse radius R_E of curvature (Groves eqs. 2.105, 2.106).
#[inline]
pub fn radii(lat: f64) -> (f64, f64) {
    let s = lat.sin();
    let d = 1.0 - E2 * s * s;
    let r_e = A / d.sqrt();
    let r_n = A * (1.0 - E2) / (d * d.sqrt());
    (r_n, r_e)
}

/// Magnitude of normal gravity (down) at latitude and height: Somigliana's model (Groves eq. 2.134)
/// with the second-order height correction (Groves eq. 2.139).
#[inline]
pub fn gravity(lat: f64, h: f64) -> f64 {
    let s2 = lat.sin().powi(2);
    let g0 = 9.780_325_335_9 * (1.0 + 0.001_931_853 * s2) / (1.0 - E2 * s2).sqrt();
    let b = A * (1.0 - F);
    let m = OMEGA_IE * OMEGA_IE * A * A * b / MU;
    g0 * (1.0 - 2.0 / A * (1.0 + F + m - 2.0 * F * s2) * h + 3.0 * h * h / (A * A))
}

/// Earth rate resolved in NED, ω_ie^n (Groves eq. 5.41).
#[inline]
pub fn earth_rate_n(lat: f64) -> Vec3 {
    Vec3::new(OMEGA_IE * lat.cos(), 0.0, -OMEGA_IE * lat.sin())
}

/// Transport rate ω_en^n of the NED frame over the ellipsoid (Groves eq. 5.44).
#[inline]
pub fn transport_rate_n(lat: f64, h: f64, v_n: &Vec3) -> Vec3 {
    let (r_n, r_e) = radii(lat);
    Vec3::new(
        v_n.y / (r_e + h),
        -v_n.x / (r_n + h),
        -v_n.y * lat.tan() / (r_e + h),
    )
}

/// Geodetic → ECEF (Groves eq. 2.112).
pub fn ecef_from_geodetic(g: &Geodetic) -> Vec3 {
    let (_, r_e) = radii(g.lat);
    let (sl, cl) = g.lat.sin_cos();
    let (so, co) = g.lon.sin_cos();
    Vec3::new(
        (r_e + g.h) * cl * co,
        (r_e + g.h) * cl * so,
        ((1.0 - E2) * r_e + g.h) * sl,
    )
}

/// ECEF → geodetic, iterated to machine precision (Groves eq. 2.113 solved by fixed point).
pub fn geodetic_from_ecef(r: &Vec3) -> Geodetic {
    let p = (r.x * r.x + r.y * r.y).sqrt();
    let lon = r.y.atan2(r.x);
    let mut lat = r.z.atan2(p * (1.0 - E2));
    let mut h = 0.0;
    for _ in 0..8 {
        let (_, r_e) = radii(lat);
        h = p / lat.cos() - r_e;
        lat = r.z.atan2(p * (1.0 - E2 * r_e / (r_e + h)));
    }
    Geodetic { lat, lon, h }
}

/// The geodetic origin of a local NED tangent plane. Datasets and the autopilot's EKF origin give
/// positions as NED metres about such an origin; the INS keeps geodetic position internally.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Origin {
    pub geo: Geodetic,
    ecef: Vec3,
    /// Rows: N, E, D unit vectors in ECEF (C_e^n, Groves eq. 2.150).
    c_en: nalgebra::Matrix3<f64>,
}

impl Origin {
    pub fn new(geo: Geodetic) -> Self {
        let (sl, cl) = geo.lat.sin_cos();
        let (so, co) = geo.lon.sin_cos();
        #[rustfmt::skip]
        let c_en = nalgebra::Matrix3::new(
            -sl * co, -sl * so,  cl,
            -so,       co,       0.0,
            -cl * co, -cl * so, -sl,
        );
        Self {
            geo,
            ecef: ecef_from_geodetic(&geo),
            c_en,
        }
    }

    /// The protocol's default origin (PROTOCOL.md: 32.77° N, 35.02° E, 0 m).
    pub fn protocol_default() -> Self {
        Self::new(Geodetic::from_degrees(32.77, 35.02, 0.0))
    }

    /// NED metres in the tangent plane → geodetic (exact).
    pub fn to_geodetic(&self, p_ned: &Vec3) -> Geodetic {
        geodetic_from_ecef(&(self.ecef + self.c_en.transpose() * p_ned))
    }

    /// Geodetic → NED metres in the tangent plane (exact).
    pub fn to_ned(&self, g: &Geodetic) -> Vec3 {
        self.c_en * (ecef_from_geodetic(g) - self.ecef)
    }
}

/// Difference a − b of two nearby geodetic positions as NED metres in the local-level frame at b
/// (first order in the difference, which is what the error state δp is).
#[inline]
pub fn local_delta_ned(a: &Geodetic, b: &Geodetic) -> Vec3 {
    let (r_n, r_e) = radii(b.lat);
    Vec3::new(
        (a.lat - b.lat) * (r_n + b.h),
        crate::frames::wrap_pi(a.lon - b.lon) * (r_e + b.h) * b.lat.cos(),
        -(a.h - b.h),
    )
}

/// b displaced by the small local NED offset d (the inverse of [`local_delta_ned`]).
#[inline]
pub fn displace(b: &Geodetic, d: &Vec3) -> Geodetic {
    let (r_n, r_e) = radii(b.lat);
    Geodetic {
        lat: b.lat + d.x / (r_n + b.h),
        lon: b.lon + d.y / ((r_e + b.h) * b.lat.cos()),
        h: b.h - d.z,
    }
}

/// Sea-level pressure of the International Standard Atmosphere, hPa.
pub const ISA_P0_HPA: f64 = 1013.25;

/// Pressure altitude, m, of a static pressure in hPa: the ISA troposphere (ICAO Doc 7488,
/// h = T0/L·(1 − (p/p0)^(R·L/g0)), T0 = 288.15 K, L = 0.0065 K/m, exponent 0.190263), valid below
/// 11 km. A barometer's altitude differs from the geodetic height by the weather and its own bias,
/// which the filter estimates.
pub fn pressure_altitude_m(p_hpa: f64) -> f64 {
    44_330.77 * (1.0 - (p_hpa / ISA_P0_HPA).powf(0.190_263))
}

/// The inverse of [`pressure_altitude_m`]: the ISA pressure at an altitude, hPa (for simulation).
pub fn isa_pressure_hpa(alt_m: f64) -> f64 {
    ISA_P0_HPA * (1.0 - alt_m / 44_330.77).powf(1.0 / 0.190_263)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_matches_published_values() {
        // WGS-84 normal gravity: 9.7803253359 at the equator, 9.8321849378 at the poles.
        assert!((gravity(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        assert!((gravity(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-6);
        // Free-air gradient ≈ −3.086e-6 s⁻² at mid latitudes.
        let grad = (gravity(0.6, 1000.0) - gravity(0.6, 0.0)) / 1000.0;
        assert!((grad + 3.086e-6).abs() < 0.01e-6, "{grad}");
    }

    #[test]
    fn radii_at_equator_and_pole() {
        let (rn, re) = radii(0.0);
        assert!((re - A).abs() < 1e-6);
        assert!((rn - A * (1.0 - E2)).abs() < 1e-6);
        let (rn, re) = radii(std::f64::consts::FRAC_PI_2);
        assert!((rn - re).abs() < 1e-6); // both equal a/sqrt(1−e²) at the pole
    }

    #[test]
    fn ecef_round_trip_and_tangent_plane() {
        let o = Origin::protocol_default();
        for p in [
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(3000.0, -4000.0, -150.0),
            Vec3::new(-10.0, 5.0, 2.0),
        ] {
            let g = o.to_geodetic(&p);
            let back = o.to_ned(&g);
            assert!((back - p).norm() < 1e-6, "{p} -> {back}");
        }
        // 1 km north is about 1 km / (R_N) radians of latitude, and the tangent plane drops below
        // the ellipsoid by d²/(2R) ≈ 7.8 cm: the height of the NED point is +7.8 cm.
        let g = o.to_geodetic(&Vec3::new(1000.0, 0.0, 0.0));
        let (rn, _) = radii(o.geo.lat);
        assert!(((g.lat - o.geo.lat) * rn - 1000.0).abs() < 0.05);
        assert!(
            (g.h - 1000.0f64.powi(2) / (2.0 * rn)).abs() < 0.005,
            "{}",
            g.h
        );
    }

    #[test]
    fn local_delta_inverts_displace() {
        let b = Geodetic::from_degrees(32.77, 35.02, 12.0);
        let d = Vec3::new(3.0, -7.0, 1.5);
        let a = displace(&b, &d);
        assert!((local_delta_ned(&a, &b) - d).norm() < 1e-9);
    }

    /// The ICAO standard atmosphere's table (Doc 7488): 898.746 hPa at 1 km, 794.952 hPa at 2 km,
    /// 701.085 hPa at 3 km, 1013.25 hPa at 0 m; the inverse returns the altitude.
    #[test]
    fn pressure_altitude_matches_the_standard_atmosphere_table() {
        for (p, h) in [
            (1013.25, 0.0),
            (898.746, 1000.0),
            (794.952, 2000.0),
            (701.085, 3000.0),
        ] {
            assert!(
                (pressure_altitude_m(p) - h).abs() < 0.1,
                "{p} hPa → {}",
                pressure_altitude_m(p)
            );
            assert!((pressure_altitude_m(isa_pressure_hpa(h)) - h).abs() < 1e-6);
        }
    }
}
