//! The factored per-interval forms against their nested originals.

use super::kernel::*;
use super::*;
use crate::discrete::implicit_injection_step;

/// The sliding mode step factored per interval gives the implicit step
/// of `discrete` for every gain law of the paper's design, over errors,
/// innovations and currents from sliding (|c| ≪ δ) to reaching (|c| ≫ δ)
/// and interval lengths from 0.1 to 20 ms, the error held within 4δ
/// (out of sliding).
#[test]
fn factored_sliding_step_matches_the_implicit_step() {
    let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
    let k = design.config.observers.feedback_gain_per_s;
    let mut compared = 0;
    let mut held = 0;
    for so in &design.sliding {
        for h in [1e-4, 1e-3, 1e-2, 2e-2] {
            let interval = so.interval(h, k);
            for gain_current in [0.5, 20.0, 193.0, 1500.0] {
                let (gain, delta) = so.gain_and_width(gain_current);
                for e0 in [-3.0, -1e-3, 0.0, 2e-7, 0.4, 50.0] {
                    for q in [-1e4, -2.5, 0.0, 1e-5, 7.0, 3e3] {
                        let implicit = implicit_injection_step(e0, q, h, gain, delta, k);
                        let reference = implicit.abs().min(4.0 * delta).copysign(implicit);
                        held += usize::from(reference != implicit);
                        let mut error = e0;
                        let out = interval.step(
                            &mut error,
                            q,
                            h,
                            1.0 / h,
                            2.0 * (1.0 + h * k),
                            gain_current,
                        );
                        let tolerance =
                            1e-12 * (e0.abs() + h * q.abs()).max(1e-300) + 1e-15 * delta;
                        assert!(
                            (error - reference).abs() <= tolerance,
                            "h {h} I {gain_current} e0 {e0} q {q}: {error} against {reference}"
                        );
                        assert!(
                            (out - (q + (error - e0) / h)).abs()
                                <= 1e-9 * (1.0 + q.abs() + (error - e0).abs() / h)
                        );
                        compared += 1;
                    }
                }
            }
        }
    }
    assert_eq!(compared, 3 * 4 * 4 * 6 * 6);
    assert!(held > 0 && held < compared / 2, "{held}");
}

/// The expanded form the step uses gives the nested form's innovation
/// (module docs of `discrete`) for every model, interval length and
/// kind of interval: steady, a voltage step, a ramp with drifts, and
/// the paper's operating point at ten times its speed. The bound is
/// relative to the size of the terms that cancel in q, which is where
/// the two forms round differently.
#[test]
fn expanded_innovation_matches_the_nested_form() {
    let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
    let params = ThrusterParams::PAPER;
    let (omega, current) = params.steady_state(5.0, 0.0);
    let point = |t_ns: i64, y0: f64, y1: f64, u: f64, eta: f64| Point {
        t_ns,
        y: [y0, y1],
        u,
        psi: params.load_torque(y0, eta),
    };
    let cases = [
        (
            point(0, omega, current, 5.0, 0.0),
            [0.0, 0.0],
            (1.0, 1.0, 5.0, 0.0),
        ),
        (
            point(0, omega, current, 5.0, 0.0),
            [0.0, 0.0],
            (1.0, 1.4, 7.5, 0.0),
        ),
        (
            point(0, omega, current, 5.0, 0.3),
            [0.7, -40.0],
            (1.02, 0.95, 5.0, 0.35),
        ),
        (
            point(0, 10.0 * omega, 3.0 * current, 24.0, -1.0),
            [-3.0, 900.0],
            (0.99, 1.1, 24.0, -1.1),
        ),
    ];
    let mut compared = 0;
    for h_ns in [100_000_i64, 1_000_000, 10_000_000, 20_000_000] {
        let h = h_ns as f64 * 1e-9;
        for (prev, drift, (ky0, ky1, u1, eta1)) in cases {
            let next = point(h_ns, prev.y[0] * ky0, prev.y[1] * ky1, u1, eta1);
            let psi_slope = params.load_slope(0.5 * (prev.y[0] + next.y[0]), eta1);
            let terms = innovation_terms(&prev, &next, &drift, 0.0, psi_slope);
            for m in &design.models {
                let c = interval_coefficients(m, &design.f, h, design.shaft_rate_per_s);
                let nested = m.innovation(&c, &prev, &next, &drift, psi_slope);
                let row = m.innovation_row(&c, &design.g_input);
                let expanded: f64 = row.iter().zip(terms).map(|(a, x)| a * x).sum();
                let size: f64 = row.iter().zip(terms).map(|(a, x)| (a * x).abs()).sum();
                assert!(
                    (expanded - nested).abs() <= 1e-13 * size,
                    "h {h_ns} ns: expanded {expanded} nested {nested} (terms of size {size})"
                );
                compared += 1;
            }
        }
    }
    assert_eq!(compared, 4 * 4 * 3);
}

/// The bank's interval cache, which shares twin models and tables of equal
/// arguments ([`IntervalSharing`]), holds what each model's coefficients
/// computed on their own give, bit for bit: on the paper's thruster (where
/// SO3's model is (17)'s and α of (17) is the current's F₂₂) and on a
/// smaller one, over regular and jittered interval lengths.
#[test]
fn shared_interval_tables_give_each_models_own_coefficients() {
    let small = ThrusterParams {
        j: 0.004,
        rm: 0.21,
        lm: 0.00011,
        kw: 0.041,
        km: 0.041,
        diameter: 0.09,
        ..ThrusterParams::PAPER
    };
    let mut shared_somewhere = false;
    for params in [ThrusterParams::PAPER, small] {
        let design = BankDesign::new(params, BankConfig::default()).expect("design");
        let sharing = design.interval_sharing;
        shared_somewhere |= sharing != IntervalSharing::default();
        let mut bank = Bank::from_design(design.clone());
        for h_ns in [
            100_000_i64,
            997_311,
            1_000_000,
            1_093_777,
            4_000_000,
            20_000_000,
        ] {
            let h = bank.coefficients(h_ns);
            for (lane, m) in design.models.iter().enumerate() {
                let own = interval_coefficients(m, &design.f, h, design.shaft_rate_per_s);
                let row = m.innovation_row(&own, &design.g_input);
                for (term, coefficient) in bank.cache_innovation.iter().zip(row) {
                    assert_eq!(
                        term[lane].to_bits(),
                        coefficient.to_bits(),
                        "model {lane} at {h_ns} ns"
                    );
                }
            }
        }
    }
    assert!(shared_somewhere, "the paper's design shares its tables");
}

#[test]
fn the_commissioning_learner_is_small() {
    // Boxed while a bank commissions and drifts: the instrumented sums of
    // both fits (ZᵀZ and XᵀX packed as triangles), three blocks' means; the
    // change tests and clean points are boxed apart, while commissioning.
    let size = std::mem::size_of::<crate::commissioning::Learner>();
    println!("Learner: {size} bytes");
    assert!(size <= 1104, "Learner is {size} bytes");
}

#[test]
fn designs_of_one_configuration_share_it_and_keep_what_the_step_reads() {
    let config = Arc::new(BankConfig::default());
    let datasheet = BankDesign::with_config(ThrusterParams::PAPER, config.clone()).expect("design");
    let mut learned = ThrusterParams::PAPER;
    learned.rm *= 1.05;
    let commissioned = BankDesign::with_config(learned, datasheet.config.clone()).expect("design");
    assert!(Arc::ptr_eq(&commissioned.config, &config));
    assert_eq!(commissioned.limits, config.limits);
    assert_eq!(
        commissioned.min_current_a.to_bits(),
        config.observers.min_current_a.to_bits()
    );
}

/// The speed's model (18) is invariant to the resistance: its reference
/// drift is the torque's or the sensor's, whatever I₀/Lm is. The
/// synthesis leaves a rounding-level R*₂ on it (2·10⁻¹⁶), which times the
/// resistance's R̃I₀/Lm became r₂'s smallest fault on a thruster with a
/// fifth lower Rm than the paper's: r₂'s tests were then set for a shift
/// of 10⁻¹², and its detectable torque was 7× the paper thruster's.
#[test]
fn the_reference_drifts_do_not_follow_rounding() {
    let reference = |rm_scale: f64, lm_scale: f64| {
        let params = ThrusterParams {
            rm: ThrusterParams::PAPER.rm * rm_scale,
            lm: ThrusterParams::PAPER.lm * lm_scale,
            ..ThrusterParams::PAPER
        };
        let design = BankDesign::new(params, BankConfig::default().datasheet()).expect("design");
        reference_drifts(&params, &design.config, &design.models)
    };
    let paper = reference(1.0, 1.0);
    for (rm_scale, lm_scale) in [(0.8, 1.0), (0.5, 1.0), (1.0, 0.5), (0.6, 0.2), (1.5, 1.0)] {
        let other = reference(rm_scale, lm_scale);
        let ratio = other[1] / paper[1];
        assert!(
            (0.5..2.0).contains(&ratio),
            "Rm ×{rm_scale}, Lm ×{lm_scale}: r₂'s reference {} against the paper's {}",
            other[1],
            paper[1]
        );
    }
}

/// [`bend_factor`] against the speed's departure from its chord integrated
/// numerically: D' = −x D + s − c on [0, 1] (a forcing ramping over the
/// interval, the pole −x of the closed loop), D(0) = D(1) = 0, whose
/// integral without the pole is −1/12. Across the switch from the series
/// to the closed form at x = 1, and far beyond it.
#[test]
fn the_bend_factor_is_the_closed_loops_bend_integral() {
    for x in [0.0, 0.05, 0.5, 0.999, 1.0, 1.001, 2.0, 3.0, 6.0] {
        // D is linear in c: D = D₀ − c E, with forcings s and 1 (RK4).
        let steps = 20_000;
        let dt = 1.0 / steps as f64;
        let (mut d0, mut e, mut int_d0, mut int_e) = (0.0f64, 0.0f64, 0.0, 0.0);
        for k in 0..steps {
            let s = k as f64 * dt;
            let rk4 = |y: f64, forcing: &dyn Fn(f64) -> f64| {
                let f = |t: f64, y: f64| -x * y + forcing(t);
                let k1 = f(s, y);
                let k2 = f(s + dt / 2.0, y + dt / 2.0 * k1);
                let k3 = f(s + dt / 2.0, y + dt / 2.0 * k2);
                let k4 = f(s + dt, y + dt * k3);
                (
                    y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4),
                    (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0,
                )
            };
            let (d_next, _) = rk4(d0, &|t| t);
            let (e_next, _) = rk4(e, &|_| 1.0);
            // Trapezoid of the integrals (D is smooth: O(dt²)).
            int_d0 += 0.5 * dt * (d0 + d_next);
            int_e += 0.5 * dt * (e + e_next);
            d0 = d_next;
            e = e_next;
        }
        let c = d0 / e;
        let ratio = (int_d0 - c * int_e) / (-1.0 / 12.0);
        let closed = bend_factor(x);
        assert!(
            (ratio - closed).abs() < 1e-8,
            "x = {x}: integrated {ratio}, bend_factor {closed}"
        );
        assert_eq!(bend_factor(-x).to_bits(), closed.to_bits());
    }
    // Far out (a long gap between samples): finite, continuous, → 6/x.
    let near = |x: f64| (bend_factor(x) - (6.0 - 12.0 / x) / x).abs();
    assert!(near(39.999) < 1e-15 && near(40.0) == 0.0);
    for x in [1e3, 1e6, 1e300, f64::MAX] {
        let r = bend_factor(x);
        assert!(
            r.is_finite() && (0.0..=6.0 / x * 1.000_001).contains(&r),
            "x = {x}: {r}"
        );
    }
}

/// A stream's interval is compared with the shaft's time constant (44 ms
/// on the paper's thruster) once the bank knows the interval: 10 Hz is
/// past it, 50 Hz is not, and a single sample says nothing.
#[test]
fn an_interval_past_the_shaft_time_constant_is_reported() {
    let params = ThrusterParams::PAPER;
    let (omega_rad_s, current_a) = params.steady_state(5.0, 0.0);
    let past = |period_ns: i64, samples: i64| {
        let mut bank = Bank::new(params, BankConfig::default()).expect("bank");
        for k in 0..samples {
            let sample = Sample {
                t_ns: k * period_ns,
                input_v: 5.0,
                omega_rad_s,
                current_a,
                eta_m_s: 0.0,
            };
            bank.step(&sample).expect("a valid sample");
        }
        bank.interval_past_time_constant()
    };
    let tau_s = Bank::new(params, BankConfig::default())
        .expect("bank")
        .shaft_time_constant_s();
    assert!(tau_s > 0.02 && tau_s < 0.1, "{tau_s}");
    assert!(past(100_000_000, 5));
    assert!(!past(20_000_000, 5));
    assert!(!past(100_000_000, 1));
}
