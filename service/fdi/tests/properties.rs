//! Property-based tests: arbitrary sample sequences never panic the bank,
//! never produce a non-finite output, and every rejection has a reason.

use fleetdiag_fdi::{Bank, BankConfig, Sample, SampleError, ThrusterParams};
use proptest::prelude::*;

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -200.0f64..400.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => prop::num::f64::ANY,
        1 => Just(1e300),
        1 => Just(-1e-300),
    ]
}

fn step_ns() -> impl Strategy<Value = i64> {
    prop_oneof![
        6 => Just(1_000_000i64),
        2 => 1i64..20_000_000,
        1 => Just(0i64),
        1 => -5_000_000i64..0,
        1 => 100_000_000i64..2_000_000_000,
        1 => Just(i64::MAX / 4),
    ]
}

fn sample() -> impl Strategy<Value = (i64, f64, f64, f64, f64)> {
    (step_ns(), value(), value(), value(), value())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_sequences_never_panic_or_emit_non_finite(seq in prop::collection::vec(sample(), 1..400)) {
        let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
        let (w, i) = ThrusterParams::PAPER.steady_state(5.0, 0.0);
        let mut t = 1_000_000_000_000i64;
        for (k, (dt, u, omega, current, eta)) in seq.into_iter().enumerate() {
            t = t.saturating_add(dt);
            // Half the samples near the operating point so that the observers run.
            let s = if k % 2 == 0 {
                let input_v = if u.is_finite() { 5.0 + u * 1e-3 } else { u };
                Sample { t_ns: t, input_v, omega_rad_s: w, current_a: i, eta_m_s: 0.0 }
            } else {
                Sample { t_ns: t, input_v: u, omega_rad_s: omega, current_a: current, eta_m_s: eta }
            };
            match bank.step(&s) {
                Ok(out) => {
                    prop_assert!(out.residuals.iter().all(|r| r.is_finite()), "residuals {:?}", out.residuals);
                    let e = out.estimates;
                    prop_assert!(e.torque_nm.is_finite() && e.resistance_ohm.is_finite() && e.speed_bias_rad_s.is_finite(), "{e:?}");
                    prop_assert!(out.thresholds.iter().all(|t| !t.is_nan()));
                }
                Err(err) => {
                    // Every rejection has a typed reason and a message.
                    prop_assert!(!err.to_string().is_empty());
                    match err {
                        SampleError::NonFinite { .. } => prop_assert!(!(s.input_v.is_finite() && s.omega_rad_s.is_finite() && s.current_a.is_finite() && s.eta_m_s.is_finite())),
                        SampleError::DuplicateTime { t_ns } => prop_assert_eq!(t_ns, s.t_ns),
                        SampleError::TimeWentBackwards { t_ns, last_ns } => prop_assert!(t_ns < last_ns),
                        SampleError::OutOfRange { value, .. } => prop_assert!(value.is_finite()),
                    }
                }
            }
        }
    }
}
