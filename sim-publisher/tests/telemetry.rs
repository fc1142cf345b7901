//! The diagnosis on realistic telemetry, with the default configuration:
//! sensor noise and quantisation, a dynamic input and vehicle speed, two
//! thrusters, 1 kHz and 100 Hz, jitter, dropped and thinned samples,
//! intermittent faults. Each test is one row of the accuracy table in the
//! README; the long healthy run (10⁷ samples) is the `telemetry` example.
//!
//! The plants here are their datasheets, so commissioning is off
//! (`BankConfig::datasheet`); it has its own tests in `commissioning.rs`.

use fleetdiag_fdi::{Bank, BankConfig, DiagnosisState, FaultKind, Sample, ThrusterParams};
use fleetdiag_sim::paper::{FaultScore, Trace, score_run};
use fleetdiag_sim::scenario::{FaultSpec, Noise, Signal, ThrusterRun, paper_fault};
use fleetdiag_sim::telemetry::{
    AlarmCount, OTHER_THRUSTER, count_alarms, episodes, healthy_run, intermittent,
};

fn healthy_total(params: ThrusterParams, rate_hz: f64, noise: Noise, runs: u64) -> AlarmCount {
    let mut total = AlarmCount::default();
    for seed in 0..runs {
        let run = healthy_run(params, rate_hz, 12.0, noise, 500 + seed);
        total.add(&count_alarms(&run, BankConfig::default().datasheet()).expect("bank builds"));
    }
    total
}

#[test]
fn healthy_noisy_thrusters_raise_no_alarm_and_report_what_they_can_detect() {
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for rate in [1000.0, 100.0] {
            let light = healthy_total(params, rate, Noise::LIGHT, 6);
            let heavy = healthy_total(params, rate, Noise::TEN_TIMES_LIGHT, 6);
            println!("{name} {rate} Hz: light {light:?}, 10x {heavy:?}");
            assert_eq!(light.alarms, 0, "{name} at {rate} Hz, light noise");
            assert_eq!(heavy.alarms, 0, "{name} at {rate} Hz, 10x noise");
            assert!(light.samples > 0 && heavy.samples > 0);
            // The floor is the configured smallest fault; more noise can
            // only raise what is detectable, and raises the sensor's.
            let floor = [0.01, 0.005, 0.02];
            for ((l, h), f) in light.detectable.iter().zip(&heavy.detectable).zip(floor) {
                assert!(*l >= f * (1.0 - 1e-9));
                assert!(*h >= l * (1.0 - 1e-9));
            }
            assert!(heavy.detectable[2] > 2.0 * light.detectable[2]);
        }
    }
}

/// A run with the paper's input, the given thruster, noise and fault.
fn noisy_run(params: ThrusterParams, rate_hz: f64, noise: Noise, fault: FaultSpec) -> ThrusterRun {
    ThrusterRun {
        params,
        noise,
        seed: 77,
        input_v: Signal::paper_input(),
        ..ThrusterRun::paper(vec![fault], rate_hz)
    }
}

fn score(run: &ThrusterRun, fault: &FaultSpec) -> (FaultScore, Trace) {
    let (s, trace) = score_run(run, fault, BankConfig::default().datasheet()).expect("bank builds");
    println!("{s:?}");
    (s, trace)
}

fn step(kind: FaultKind, magnitude: f64) -> FaultSpec {
    FaultSpec::step(kind, magnitude, 4.0, Some(9.0))
}

const PAPER_SIZE: [(FaultKind, f64); 3] = [
    (FaultKind::Torque, 0.2),
    (FaultKind::Resistance, 0.1),
    (FaultKind::SpeedSensor, 0.2),
];

#[test]
fn paper_size_steps_under_noise_at_1_khz_are_fast_and_accurate() {
    for params in [ThrusterParams::PAPER, OTHER_THRUSTER] {
        for (kind, magnitude) in PAPER_SIZE {
            let fault = step(kind, magnitude);
            let (s, _) = score(&noisy_run(params, 1000.0, Noise::LIGHT, fault), &fault);
            assert!(s.correctly_isolated(), "{kind:?}: {:?}", s.isolated_as);
            assert_eq!(s.early_events, 0, "{kind:?}: alarm before onset");
            // Two 10 ms blocks of evidence (one block never flags alone). The
            // other thruster's models see a sensor error about 5× less: it
            // waits for the tests (the step's one-block impulse is, by
            // design, not enough to flag).
            let weak = params == OTHER_THRUSTER && kind == FaultKind::SpeedSensor;
            let (detection_within, isolation_within) =
                if weak { (0.040, 0.200) } else { (0.020, 0.100) };
            assert!(
                s.detection_delay_s
                    .is_some_and(|d| d <= detection_within + 1e-6),
                "{kind:?}"
            );
            assert!(
                s.isolation_delay_s.is_some_and(|d| d <= isolation_within),
                "{kind:?}"
            );
            assert!(
                s.rms_error_pct <= 2.0,
                "{kind:?}: RMS {:.2}%",
                s.rms_error_pct
            );
            assert!(s.cleared_after_end, "{kind:?} not cleared");
        }
    }
}

#[test]
fn paper_shape_faults_under_noise_at_1_khz_and_100_hz() {
    for (rate, allowed) in [(1000.0, 2.0), (100.0, 3.0)] {
        for kind in FaultKind::ALL {
            for fault in [paper_fault(kind), step(kind, PAPER_SIZE[kind.column()].1)] {
                let run = noisy_run(ThrusterParams::PAPER, rate, Noise::LIGHT, fault);
                let (s, _) = score(&run, &fault);
                assert!(
                    s.correctly_isolated(),
                    "{kind:?} at {rate} Hz: {:?}",
                    s.isolated_as
                );
                assert_eq!(s.early_events, 0, "{kind:?} at {rate} Hz");
                assert!(
                    s.rms_error_pct <= allowed,
                    "{kind:?} at {rate} Hz: RMS {:.2}%",
                    s.rms_error_pct
                );
            }
        }
    }
}

#[test]
fn small_faults_under_noise_are_isolated_within_a_second() {
    let small = [
        (FaultKind::Torque, 0.02),
        (FaultKind::Resistance, 0.005),
        (FaultKind::SpeedSensor, 0.02),
    ];
    for (kind, magnitude) in small {
        let fault = step(kind, magnitude);
        let run = noisy_run(ThrusterParams::PAPER, 1000.0, Noise::LIGHT, fault);
        let (s, _) = score(&run, &fault);
        assert!(s.correctly_isolated(), "{kind:?}: {:?}", s.isolated_as);
        assert_eq!(s.early_events, 0);
        assert!(s.isolation_delay_s.is_some_and(|d| d <= 1.0), "{kind:?}");
        assert!(
            s.rms_error_pct <= 10.0,
            "{kind:?}: RMS {:.2}%",
            s.rms_error_pct
        );
    }
}

#[test]
fn every_episode_of_an_intermittent_fault_is_isolated_and_cleared() {
    for (kind, magnitude) in [
        (FaultKind::Torque, 0.1),
        (FaultKind::Resistance, 0.05),
        (FaultKind::SpeedSensor, 0.2),
    ] {
        let fault = intermittent(kind, magnitude);
        let run = noisy_run(ThrusterParams::PAPER, 1000.0, Noise::LIGHT, fault);
        let (s, trace) = score(&run, &fault);
        assert!(s.correctly_isolated(), "{kind:?}: {:?}", s.isolated_as);
        // Four episodes (3, 5, 7 and 9 s), each isolated and then cleared.
        assert_eq!(episodes(&trace.states), (4, 4), "{kind:?}");
        assert_eq!(
            s.isolated_as.len(),
            4,
            "{kind:?}: one isolation per episode"
        );
        assert!(!trace.states.last().is_some_and(|st| st.is_active()));
    }
}

#[test]
fn jitter_drops_and_thinning_diagnose_as_regular_sampling() {
    let cases = [
        Noise {
            jitter_fraction: 0.2,
            ..Noise::LIGHT
        },
        Noise {
            drop_probability: 0.01,
            ..Noise::LIGHT
        },
        Noise {
            decimation: 10,
            ..Noise::LIGHT
        },
    ];
    for noise in cases {
        for kind in FaultKind::ALL {
            let fault = paper_fault(kind);
            let run = noisy_run(ThrusterParams::PAPER, 1000.0, noise, fault);
            let (s, _) = score(&run, &fault);
            assert!(
                s.correctly_isolated(),
                "{kind:?} {noise:?}: {:?}",
                s.isolated_as
            );
            assert_eq!(s.early_events, 0, "{kind:?} {noise:?}");
            assert!(
                s.rms_error_pct <= 3.0,
                "{kind:?} {noise:?}: {:.2}%",
                s.rms_error_pct
            );
        }
        // Healthy and dynamic: quiet.
        let run = healthy_run(ThrusterParams::PAPER, 1000.0, 12.0, noise, 3);
        let count = count_alarms(&run, BankConfig::default().datasheet()).expect("bank builds");
        assert_eq!(count.alarms, 0, "{noise:?}");
    }
}

/// What a bank reports it can detect is what it detects, also where the
/// noise is far above the smallest fault (an encoder-grade speed reading,
/// σ_ω 0.02 and 0.1 rad/s, on another thruster with a dynamic input and
/// vehicle speed, 1% of samples dropped, at 1 kHz and 100 Hz): the reported
/// torque grows slower than the square of the noise, and a torque step of
/// 1.5 times it is flagged within `detection.detectable_within_s` (1 s).
#[test]
fn the_detectable_torque_is_honest_under_noise_far_above_the_smallest_fault() {
    let noisy = |speed_rad_s: f64| Noise {
        speed_rad_s,
        drop_probability: 0.01,
        ..Noise::TEN_TIMES_LIGHT
    };
    for rate_hz in [1000.0, 100.0] {
        let detectable = |noise: Noise| {
            let run = healthy_run(OTHER_THRUSTER, rate_hz, 8.0, noise, 41);
            let count = count_alarms(&run, BankConfig::default().datasheet()).expect("bank builds");
            assert_eq!(count.alarms, 0, "{rate_hz} Hz {noise:?}");
            count.detectable[0]
        };
        let (lower, higher) = (detectable(noisy(0.02)), detectable(noisy(0.1)));
        println!(
            "{rate_hz} Hz: detectable torque {lower:.3} N·m at σ_ω 0.02 rad/s, {higher:.3} at 0.1"
        );
        // Not as the square (×25; the slow test alone gave ×19–25): with
        // the middle test about as the 1.5th power (×11).
        assert!(higher < 12.0 * lower, "{rate_hz} Hz: {lower} -> {higher}");
        // The slow and fast tests alone reported 2.24–2.35 N·m here: a
        // fault between their reach waited minutes for the slow test.
        assert!(higher < 1.2, "{rate_hz} Hz: {higher} N·m");
        for seed in [41, 42, 43] {
            let size = 1.5 * higher;
            let mut run = healthy_run(OTHER_THRUSTER, rate_hz, 9.0, noisy(0.1), seed);
            run.faults = vec![FaultSpec::step(FaultKind::Torque, size, 6.0, None)];
            let mut bank = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
            let mut detected_s = None;
            run.simulate(|rec| {
                let Ok(out) = bank.step(&rec.sample) else {
                    return;
                };
                // The first transition out of healthy, whatever it goes to.
                if out
                    .transition
                    .is_some_and(|tr| tr.from == DiagnosisState::Healthy)
                {
                    assert!(
                        rec.t_s >= 6.0,
                        "{rate_hz} Hz seed {seed}: flagged at {:.3} s",
                        rec.t_s
                    );
                    detected_s.get_or_insert(rec.t_s - 6.0);
                }
            });
            let delay = detected_s.unwrap_or(f64::INFINITY);
            println!("{rate_hz} Hz seed {seed}: {size:.3} N·m flagged after {delay:.3} s");
            assert!(
                delay <= 1.0,
                "{rate_hz} Hz seed {seed}: {size} N·m after {delay} s"
            );
        }
    }
}

/// The detectable sizes include what isolating a fault takes: ruling out a
/// speed-sensor error, whose signature is a torque on the speed's model
/// and moves SO3's estimate like a resistance on the current's, needs the
/// size beyond 4–5 standard errors of both trackers. Before, at 100 Hz
/// under ten times the noise, twice the reported torque took 1.72 s to
/// isolate on the paper thruster (1.5–2.5 s or never on 7 of 16 random
/// thrusters), and on a motor with six times the paper's resistance twice
/// the reported 0.005 Ω took 2.7 s at 1 kHz.
#[test]
fn a_fault_twice_the_detectable_size_is_isolated_within_a_second() {
    let resistive = ThrusterParams {
        rm: ThrusterParams::PAPER.rm * 6.0,
        ..ThrusterParams::PAPER
    };
    let thrusters = [
        ("paper", ThrusterParams::PAPER),
        ("other", OTHER_THRUSTER),
        ("resistive", resistive),
    ];
    for (name, params) in thrusters {
        for rate_hz in [1000.0, 100.0] {
            let healthy = healthy_run(params, rate_hz, 8.0, Noise::TEN_TIMES_LIGHT, 61);
            let count = count_alarms(&healthy, BankConfig::default().datasheet()).expect("bank");
            assert_eq!(count.alarms, 0, "{name} {rate_hz} Hz: {count:?}");
            for (k, kind) in FaultKind::ALL.into_iter().enumerate() {
                let size = 2.0 * count.detectable[k];
                let fault = FaultSpec::step(kind, size, 8.0, Some(14.0));
                let mut run = healthy_run(params, rate_hz, 20.0, Noise::TEN_TIMES_LIGHT, 62);
                run.faults = vec![fault];
                let (score, _) = score(&run, &fault);
                let case = format!("{name} {rate_hz} Hz, {kind:?} {size:.3}: {score:?}");
                assert_eq!(score.early_events, 0, "{case}");
                assert!(score.correctly_isolated(), "{case}");
                assert!(score.isolation_delay_s.is_some_and(|d| d <= 1.0), "{case}");
            }
        }
    }
}

/// A torque between the reach of a residual's fast test (3σ of a block) and
/// that of its slow one (tuned to the 0.01 N·m smallest fault, a threshold
/// of thousands of σ at this noise) is found by the middle test: about a fifth
/// of the fast test's detectable size, at σ_ω 0.1 rad/s on another
/// thruster, with a dynamic input and 1% of samples dropped, isolated as a
/// torque within 4 s at 1 kHz and 100 Hz (the slow test took 13–18 s for
/// twice this size, and did not flag this one within 24 s).
#[test]
fn a_torque_between_the_fast_and_slow_tests_reach_is_isolated_in_seconds() {
    let noise = Noise {
        speed_rad_s: 0.1,
        drop_probability: 0.01,
        ..Noise::TEN_TIMES_LIGHT
    };
    for rate_hz in [1000.0, 100.0] {
        for seed in [41, 42] {
            let mut run = healthy_run(OTHER_THRUSTER, rate_hz, 10.0, noise, seed);
            run.faults = vec![FaultSpec::step(FaultKind::Torque, 0.5, 5.0, None)];
            let mut bank = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
            let mut isolated_s = None;
            run.simulate(|rec| {
                let Ok(out) = bank.step(&rec.sample) else {
                    return;
                };
                if let Some(tr) = out.transition {
                    assert!(rec.t_s >= 5.0, "{rate_hz} Hz seed {seed}: {tr:?}");
                    if let DiagnosisState::Isolated(kind) = tr.to {
                        assert_eq!(kind, FaultKind::Torque, "{rate_hz} Hz seed {seed}");
                        isolated_s.get_or_insert(rec.t_s - 5.0);
                    }
                }
            });
            println!("{rate_hz} Hz seed {seed}: 0.5 N·m isolated after {isolated_s:?} s");
            assert!(
                isolated_s.is_some_and(|d| d <= 4.0),
                "{rate_hz} Hz seed {seed}: {isolated_s:?}"
            );
        }
    }
}

/// A speed-sensor error under 10× noise that has flagged only r₂ waits in
/// Detected (its pattern is the torque's column, which the sizes do not
/// support). When it ends, the measured speed steps back, and the impulse
/// through the mechanical model is one block of a large torque that the
/// sensor's slower tracker does not explain: that block alone must not
/// make it a torque fault. Another thruster, moving, 20% jitter, 1% of
/// samples dropped, three rates, six seeds.
#[test]
fn a_speed_sensor_error_ending_under_heavy_noise_is_never_called_another_kind() {
    for rate_hz in [1000.0, 250.0, 100.0] {
        let mut isolated_right = 0;
        for seed in 11..17 {
            let fault = FaultSpec::step(FaultKind::SpeedSensor, 0.5, 6.0, Some(10.0));
            let mut run = ThrusterRun::small_moving(vec![fault], rate_hz, seed);
            run.noise = Noise {
                jitter_fraction: 0.2,
                drop_probability: 0.01,
                ..Noise::TEN_TIMES_LIGHT
            };
            let mut bank = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
            run.simulate(|rec| {
                let Ok(out) = bank.step(&rec.sample) else {
                    return;
                };
                if let Some(DiagnosisState::Isolated(kind)) = out.transition.map(|tr| tr.to) {
                    assert_eq!(
                        kind,
                        FaultKind::SpeedSensor,
                        "{rate_hz} Hz seed {seed}: isolated at {:.3} s",
                        rec.t_s
                    );
                    isolated_right += 1;
                }
            });
        }
        println!("{rate_hz} Hz: isolated as the sensor in {isolated_right} of 6 runs");
        // The test is not passed by never isolating: r₁'s middle CUSUM sees
        // the error at every rate (without it, only at 1 kHz).
        assert!(isolated_right >= 5, "{rate_hz} Hz: {isolated_right} of 6");
    }
}

/// A NaN sample is rejected and its hole moves no residual by more than
/// its noise: the same run with and without NaN holes reports the same
/// state, and no alarm.
#[test]
fn rejected_samples_leave_holes_the_residuals_do_not_see() {
    let run = healthy_run(ThrusterParams::PAPER, 1000.0, 12.0, Noise::default(), 9);
    let mut clean = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
    let mut holed = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
    let mut worst: f64 = 0.0;
    let mut k = 0u64;
    let mut transitions = 0;
    run.simulate(|rec| {
        k += 1;
        let a = clean.step(&rec.sample).expect("accepted");
        // Three holes close together every 2 s, as in a flaky link.
        let hole = k % 2000 < 20 && k % 7 == 0;
        let sample = if hole {
            Sample {
                current_a: f64::NAN,
                ..rec.sample
            }
        } else {
            rec.sample
        };
        match holed.step(&sample) {
            Ok(b) => {
                worst = worst.max((a.residuals[0] - b.residuals[0]).abs());
                transitions += usize::from(b.transition.is_some());
            }
            Err(e) => assert!(hole, "{e}"),
        }
    });
    println!("largest r1 difference {worst:.2e} A");
    assert_eq!(transitions, 0);
    // r1's noise at this rate under light sensor noise is ~0.17 A.
    assert!(worst < 0.02, "a hole moved r1 by {worst} A");
}

/// The reported standard error describes the estimate's error: over a
/// steady fault the error is within 3 standard errors nearly always.
#[test]
fn standard_errors_cover_the_estimates() {
    for (kind, magnitude) in PAPER_SIZE {
        let fault = step(kind, magnitude);
        let run = noisy_run(ThrusterParams::PAPER, 1000.0, Noise::LIGHT, fault);
        let mut bank = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank");
        let (mut inside, mut total) = (0u32, 0u32);
        run.simulate(|rec| {
            let out = bank.step(&rec.sample).expect("accepted");
            if rec.t_s > 5.0 && rec.t_s < 8.5 && out.state.fault() == Some(kind) {
                let (estimate, _) = out.estimates.of(kind);
                let se = out.estimates.std_error_of(kind);
                assert!(se.is_finite() && se > 0.0, "{kind:?}: standard error {se}");
                total += 1;
                inside += u32::from((estimate - magnitude).abs() <= 3.0 * se);
            }
        });
        println!("{kind:?}: {inside} of {total} within 3σ");
        assert!(total > 3000, "{kind:?} isolated for {total} samples");
        assert!(f64::from(inside) >= 0.9 * f64::from(total), "{kind:?}");
    }
}
