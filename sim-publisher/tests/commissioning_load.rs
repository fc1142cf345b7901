//! Commissioning a thruster whose propeller load is not its datasheet's
//! (default configuration, dynamic input, the vehicle slowing from 1.45 to
//! 0.2 m/s, light noise): its J and Rm 5% high, and its load polynomial off
//! within `datasheet_tolerance` in one of two shapes.

use fleetdiag_fdi::{BankConfig, DiagnosisState, LearnedParameter, Parameter, ThrusterParams};
use fleetdiag_sim::scenario::Noise;
use fleetdiag_sim::telemetry::{self, OTHER_THRUSTER, healthy_run};

/// What one run's commissioning learned, and the alarms after it.
struct Outcome {
    ended_at_s: f64,
    ended_by_change: bool,
    parameters: Vec<LearnedParameter>,
    alarms: Vec<(f64, DiagnosisState)>,
}

fn commission(datasheet: ThrusterParams, plant: ThrusterParams, rate_hz: f64) -> Outcome {
    let mut run = healthy_run(plant, rate_hz, 90.0, Noise::LIGHT, 800);
    run.params = plant;
    let seen = telemetry::commission(&run, datasheet, BankConfig::default()).expect("bank");
    let (ended_at_s, baseline) = seen.ended.expect("commissioning ended in 90 s");
    Outcome {
        ended_at_s,
        ended_by_change: baseline.ended_by_change,
        parameters: baseline.parameters.to_vec(),
        alarms: seen.alarms,
    }
}

fn learned(o: &Outcome, p: Parameter) -> LearnedParameter {
    o.parameters[p as usize]
}

/// The load's two shapes of error: k₁ alone (the load at zero advance
/// ratio), and k₂ and k₄ in opposite directions (the advance ratio's
/// share; at these advance ratios, below ~0.2, nearly all k₂'s). With one
/// scale over the whole polynomial, the first ended commissioning "by
/// change" in 12 of 16 runs and raised 75 torque alarms in 90 s; the
/// second 14 of 16 and 90. Each scale must now be learned, the other
/// left at 1, with no change and no alarm.
#[test]
fn a_load_off_its_datasheet_is_learned_as_its_two_scales() {
    for (name, datasheet) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for shape in ["k1 +5%", "k2 -8%, k4 +8%"] {
            let mut plant = datasheet;
            plant.j *= 1.05;
            plant.rm *= 1.05;
            let (fixed, advance) = if shape.starts_with("k1") {
                plant.k[0] *= 1.05;
                (0.05, 0.0)
            } else {
                plant.k[1] *= 0.92;
                plant.k[3] *= 1.08;
                (0.0, -0.08)
            };
            for rate_hz in [1000.0, 100.0] {
                let o = commission(datasheet, plant, rate_hz);
                let what = format!("{name}, {shape}, {rate_hz} Hz");
                let s0 = learned(&o, Parameter::LoadScale);
                let sl = learned(&o, Parameter::AdvanceLoadScale);
                println!(
                    "{what}: ended at {:.2} s, s0 {:+.4} ± {:.4}, s_λ {:+.4} ± {:.4}, alarms {:?}",
                    o.ended_at_s,
                    s0.deviation(),
                    s0.std_error,
                    sl.deviation(),
                    sl.std_error,
                    o.alarms
                );
                assert!(!o.ended_by_change, "{what}: ended by change");
                assert!(o.alarms.is_empty(), "{what}: {:?}", o.alarms);
                assert!(s0.determined && !s0.beyond_tolerance, "{what}: {s0:?}");
                assert!((s0.deviation() - fixed).abs() < 0.005, "{what}: {s0:?}");
                assert!(sl.determined && !sl.beyond_tolerance, "{what}: {sl:?}");
                assert!((sl.deviation() - advance).abs() < 0.02, "{what}: {sl:?}");
                let j = learned(&o, Parameter::Inertia);
                assert!((j.deviation() - 0.05).abs() < 0.01, "{what}: {j:?}");
            }
        }
    }
}
