//! A thruster whose armature inductance Lm is off its model. The current's
//! time constant Lm/Rm (0.4 and 0.55 ms here) is not short against a 1 kHz
//! interval: an input step's transient and a moving current's lag depend on
//! Lm, far above the current's noise (`service/fdi/src/bank/transient.rs`).
//! Datasheet configuration, so that nothing but the bank's own handling of
//! the inductance stands between the mismatch and the tests.

use fleetdiag_fdi::{BankConfig, FaultKind, ThrusterParams};
use fleetdiag_sim::paper::score_run_on;
use fleetdiag_sim::scenario::{FaultSpec, Noise, ThrusterRun};
use fleetdiag_sim::telemetry::{
    OTHER_THRUSTER, commission, count_alarms_on, dynamic_input, dynamic_vehicle_speed, healthy_run,
};

fn with_inductance(params: ThrusterParams, factor: f64) -> ThrusterParams {
    ThrusterParams {
        lm: params.lm * factor,
        ..params
    }
}

#[test]
fn an_inductance_off_its_model_raises_no_alarm() {
    let cases = [
        (0.8, 1000.0),
        (1.2, 1000.0),
        (0.8, 10_000.0),
        (1.2, 10_000.0),
        (0.7, 2500.0),
        (1.3, 2500.0),
    ];
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for (factor, rate_hz) in cases {
            for (noise_name, noise) in [("light", Noise::LIGHT), ("heavy", Noise::TEN_TIMES_LIGHT)]
            {
                let run = healthy_run(with_inductance(params, factor), rate_hz, 40.0, noise, 811);
                let count = count_alarms_on(params, &run, BankConfig::default().datasheet())
                    .expect("bank builds");
                assert_eq!(
                    count.alarms, 0,
                    "{name}, Lm × {factor}, {rate_hz} Hz, {noise_name} noise: {count:?}"
                );
            }
        }
    }
}

#[test]
fn a_commissioned_thruster_with_its_inductance_off_raises_no_alarm() {
    for params in [ThrusterParams::PAPER, OTHER_THRUSTER] {
        for factor in [0.8, 1.2] {
            let run = healthy_run(
                with_inductance(params, factor),
                1000.0,
                60.0,
                Noise::LIGHT,
                812,
            );
            let seen = commission(&run, params, BankConfig::default()).expect("bank builds");
            assert!(seen.ended.is_some(), "Lm × {factor}: commissioning ended");
            assert!(seen.alarms.is_empty(), "Lm × {factor}: {:?}", seen.alarms);
        }
    }
}

#[test]
fn faults_on_a_thruster_with_its_inductance_off_are_isolated_as_their_kind() {
    let small = [
        (FaultKind::Torque, 0.05),
        (FaultKind::Resistance, 0.01),
        (FaultKind::SpeedSensor, 0.05),
    ];
    for factor in [0.8, 1.2] {
        for (kind, magnitude) in small {
            let fault = FaultSpec::step(kind, magnitude, 8.0, Some(14.0));
            let run = ThrusterRun {
                params: with_inductance(ThrusterParams::PAPER, factor),
                input_v: dynamic_input(20.0, 813),
                eta_m_s: dynamic_vehicle_speed(813),
                faults: vec![fault],
                rate_hz: 1000.0,
                duration_s: 20.0,
                noise: Noise::LIGHT,
                seed: 813,
                epoch_ns: 1_700_000_000_000_000_000,
            };
            let (score, _) = score_run_on(
                ThrusterParams::PAPER,
                &run,
                &fault,
                BankConfig::default().datasheet(),
            )
            .expect("run completes");
            let case = format!("Lm × {factor}, {kind:?} {magnitude}: {score:?}");
            assert_eq!(score.early_events, 0, "{case}");
            assert!(score.correctly_isolated(), "{case}");
            assert!(score.isolation_delay_s.is_some_and(|d| d <= 1.0), "{case}");
            assert!(score.rms_error_pct <= 10.0, "{case}");
        }
    }
}
