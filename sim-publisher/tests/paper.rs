//! Acceptance of the diagnosis core: the paper's Section 5 scenario at
//! 100 Hz, 1 kHz and 10 kHz, noise-free, and a second thruster with other
//! parameters, a moving vehicle and sensor noise.
//!
//! The plants here are their datasheets, so commissioning is off
//! (`BankConfig::datasheet`); it has its own tests in `commissioning.rs`.

use fleetdiag_fdi::{Bank, BankConfig, DiagnosisState, FaultKind, ThrusterParams};
use fleetdiag_sim::paper::{Trace, reproduce, score_run};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, Noise, Signal, ThrusterRun, small_thruster};
use fleetdiag_sim::telemetry::OTHER_THRUSTER;

/// Identification error allowed after settling, % of the amplitude:
/// 0.1 % from 1 kHz on, 1 % at 100 Hz (noise-free).
fn allowed_error_pct(rate_hz: f64) -> f64 {
    if rate_hz >= 1000.0 { 0.1 } else { 1.0 }
}

/// Seconds of `trace` in which the state named two kinds or none
/// (`unisolable`, `multiple`).
fn mixed_s(trace: &Trace, rate_hz: f64) -> f64 {
    let mixed = trace
        .states
        .iter()
        .filter(|s| {
            matches!(
                s,
                DiagnosisState::Unisolable(_) | DiagnosisState::Multiple(_)
            )
        })
        .count();
    mixed as f64 / rate_hz
}

fn check_paper_rate(rate_hz: f64) {
    for kind in FaultKind::ALL {
        let (score, trace) = reproduce(kind, rate_hz).expect("bank builds");
        println!("{score:?}");
        assert!(
            score.correctly_isolated() && score.isolated_as.len() == 1,
            "{kind:?} at {rate_hz} Hz isolated as {:?}",
            score.isolated_as
        );
        let mixed = mixed_s(&trace, rate_hz);
        assert_eq!(
            mixed, 0.0,
            "{kind:?} at {rate_hz} Hz: {mixed} s unisolable or multiple"
        );
        assert_eq!(
            score.early_events, 0,
            "{kind:?} at {rate_hz} Hz: event before onset"
        );
        assert!(
            score.cleared_after_end,
            "{kind:?} at {rate_hz} Hz not cleared after its end"
        );
        assert!(
            score.max_error_pct <= allowed_error_pct(rate_hz),
            "{kind:?} at {rate_hz} Hz: max error {:.3}% of amplitude",
            score.max_error_pct
        );
    }
}

#[test]
fn paper_scenario_at_100_hz() {
    check_paper_rate(100.0);
}

#[test]
fn paper_scenario_at_1_khz() {
    check_paper_rate(1000.0);
}

#[test]
fn paper_scenario_at_10_khz() {
    check_paper_rate(10_000.0);
}

#[test]
fn healthy_paper_thruster_raises_nothing_at_any_rate() {
    for rate_hz in [50.0, 100.0, 1000.0, 10_000.0] {
        let run = ThrusterRun::paper(Vec::new(), rate_hz);
        let mut bank =
            Bank::new(run.params, BankConfig::default().datasheet()).expect("bank builds");
        let mut events = Vec::new();
        run.simulate(|rec| {
            let out = bank.step(&rec.sample).expect("accepted");
            if let Some(t) = out.transition {
                events.push((rec.t_s, t.to));
            }
        });
        assert!(
            events.is_empty(),
            "healthy run at {rate_hz} Hz raised {events:?}"
        );
    }
}

#[test]
fn sample_rate_changing_between_samples_keeps_identification() {
    // Samples alternate 0.7 ms and 1.3 ms apart: the interval constants are
    // recomputed whenever h changes, so the estimate stays exact.
    let fault = fleetdiag_sim::scenario::paper_fault(FaultKind::SpeedSensor);
    let run = ThrusterRun::paper(vec![fault], 1000.0);
    let mut bank = Bank::new(run.params, BankConfig::default().datasheet()).expect("bank builds");
    let mut plant =
        fleetdiag_sim::plant::Plant::at_equilibrium(run.params, run.input_v.at(0.0), 0.0);
    let mut t = 0.0;
    let mut k = 0u64;
    let mut worst: f64 = 0.0;
    let mut isolated = None;
    while t < 9.0 {
        let truth = fault.value(t);
        let sample = fleetdiag_fdi::Sample {
            t_ns: (t * 1e9).round() as i64,
            input_v: run.input_v.at(t),
            omega_rad_s: plant.omega_rad_s + truth,
            current_a: plant.current_a,
            eta_m_s: 0.0,
        };
        let out = bank.step(&sample).expect("accepted");
        if let Some(kind) = out.state.fault() {
            isolated.get_or_insert(kind);
        }
        if t > 4.5 {
            worst = worst.max((out.estimates.speed_bias_rad_s - truth).abs());
        }
        let h = if k % 2 == 0 { 0.7e-3 } else { 1.3e-3 };
        plant.advance(t, h, sample.input_v, |_| 0.0, |_| Default::default());
        t = (sample.t_ns as f64 + h * 1e9).round() * 1e-9;
        k += 1;
    }
    assert_eq!(isolated, Some(FaultKind::SpeedSensor));
    assert!(
        worst / 0.2 < 0.01,
        "error {:.3}% with a varying rate",
        100.0 * worst / 0.2
    );
}

/// A resistance rising by 30% of Rm over 5 s (the paper's shape at three
/// times its size) under light noise and the paper's moving input, at 100
/// and 50 Hz, on both thrusters: one episode of `resistance`, never two
/// kinds. The current drifts between the samples as R̃ rises; taken for
/// jumps that settle, that drift read as a torque on (18) and the episode
/// went `unisolable` for 2.7–3.7 s (module docs of `discrete`).
#[test]
fn a_resistance_rising_fast_stays_one_resistance_episode_at_low_rates() {
    let config = BankConfig::default().datasheet();
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for rate_hz in [100.0, 50.0] {
            let fault = FaultSpec {
                kind: FaultKind::Resistance,
                shape: FaultShape::SmoothStep { rise_s: 5.0 },
                magnitude: 0.3 * params.rm,
                start_s: 5.0,
                end_s: None,
            };
            let run = ThrusterRun {
                params,
                faults: vec![fault],
                duration_s: 15.0,
                noise: Noise::LIGHT,
                seed: 21,
                ..ThrusterRun::paper(vec![], rate_hz)
            };
            let (score, trace) = score_run(&run, &fault, config).expect("bank builds");
            let mixed = mixed_s(&trace, rate_hz);
            println!("{name} {rate_hz} Hz: {score:?}, {mixed} s mixed");
            assert_eq!(
                score.isolated_as,
                vec![FaultKind::Resistance],
                "{name} at {rate_hz} Hz"
            );
            assert_eq!(
                mixed, 0.0,
                "{name} at {rate_hz} Hz: {mixed} s unisolable or multiple"
            );
            assert!(
                score.rms_error_pct <= 2.0,
                "{name} at {rate_hz} Hz: RMS error {:.2}%",
                score.rms_error_pct
            );
        }
    }
}

#[test]
fn second_thruster_moving_vehicle_light_noise_default_config() {
    let config = BankConfig::default().datasheet();
    let faults = [
        (FaultKind::Torque, FaultShape::Step, 0.1),
        (FaultKind::Resistance, FaultShape::Ramp { rise_s: 1.0 }, 0.2),
        (FaultKind::SpeedSensor, FaultShape::Step, 0.5),
    ];
    for (seed, (kind, shape, magnitude)) in faults.into_iter().enumerate() {
        let fault = FaultSpec {
            kind,
            shape,
            magnitude,
            start_s: 4.0,
            end_s: Some(8.0),
        };
        let tau = std::f64::consts::TAU;
        let run = ThrusterRun {
            params: small_thruster(),
            input_v: Signal::Sines {
                offset: 6.0,
                terms: vec![(0.8, 0.7 / tau, 0.0), (0.3, 2.3 / tau, 1.0)],
            },
            eta_m_s: Signal::Sines {
                offset: 0.8,
                terms: vec![(0.3, 0.2 / tau, 0.0)],
            },
            faults: vec![fault],
            rate_hz: 1000.0,
            duration_s: 10.0,
            noise: Noise {
                speed_rad_s: 0.002,
                current_a: 0.005,
                ..Noise::default()
            },
            seed: seed as u64 + 7,
            epoch_ns: 1_700_000_000_000_000_000,
        };
        let (score, _) = score_run(&run, &fault, config).expect("bank builds");
        println!("{score:?}");
        assert!(
            score.correctly_isolated(),
            "{kind:?} isolated as {:?}",
            score.isolated_as
        );
        assert_eq!(score.early_events, 0, "{kind:?}: false alarm before onset");
        assert!(score.cleared_after_end, "{kind:?} not cleared");
        // Noise passes the SO's 200/s (torque, resistance) and 20/s (speed)
        // bandwidths: the RMS error is the meaningful figure here.
        assert!(
            score.rms_error_pct <= 5.0,
            "{kind:?}: RMS error {:.2}%",
            score.rms_error_pct
        );
        assert!(
            score.max_error_pct <= 20.0,
            "{kind:?}: max error {:.2}%",
            score.max_error_pct
        );
    }
}

#[test]
fn paper_gain_for_so1_is_refused_with_theorem_1() {
    let mut config = BankConfig::default().datasheet();
    config.envelope.max_resistance_ohm = 0.1;
    config.envelope.max_current_a = Some(171.0);
    config.observers.resistance.fixed = Some(fleetdiag_fdi::FixedGain {
        g: 5000.0,
        delta: 1.0,
    });
    let err = Bank::new(ThrusterParams::PAPER, config).expect_err("g = 5000 < R~·I/Lm");
    let msg = err.to_string();
    assert!(
        msg.contains("Theorem 1") && msg.contains("g = 5000"),
        "{msg}"
    );
    // A gain above the bound is accepted.
    config.observers.resistance.fixed = Some(fleetdiag_fdi::FixedGain {
        g: 1e5,
        delta: 100.0,
    });
    assert!(Bank::new(ThrusterParams::PAPER, config).is_ok());
}
