use super::*;

/// Numerical ∫₀ʰ e^{α(h−s)} g(s) ds by composite Simpson.
fn simpson(alpha: f64, h: f64, g: impl Fn(f64) -> f64) -> f64 {
    let n = 20_000;
    let dx = h / n as f64;
    let f = |s: f64| (alpha * (h - s)).exp() * g(s);
    let mut sum = f(0.0) + f(h);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * f(i as f64 * dx);
    }
    sum * dx / 3.0
}

#[test]
fn closed_forms_match_quadrature() {
    for &(alpha, f, h) in &[
        (-2500.0, -0.027, 1e-3),
        (-2500.0, -0.027, 1e-2),
        (-0.027, -2500.0, 1e-3),
        (-0.027, -2500.0, 1e-4),
        (-0.027, -0.027, 2e-2),
        (-2500.0, -2500.0, 1e-3),
        (3.0, -40.0, 0.05),
    ] {
        let gamma = simpson(alpha, h, |_| 1.0);
        let gamma1 = simpson(alpha, h, |s| s / h);
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
        assert!(rel(h * phi1(alpha * h), gamma) < 1e-9, "Γ at {alpha} {h}");
        assert!(rel(h * phi2(alpha * h), gamma1) < 1e-9, "Γ₁ at {alpha} {h}");
        // A path with a = 3, c₁ = −2: compare W_Δ·Δy + W_c·c₁ with quadrature.
        let (a, c1) = (3.0, -2.0);
        let path = |s: f64| s * phi1(f * s) * a + s * s / h * phi2(f * s) * c1;
        let dy = path(h);
        let (w_delta, w_drift) = channel_weights(alpha, f, h);
        let exact = simpson(alpha, h, path);
        assert!(
            rel(w_delta * dy + w_drift * c1, exact) < 1e-7,
            "path at {alpha} {f} {h}"
        );
    }
}

#[test]
fn settling_weights_match_quadrature() {
    for &(alpha, f, h) in &[
        (-0.027, -2500.0, 1e-3),
        (-0.027, -2500.0, 1e-4),
        (-0.027, -2500.0, 2e-2),
        (-20.0, -1800.0, 5e-2),
        (-2500.0, -2500.0, 1e-3),
        (-0.027, -0.5, 1e-3),
        (3.0, -40.0, 0.05),
    ] {
        let (a, c1) = (3.0, -2.0);
        // The current's path and its integral P(s) (closed forms above).
        let current = |s: f64| s * phi1(f * s) * a + s * s / h * phi2(f * s) * c1;
        let integral = |s: f64| a * s * s * phi(2, f * s) + c1 * s * s * s * phi(3, f * s) / h;
        let delta = current(h);
        let end = integral(h);
        let exact = simpson(alpha, h, |s| integral(s) - end * s / h);
        let orders = channel_orders(f * h) + 1;
        let (u_delta, u_drift) = PathIntegrals {
            alpha,
            f,
            h,
            of_alpha: &PhiTable::new(alpha * h, orders),
            of_f: &PhiTable::new(f * h, 3),
        }
        .settling_weights(None);
        let got = u_delta * delta + u_drift * c1;
        assert!(
            (got - exact).abs() <= 1e-6 * exact.abs(),
            "at {alpha} {f} {h}: {got} against {exact}"
        );
    }
}

/// The series as it was first written (integer divisors converted at
/// every term, 1/n! by n divisions): the trace of every result was
/// recorded from it, so [`phi`] must keep its bits.
fn phi_series_as_first_written(n: u32, x: f64) -> f64 {
    let mut term = 1.0;
    for k in 1..=n {
        term /= f64::from(k);
    }
    let mut sum = 0.0;
    for k in 0..20 {
        sum += term;
        if term.abs() <= f64::EPSILON * 0.25 * sum.abs() {
            break;
        }
        term *= x / f64::from(k + n + 1);
    }
    sum
}

#[test]
fn phi_and_the_pair_keep_the_bits_of_the_series_as_first_written() {
    let mut lcg = 0x9e37_79b9_7f4a_7c15u64;
    for i in 0..20_000 {
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        let unit = (lcg >> 11) as f64 / (1u64 << 53) as f64;
        // Where the series is used: uniform over (−½, ½), and
        // log-uniform towards 0.
        let x = if i % 2 == 0 {
            unit - 0.5
        } else {
            (unit - 0.5).signum() * 0.49 * 10f64.powf(-12.0 * unit)
        };
        for n in 0..=10 {
            assert_eq!(
                phi(n, x).to_bits(),
                phi_series_as_first_written(n, x).to_bits(),
                "φ{n}({x})"
            );
        }
        let (phi1, phi2) = phi_series_1_2(x);
        assert_eq!(phi1.to_bits(), phi(1, x).to_bits(), "φ1({x}) of the pair");
        assert_eq!(phi2.to_bits(), phi(2, x).to_bits(), "φ2({x}) of the pair");
    }
}

/// The tables give the values of the direct calls (bit for bit where
/// `phi` takes its recurrence).
#[test]
fn tables_reproduce_the_direct_evaluation_exactly() {
    let direct_weights = |alpha: f64, f: f64, h: f64| {
        let fh = f * h;
        let (k1, k2) = if fh.abs() < 1e-3 {
            let m = |n| moment(n, alpha, h);
            (
                m(1) + f * m(2) / 2.0 + f * f * m(3) / 6.0,
                (m(2) / 2.0 + f * m(3) / 6.0 + f * f * m(4) / 24.0) / h,
            )
        } else {
            let p0 = (alpha * h).exp() * h * phi1((f - alpha) * h);
            let gamma = h * phi1(alpha * h);
            let m1 = moment(1, alpha, h);
            ((p0 - gamma) / f, (p0 - gamma - f * m1) / (f * f * h))
        };
        let (p1, p2) = (phi1(fh), phi2(fh));
        (k1 / (h * p1), k2 - k1 * p2 / p1)
    };
    let close = |a: f64, b: f64, tolerance: f64| (a - b).abs() <= tolerance * a.abs().max(b.abs());
    for x in [
        -3.7, -0.6, -0.5, -0.49, -0.3, -1e-3, 0.0, 2e-4, 0.3, 0.49, 0.5, 1.9,
    ] {
        for n_max in 1..=PhiTable::MAX {
            let t = PhiTable::new(x, n_max);
            assert_eq!(t.exp.to_bits(), x.exp().to_bits());
            let lean = PhiTable::without_exp(x, n_max);
            assert_eq!(lean.phi.map(f64::to_bits), t.phi.map(f64::to_bits));
            assert_eq!(lean.exp.is_nan(), x.abs() < 0.5);
            for n in 1..=n_max {
                let direct = phi(n as u32, x);
                if x.abs() >= 0.5 || n <= 2 || n == n_max {
                    assert_eq!(t.phi(n).to_bits(), direct.to_bits(), "φ{n}({x})");
                } else {
                    assert!(
                        close(t.phi(n), direct, 1e-15),
                        "φ{n}({x}): {} {direct}",
                        t.phi(n)
                    );
                }
            }
        }
    }
    for alpha in [-2500.0, -180.0, -0.08, 0.0, 35.0] {
        for f in [-2400.0, -0.1, -1e-5, 0.0, 3.0] {
            for h in [1e-4, 9.3e-4, 1e-3, 1.17e-3, 4e-3, 2e-2] {
                let (a, b) = channel_weights(alpha, f, h);
                let (c, d) = direct_weights(alpha, f, h);
                assert!(
                    close(a, c, 1e-13) && close(b, d, 1e-12),
                    "{alpha} {f} {h}: {a} {b} against {c} {d}"
                );
            }
        }
    }
}

#[test]
fn phi_series_and_closed_forms_agree_at_the_switch() {
    for x in [0.5f64, -0.5] {
        let lo = x * (1.0 - 1e-9);
        let hi = x * (1.0 + 1e-9);
        // |φ₁'|, |φ₂'| < 1 near 0: the branches agree up to the step in x.
        let allowed = (hi - lo).abs() + 1e-15;
        assert!((phi1(lo) - phi1(hi)).abs() < allowed, "φ₁ at {x}");
        assert!((phi2(lo) - phi2(hi)).abs() < allowed, "φ₂ at {x}");
        assert!((phi(4, lo) - phi(4, hi)).abs() < allowed, "φ₄ at {x}");
    }
}

#[test]
fn implicit_step_solves_its_equation_and_keeps_the_fixed_point() {
    for &(e0, q, h, g, d, k) in &[
        (0.0, 50.0, 1e-3, 400.0, 1.0, 0.1),
        (0.3, -1e5, 1e-2, 2e5, 1e-3, 0.1),
        (-5.0, 0.0, 1e-4, 1.0, 1.0, 0.1),
    ] {
        let e = implicit_injection_step(e0, q, h, g, d, k);
        let residual = e - e0 - h * (equivalent_injection(e, g, d, k) - q);
        assert!(
            residual.abs() < 1e-9 * (1.0 + e0.abs() + h * q.abs()),
            "{residual}"
        );
    }
    // Held q inside the gain: iterating converges to v_eq − K e = q exactly.
    let (q, g, d, k) = (123.0, 400.0, 0.5, 0.1);
    let mut e = 0.0;
    for _ in 0..10_000 {
        e = implicit_injection_step(e, q, 1e-3, g, d, k);
    }
    assert!((equivalent_injection(e, g, d, k) - q).abs() < 1e-9);
}
