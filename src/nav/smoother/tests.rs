use super::*;
use nalgebra::{DMatrix, DVector, SMatrix};

/// xorshift64* with Box–Muller: a test's own generator.
struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

const M: usize = 4;

/// On a linear-Gaussian model the RTS smoother is the batch least-squares solution (the mode
/// and the marginal covariances of the joint posterior): the recursion in closed-loop
/// error-state form against a direct solve of the information matrix.
#[test]
fn rts_equals_the_batch_least_squares_solution_on_a_linear_gaussian_model() {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let k = 14;
    let phi: Vec<Cov> = (0..k)
        .map(|_| Cov::identity() + Cov::from_fn(|_, _| 0.05 * rng.normal()))
        .collect();
    let q = Cov::from_diagonal(&Err16::from_fn(|_, _| 0.01 + 0.05 * rng.uniform()));
    let p0 = Cov::from_diagonal(&Err16::from_fn(|_, _| 0.5 + rng.uniform()));
    let m0 = Err16::from_fn(|_, _| rng.normal());
    let hs: Vec<SMatrix<f64, M, N>> = (0..k)
        .map(|_| SMatrix::<f64, M, N>::from_fn(|_, _| rng.normal()))
        .collect();
    let r = SMatrix::<f64, M, M>::from_diagonal(&SVector::<f64, M>::from_fn(|_, _| {
        0.1 + rng.uniform()
    }));
    // Measurements at every other epoch (the others are pure propagation nodes).
    let measured = |i: usize| i.is_multiple_of(2) || i == k - 1;
    let chol = |c: &Cov| c.cholesky().unwrap().l();
    let mut x = m0 + chol(&p0) * Err16::from_fn(|_, _| rng.normal());
    let mut zs = Vec::new();
    for i in 0..k {
        if i > 0 {
            x = phi[i] * x + chol(&q) * Err16::from_fn(|_, _| rng.normal());
        }
        let v = SVector::<f64, M>::from_fn(|j, _| r[(j, j)].sqrt() * rng.normal());
        zs.push(hs[i] * x + v);
    }

    // Forward filter, closed loop: the estimate is the nominal, Δ the update's correction.
    let (mut est, mut p) = (m0, p0);
    let mut rec: Vec<(Cov, Cov, Cov, Err16, Err16)> = Vec::new(); // p_post, phi, p_prior, dx, x̂⁺
    for i in 0..k {
        if i > 0 {
            est = phi[i] * est;
            p = phi[i] * p * phi[i].transpose() + q;
        }
        let p_prior = p;
        let mut dx = Err16::zeros();
        if measured(i) {
            let s = hs[i] * p * hs[i].transpose() + r;
            let kg = p * hs[i].transpose() * s.try_inverse().unwrap();
            dx = kg * (zs[i] - hs[i] * est);
            est += dx;
            p = (Cov::identity() - kg * hs[i]) * p;
            p = (p + p.transpose()) * 0.5;
        }
        rec.push((p, phi[i], p_prior, dx, est));
    }
    let links: Vec<Link> = rec
        .iter()
        .map(|(pp, f, pm, dx, _)| Link {
            p_post: pp,
            phi: f,
            p_prior: pm,
            dx,
        })
        .collect();
    let sm = rts(&links).unwrap();

    // Batch: minimise ‖x₀ − m₀‖²_{P₀⁻¹} + Σ‖xᵢ − Φᵢxᵢ₋₁‖²_{Q⁻¹} + Σ‖zᵢ − Hᵢxᵢ‖²_{R⁻¹}.
    let dim = N * k;
    let mut lam = DMatrix::<f64>::zeros(dim, dim);
    let mut eta = DVector::<f64>::zeros(dim);
    let add = |lam: &mut DMatrix<f64>, r0: usize, c0: usize, b: &Cov| {
        let mut v = lam.view_mut((r0, c0), (N, N));
        v += b;
    };
    let p0i = p0.try_inverse().unwrap();
    let qi = q.try_inverse().unwrap();
    let ri = r.try_inverse().unwrap();
    add(&mut lam, 0, 0, &p0i);
    let mut e0 = eta.rows_mut(0, N);
    e0 += p0i * m0;
    for i in 0..k {
        if i > 0 {
            let (a, b) = (N * (i - 1), N * i);
            let f = phi[i];
            add(&mut lam, a, a, &(f.transpose() * qi * f));
            add(&mut lam, b, b, &qi);
            add(&mut lam, a, b, &(-(f.transpose() * qi)));
            add(&mut lam, b, a, &(-(qi * f)));
        }
        if measured(i) {
            let h = hs[i];
            add(&mut lam, N * i, N * i, &(h.transpose() * ri * h));
            let mut e = eta.rows_mut(N * i, N);
            e += h.transpose() * ri * zs[i];
        }
    }
    let cov = lam.clone().try_inverse().unwrap();
    let mean = cov.clone() * eta;
    for i in 0..k {
        let want = mean.rows(N * i, N).into_owned();
        let got = rec[i].4 + sm[i].0;
        let err = (DVector::from_column_slice(got.as_slice()) - want)
            .abs()
            .max();
        assert!(err < 1e-8, "epoch {i}: mean differs by {err}");
        let want_p = cov.view((N * i, N * i), (N, N)).into_owned();
        let got_p = DMatrix::from_column_slice(N, N, sm[i].1.as_slice());
        let err_p = (got_p - want_p).abs().max();
        assert!(err_p < 1e-8, "epoch {i}: covariance differs by {err_p}");
        // And the smoother is never less certain than the filter.
        for j in 0..N {
            assert!(sm[i].1[(j, j)] <= rec[i].0[(j, j)] + 1e-12);
        }
    }
    // The cross-covariances a displacement's σ is made of (Smoothed::displacement_cov):
    // Gᵢ ⋯ Gⱼ₋₁ Pˢⱼ against the joint posterior's off-diagonal blocks.
    let gains = rts_with_gains(&links).unwrap();
    for (i, j) in [(0, 1), (2, 5), (3, 13), (7, 8)] {
        let chain = gains[i..j].iter().fold(Cov::identity(), |c, g| c * g.2);
        let got = DMatrix::from_column_slice(N, N, (chain * gains[j].1).as_slice());
        let want = cov.view((N * i, N * j), (N, N)).into_owned();
        let err = (got - want).abs().max();
        assert!(err < 1e-8, "cross-covariance {i},{j} differs by {err}");
    }
}

#[test]
fn a_non_positive_prior_is_refused_at_its_node() {
    let (id, neg, z) = (Cov::identity(), -Cov::identity(), Err16::zeros());
    let link = |p_prior| Link {
        p_post: &id,
        phi: &id,
        p_prior,
        dx: &z,
    };
    let links = [link(&id), link(&id), link(&neg), link(&id)];
    assert_eq!(rts(&links).unwrap_err(), 2);
    assert!(rts(&links[2..]).is_ok());
}

/// The labeller moves the fixes to the IMU with the flight's lever arm: a user's antenna lever arm
/// in the base configuration must not be applied by its filter a second time.
#[test]
fn the_labelling_filter_takes_no_antenna_lever_arm_of_its_own() {
    let mut base = EstimatorConfig::default();
    base.gnss.lever_arm_m = [0.1, 0.0, -0.25];
    let e = label_estimator(&base);
    assert_eq!(e.gnss.lever_arm_m, [0.0; 3]);
    assert_eq!(e.imu.vibration_factor, LABEL_VIBRATION_FACTOR);
}
