//! Joining the paths into one continuous flight (see the module above: `continuous` or `teleport`).

use super::*;
use mqnav::eval::gnss_sim;

/// Length of the synthesised manoeuvre between two paths (`continuous` joins), s.
pub const BRIDGE_S: f64 = 3.0;

/// Several recordings as one flight (module docs), and each path's segment (start, duration),
/// seconds after the flight's start (a segment includes the bridge that leads into it).
/// `parts` must be non-empty.
pub fn concat(parts: &[Recording], joins: Joins) -> (Recording, Vec<(f64, f64)>) {
    let dt = 1.0 / parts[0].rate_hz();
    let origin = mqnav::earth::Origin::protocol_default();
    let g = mqnav::earth::gravity(origin.geo.lat, origin.geo.h);
    let mut out = parts[0].clone();
    out.path = format!("soak of {} paths", parts.len());
    out.samples.clear();
    out.attitude.clear();
    out.reference.clear();
    out.fixes.clear();
    let t_start = parts[0].t0;
    let mut spans = Vec::new();
    let mut cursor = parts[0].t0;
    // The previous path's end: time, position, velocity, attitude (as sent), in the flight's frame.
    let mut prev: Option<(f64, Vec3, Vec3, Euler)> = None;
    for (k, p) in parts.iter().enumerate() {
        let start_att = p.attitude.first().copied().unwrap_or_default();
        let start_pos = p.position(p.t0).unwrap_or_else(Vec3::zeros);
        let start_vel = p.velocity(p.t0).unwrap_or_else(Vec3::zeros);
        let mut seg_start = cursor;
        let (rot, from, to) = match (joins, prev) {
            (Joins::Continuous, Some((t_a, p1, v1, att1))) => {
                // Rotate the next path to the heading the last one ended with, and place its
                // start where a smooth manoeuvre of BRIDGE_S from the last end takes it.
                let rot = wrap_pi(att1.yaw - start_att.yaw);
                let (c, s) = (rot.cos(), rot.sin());
                let v2 = Vec3::new(
                    c * start_vel.x - s * start_vel.y,
                    s * start_vel.x + c * start_vel.y,
                    start_vel.z,
                );
                let p2 = p1 + (v1 + v2) * (0.5 * BRIDGE_S);
                let att2 = Euler {
                    yaw: wrap_pi(start_att.yaw + rot),
                    ..start_att
                };
                let seed = format!("mqnav-sitl/soak-bridge/{k}");
                let h_acc = p.fixes.first().map_or(3.0, |f| f.h_acc);
                let v_acc = p.fixes.first().map_or(5.0, |f| f.v_acc);
                bridge(
                    &mut out,
                    (t_a, p1, v1, att1),
                    (p2, v2, att2),
                    g,
                    &seed,
                    (h_acc, v_acc),
                );
                seg_start = t_a + dt;
                cursor = t_a + BRIDGE_S;
                (rot, start_pos, p2)
            }
            _ => (0.0, Vec3::zeros(), Vec3::zeros()),
        };
        let off = cursor - p.t0;
        let (c, s) = (rot.cos(), rot.sin());
        let rotate = |d: Vec3| Vec3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z);
        let tf = |v: Vec3| rotate(v - from) + to;
        out.samples.extend(p.samples.iter().map(|x| {
            let mut x = *x;
            x.t += off;
            x
        }));
        out.attitude.extend(p.attitude.iter().map(|a| {
            let mut a = *a;
            a.yaw = wrap_pi(a.yaw + rot);
            a
        }));
        // The reference inside [t0, t_end], with exact samples at both ends so that nothing is
        // interpolated across a join.
        let mut refs: Vec<RefSample> = Vec::new();
        let at = |t: f64| {
            p.position(t).map(|x| RefSample {
                t,
                p_n: x,
                att: None,
            })
        };
        refs.extend(at(p.t0));
        refs.extend(
            p.reference
                .iter()
                .filter(|r| r.t > p.t0 + 1e-6 && r.t < p.t_end - 1e-6)
                .copied(),
        );
        refs.extend(at(p.t_end));
        out.reference.extend(refs.into_iter().map(|mut r| {
            r.t += off;
            r.p_n = tf(r.p_n);
            if let Some(a) = &mut r.att {
                a.yaw = wrap_pi(a.yaw + rot);
            }
            r
        }));
        // Fixes, but none in the last 0.2 s (their velocity would straddle the join).
        out.fixes.extend(
            p.fixes
                .iter()
                .filter(|f| f.t <= p.t_end - 0.2)
                .map(|f| GnssFix {
                    t: f.t + off,
                    p_n: tf(f.p_n),
                    ..*f
                }),
        );
        let end_pos = tf(p.position(p.t_end).unwrap_or_else(Vec3::zeros));
        let end_vel = rotate(p.velocity(p.t_end).unwrap_or_else(Vec3::zeros));
        let mut end_att = p.attitude.last().copied().unwrap_or_default();
        end_att.yaw = wrap_pi(end_att.yaw + rot);
        let t_a = p.t_end + off;
        prev = Some((t_a, end_pos, end_vel, end_att));
        spans.push((seg_start - t_start, t_a - seg_start));
        cursor = t_a + dt;
    }
    out.t_end = out.samples.last().map_or(out.t0, |s| s.t);
    // The S7 receiver velocity and barometer, drawn again along the joined flight: the parts'
    // own are in their frames and clocks (a velocity copied with `..*f` would keep its old
    // heading), the bridges have none.
    let seed = format!("mqnav-sitl/soak/{}/{}", parts.len(), parts[0].draw);
    let reference = std::mem::take(&mut out.reference);
    let s7 = gnss_sim::FieldSensors::PROTOCOL;
    gnss_sim::add_receiver_velocity(
        &s7,
        &mut out.fixes,
        gnss_sim::NoiseStream::from_seed_string(&format!("{seed}/vel")),
        |t| gnss_sim::reference_velocity(&reference, t),
    );
    out.baro = crate::recording::pressure_altitude(
        gnss_sim::barometer(
            &s7,
            gnss_sim::NoiseStream::from_seed_string(&format!("{seed}/baro")),
            out.t0,
            out.t_end,
            |t| mqnav::dataset::interpolate_reference(&reference, t).map(|p| -p.z),
        ),
        origin.geo.h,
    );
    out.reference = reference;
    (out, spans)
}

/// A smooth manoeuvre from one path's end (time t_a, position, velocity, attitude) to the next
/// one's start BRIDGE_S later: position a cubic Hermite curve, attitude a slerp with zero rate
/// at both ends; the IMU samples are what a perfect IMU would measure along it (specific force
/// C_n^b·(a − g), body rates from the attitude's derivative; no Earth rate, no bias), the
/// reference is the curve, and the fixes (whole seconds of the bridge) carry the receiver's
/// noise.
fn bridge(
    out: &mut Recording,
    (t_a, p1, v1, att1): (f64, Vec3, Vec3, Euler),
    (p2, v2, att2): (Vec3, Vec3, Euler),
    g: f64,
    seed: &str,
    (h_acc, v_acc): (f64, f64),
) {
    let dt = 1.0 / out.rate_hz();
    let big_t = BRIDGE_S;
    let (q1, q2) = (att1.to_quat(), att2.to_quat());
    let pos = |s: f64| {
        let (s2, s3) = (s * s, s * s * s);
        p1 * (2.0 * s3 - 3.0 * s2 + 1.0)
            + v1 * (big_t * (s3 - 2.0 * s2 + s))
            + p2 * (-2.0 * s3 + 3.0 * s2)
            + v2 * (big_t * (s3 - s2))
    };
    let acc = |s: f64| {
        (p1 * (12.0 * s - 6.0)
            + v1 * (big_t * (6.0 * s - 4.0))
            + p2 * (-12.0 * s + 6.0)
            + v2 * (big_t * (6.0 * s - 2.0)))
            / (big_t * big_t)
    };
    let att = |s: f64| {
        let s = s.clamp(0.0, 1.0);
        let w = 3.0 * s * s - 2.0 * s * s * s;
        q1.try_slerp(&q2, w, 1e-9).unwrap_or(q1)
    };
    let n = (big_t / dt).round() as usize;
    for i in 1..n {
        let t = t_a + i as f64 * dt;
        let s = (t - t_a) / big_t;
        let q = att(s);
        let h = 0.25 * dt / big_t;
        let dq = att(s - h).inverse() * att(s + h);
        let w_b = dq.scaled_axis() / (2.0 * h * big_t);
        let f_b = q.inverse() * (acc(s) - Vec3::new(0.0, 0.0, g));
        out.samples.push(ImuSample { t, f_b, w_b });
        out.attitude.push(Euler::from_quat(&q));
    }
    let steps = (big_t / 0.1).round() as usize;
    for j in 1..steps {
        let t = t_a + j as f64 * 0.1;
        out.reference.push(RefSample {
            t,
            p_n: pos(j as f64 * 0.1 / big_t),
            att: None,
        });
    }
    let mut rng = gnss_sim::NoiseStream::from_seed_string(seed);
    for j in 1..(big_t.round() as usize) {
        let t = t_a + j as f64;
        let noise = Vec3::new(
            h_acc * rng.normal(),
            h_acc * rng.normal(),
            v_acc * rng.normal(),
        );
        out.fixes.push(GnssFix {
            t,
            p_n: pos(j as f64 / big_t) + noise,
            h_acc,
            v_acc,
            vel: None,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mqnav::nav::aiding::gnss::GnssModel;
    use mqnav_sim::flights::synthetic_path;

    #[test]
    fn continuous_joins_keep_the_clock_position_and_heading_through_a_bridge() {
        let r = Recording::new(&synthetic_path(true), 0, &GnssModel::default(), 0).unwrap();
        let (c, sp) = concat(&[r.clone(), r.clone()], Joins::Continuous);
        let dt = 1.0 / 120.0;
        assert_eq!(c.samples.len(), 2 * r.samples.len() + 359);
        assert!(c
            .samples
            .windows(2)
            .all(|w| (w[1].t - w[0].t - dt).abs() < 1e-9));
        // The second path starts where the bridge from the first's end (40 m north, 2 m/s
        // north) takes it in 3 s: 46 m north, heading on (the rotation is 0).
        let join = r.t_end + BRIDGE_S;
        let p = c.position(join).unwrap();
        assert!((p - Vec3::new(46.0, 0.0, 0.0)).norm() < 1e-6, "{p}");
        let q = c.position(join + 5.0).unwrap();
        assert!((q - Vec3::new(56.0, 0.0, 0.0)).norm() < 1e-6, "{q}");
        // The bridge's IMU: straight and level at constant speed, a perfect IMU reads −g on z
        // (the slerp between two equal attitudes is constant) and no rotation.
        let b = c.samples[r.samples.len() + 100];
        assert!(
            (b.f_b.z + 9.79).abs() < 0.02 && b.f_b.xy().norm() < 1e-6,
            "{b:?}"
        );
        assert!(b.w_b.norm() < 1e-9);
        // Fixes: a path's last (at t_end) is dropped, two fall in the bridge.
        assert_eq!(c.fixes.len(), 2 * (r.fixes.len() - 1) + 2);
        assert!(c.fixes.windows(2).all(|w| w[1].t > w[0].t));
        assert_eq!(sp.len(), 2);
        assert!((sp[1].0 - (r.t_end - r.t0 + dt)).abs() < 1e-9);
        assert!((sp[1].1 - (BRIDGE_S - dt + r.t_end - r.t0)).abs() < 1e-9);
        let (t, _) = concat(&[r.clone(), r.clone()], Joins::Teleport);
        assert!((t.position(r.t_end + dt).unwrap()).norm() < 1e-6);
        // The windows: one fault per segment, cycling.
        let sp = vec![(0.0, 20.0), (20.0, 20.0), (40.0, 20.0)];
        let Schedule {
            scenario: sc,
            link,
            windows: w,
        } = schedule(&sp, &[FaultKind::Loss, FaultKind::GnssOutage]);
        assert_eq!(link.len(), 3);
        assert_eq!(link[0].1.loss_pct, 20.0);
        assert_eq!(link[1].1, LinkFaults::default());
        assert_eq!(sc.outages.len(), 1);
        assert_eq!(w[2].0, FaultKind::Loss);
        let o = sc.outages[0];
        assert!(o.start > sp[1].0 && o.end() <= sp[1].0 + sp[1].1 - 2.0 + 1e-9);
    }
}
