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
        1 => Just(i64::MIN / 2),
        1 => Just(i64::MAX),
    ]
}

/// Where the clock starts: ordinary, or at either end of i64 (found by the
/// fuzzer: sample times an i64 apart overflowed the interval).
fn start_ns() -> impl Strategy<Value = i64> {
    prop_oneof![
        4 => Just(1_000_000_000_000i64),
        1 => Just(i64::MIN + 1),
        1 => Just(i64::MAX - 1_000_000_000),
        1 => any::<i64>(),
    ]
}

fn sample() -> impl Strategy<Value = (i64, f64, f64, f64, f64)> {
    (step_ns(), value(), value(), value(), value())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_sequences_never_panic_or_emit_non_finite(
        start in start_ns(),
        seq in prop::collection::vec(sample(), 1..400),
    ) {
        let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
        let (w, i) = ThrusterParams::PAPER.steady_state(5.0, 0.0);
        let mut t = start;
        for (k, (dt, u, omega, current, eta)) in seq.into_iter().enumerate() {
            t = t.saturating_add(dt);
            // Now and then the service re-synchronises (a sequence gap or a
            // stream reset): the next sample may then be anywhere in time.
            if k % 37 == 36 {
                bank.resynchronise();
            }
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

/// Found by the fuzz target `bank_step`: a thruster at rest with a denormal
/// speed reading (ω·D underflows to 0, and η = 0) made the load torque 0/0.
#[test]
fn a_thruster_at_rest_with_a_denormal_speed_reading_stays_finite() {
    let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
    let t0 = 1_800_000_000_004_009_775i64;
    let samples = [
        (t0, 5e-324, 0.0),
        (t0 + 6_291_456, 0.0, 5.597264188597628e-14),
    ];
    for (t_ns, omega_rad_s, eta_m_s) in samples {
        let out = bank
            .step(&Sample {
                t_ns,
                input_v: 0.0,
                omega_rad_s,
                current_a: 0.0,
                eta_m_s,
            })
            .expect("accepted");
        assert!(out.residuals.iter().all(|r| r.is_finite()), "{out:?}");
        assert!(out.estimates.torque_nm.is_finite() && out.estimates.speed_bias_rad_s.is_finite());
    }
}

/// Found by the fuzz target `bank_step`: sample times an i64 apart
/// overflowed the interval (a panic with overflow checks, a negative step
/// without).
#[test]
fn sample_times_at_both_ends_of_i64_are_a_gap_not_an_overflow() {
    let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
    let (w, i) = ThrusterParams::PAPER.steady_state(5.0, 0.0);
    for t_ns in [i64::MIN + 1, i64::MAX - 1] {
        let out = bank
            .step(&Sample {
                t_ns,
                input_v: 5.0,
                omega_rad_s: w,
                current_a: i,
                eta_m_s: 0.0,
            })
            .expect("accepted");
        assert!(out.reinitialised, "a gap of ~2^64 ns re-initialises");
        assert!(out.residuals.iter().all(|r| r.is_finite()));
    }
}
