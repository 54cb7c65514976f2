//! Offline evaluation of PROTOCOL.md's scenarios on recorded flights: drives the same estimator
//! types as the daemon, over dataset paths, IMUs and GNSS noise draws, and scores the result
//! against the reference.

pub mod metrics;
pub mod plot;
pub mod report;

use crate::config::EstimatorConfig;
use crate::dataset::{FlightPath, ImuStream};
use crate::earth::Origin;
use crate::ekf::{Ekf, FilterStats};
use crate::frames::{Euler, Vec3};
use crate::gnss::{self, GnssFix};
use crate::ins::NavState;
use metrics::ErrorStats;

/// PROTOCOL.md's scenarios (S3–S6 come with the network).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Scenario {
    /// S1: GNSS at 1 Hz for the whole path.
    InsGnss,
    /// S2: pure inertial from t0.
    Ins,
}

impl Scenario {
    pub const ALL: [Scenario; 2] = [Scenario::InsGnss, Scenario::Ins];

    pub fn id(self) -> &'static str {
        match self {
            Scenario::InsGnss => "S1",
            Scenario::Ins => "S2",
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Scenario::InsGnss => "ins-gnss",
            Scenario::Ins => "ins",
        }
    }
    /// Whether the scenario uses simulated GNSS (and is therefore run for several noise draws).
    pub fn uses_gnss(self) -> bool {
        matches!(self, Scenario::InsGnss)
    }
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|x| x.id().eq_ignore_ascii_case(s) || x.name() == s)
    }
}

/// One point of an estimated track, at a reference sample time.
#[derive(Debug, Clone, Copy)]
pub struct TrackPoint {
    pub t: f64,
    pub reference: Vec3,
    pub estimate: Vec3,
}

/// Result of one scenario on one path, IMU and draw.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub errors: ErrorStats,
    pub filter: FilterStats,
    /// Kept only when asked for (for plots).
    pub track: Vec<TrackPoint>,
    pub fixes: Vec<GnssFix>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{path} IMU {imu}: {msg}")]
    Unusable { path: String, imu: u32, msg: String },
}

/// The protocol's initial state: index of the first IMU sample used and the state at its time.
///
/// t0 is the first reference sample inside the IMU's span. Position and velocity (central
/// differences) come from the reference; attitude from the reference roll/pitch/heading where the
/// dataset has them, otherwise roll/pitch by accelerometer levelling over the first 0.5 s and
/// heading from the reference course.
pub fn initial_state(
    path: &FlightPath,
    imu: &ImuStream,
    origin: &Origin,
) -> Result<(usize, NavState), EvalError> {
    let bad = |msg: &str| EvalError::Unusable {
        path: path.name.clone(),
        imu: imu.id,
        msg: msg.to_string(),
    };
    let (first, last) = match (imu.samples.first(), imu.samples.last()) {
        (Some(a), Some(b)) => (a.t, b.t),
        _ => return Err(bad("no IMU samples")),
    };
    let r = &path.reference;
    let i0 = r
        .iter()
        .position(|s| s.t >= first - 1e-6)
        .ok_or_else(|| bad("reference ends before the IMU starts"))?;
    if r.len() < i0 + 3 || r[i0].t > last {
        return Err(bad("reference and IMU do not overlap"));
    }
    let t0 = r[i0].t;
    let k0 = imu.samples.partition_point(|s| s.t < t0 - 1e-6);
    let (a, b) = if i0 > 0 {
        (&r[i0 - 1], &r[i0 + 1])
    } else {
        (&r[i0], &r[i0 + 1])
    };
    let v_n = (b.p_n - a.p_n) / (b.t - a.t);
    let att = match r[i0].att {
        Some(e) => e,
        None => {
            let n = ((0.5 * crate::dataset::IMU_RATE_HZ) as usize).max(1);
            let f: Vec3 = imu.samples[k0..]
                .iter()
                .take(n)
                .map(|s| s.f_b)
                .sum::<Vec3>()
                / n as f64;
            // Levelling (Groves eq. 5.101): f_b ≈ −C_n^b g at rest.
            let roll = (-f.y).atan2(-f.z);
            let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
            let d = r[(i0 + 10).min(r.len() - 1)].p_n - r[i0].p_n;
            let yaw = if d.xy().norm() > 0.05 {
                d.y.atan2(d.x)
            } else {
                v_n.y.atan2(v_n.x)
            };
            Euler { roll, pitch, yaw }
        }
    };
    let state = NavState {
        t: imu.samples[k0].t,
        pos: origin.to_geodetic(&r[i0].p_n),
        v_n,
        q: att.to_quat(),
        b_a: Vec3::zeros(),
        b_g: Vec3::zeros(),
    };
    Ok((k0, state))
}

/// Run one scenario on one path and IMU with GNSS draw `draw`.
pub fn run(
    scenario: Scenario,
    path: &FlightPath,
    imu: &ImuStream,
    draw: u32,
    cfg: &EstimatorConfig,
    keep_track: bool,
) -> Result<RunOutput, EvalError> {
    let origin = Origin::protocol_default();
    let (k0, init) = initial_state(path, imu, &origin)?;
    let mut ekf = Ekf::new(init, &cfg.initial_sigma(), cfg.imu.process_noise());
    let samples = &imu.samples[k0..];
    let t_end = samples
        .last()
        .map_or(init.t, |s| s.t)
        .min(path.reference.last().map_or(init.t, |s| s.t));
    let fixes = if scenario.uses_gnss() {
        gnss::simulate(&cfg.gnss.simulation, path, imu.id, draw, init.t, t_end)
    } else {
        Vec::new()
    };
    let mut aiding = cfg.gnss_aiding();
    let mut next_fix = 0;
    let refs = &path.reference;
    let mut next_ref = refs.partition_point(|s| s.t < init.t - 1e-6);
    let mut errors = ErrorStats::default();
    let mut track = Vec::new();
    let mut prev: Option<(f64, Vec3)> = None;
    for s in samples {
        if s.t > t_end + 1e-9 {
            break;
        }
        // Bad samples are refused and counted by the filter; the run goes on.
        let _ = ekf.propagate(s);
        while next_fix < fixes.len() && fixes[next_fix].t <= s.t + 1e-9 {
            aiding.update(&mut ekf, &origin, &fixes[next_fix]);
            next_fix += 1;
        }
        let p = origin.to_ned(&ekf.state().pos);
        // Score at reference sample times, interpolating between the IMU epochs around them.
        while next_ref < refs.len() && refs[next_ref].t <= s.t + 1e-9 {
            let rt = refs[next_ref].t;
            let est = match prev {
                Some((tp, pp)) if rt < s.t && s.t > tp => pp + (p - pp) * ((rt - tp) / (s.t - tp)),
                _ => p,
            };
            let e = est - refs[next_ref].p_n;
            errors.add(&e);
            if keep_track {
                track.push(TrackPoint {
                    t: rt,
                    reference: refs[next_ref].p_n,
                    estimate: est,
                });
            }
            next_ref += 1;
        }
        prev = Some((s.t, p));
    }
    Ok(RunOutput {
        errors,
        filter: *ekf.stats(),
        track,
        fixes,
    })
}
