//! Two faults at once (module docs of `fleetdiag_fdi::isolation`), on
//! realistic telemetry: light sensor noise, 1 kHz, the paper's input, both
//! thrusters, the default configuration. The second fault starts while the
//! first is on; the first ends while the second is on. The plants are their
//! datasheets, so commissioning is off.

use fleetdiag_fdi::{Bank, BankConfig, DiagnosisState, FaultKind, ThrusterParams};
use fleetdiag_sim::scenario::{FaultSpec, Noise, Signal, ThrusterRun};
use fleetdiag_sim::telemetry::OTHER_THRUSTER;

const FIRST: (f64, f64) = (3.0, 9.0);
const SECOND: (f64, f64) = (5.0, 12.0);

fn paper_size(kind: FaultKind) -> f64 {
    match kind {
        FaultKind::Torque => 0.2,
        FaultKind::Resistance => 0.1,
        FaultKind::SpeedSensor => 0.2,
    }
}

fn step(kind: FaultKind, (start_s, end_s): (f64, f64)) -> FaultSpec {
    FaultSpec::step(kind, paper_size(kind), start_s, Some(end_s))
}

/// What a run of two overlapping faults was labelled.
#[derive(Debug, Default)]
struct PairScore {
    /// Samples labelled one kind that is not acting while another is.
    wrong_single: usize,
    /// Samples of the overlap labelled one of the two kinds alone, and the
    /// latest such sample after the second onset, s.
    incomplete: usize,
    incomplete_until_s: f64,
    /// Overlap samples labelled with both kinds, and the worst relative
    /// RMS error of the two joint sizes over them.
    both: usize,
    worst_rms: f64,
    /// Overlap samples labelled unisolable with both kinds among the candidates.
    unisolable: usize,
    /// When the second fault, alone, was first labelled its own kind, s
    /// after the first fault ended.
    alone_after_s: Option<f64>,
}

fn score(params: ThrusterParams, first: FaultKind, second: FaultKind) -> PairScore {
    let run = ThrusterRun {
        params,
        noise: Noise::LIGHT,
        seed: 19,
        input_v: Signal::paper_input(),
        duration_s: 13.0,
        ..ThrusterRun::paper(vec![step(first, FIRST), step(second, SECOND)], 1000.0)
    };
    let mut bank = Bank::new(params, BankConfig::default().datasheet()).expect("bank builds");
    let mut s = PairScore::default();
    let mut squared = [(0.0, 0.0); 2];
    run.simulate(|rec| {
        let Ok(out) = bank.step(&rec.sample) else {
            return;
        };
        let truth = [
            rec.truth.torque_nm,
            rec.truth.resistance_ohm,
            rec.truth.speed_bias_rad_s,
        ];
        let acting = |k: FaultKind| truth[k.column()] != 0.0;
        let overlap = acting(first) && acting(second);
        let any = acting(first) || acting(second);
        match out.state {
            DiagnosisState::Isolated(k) if any && !acting(k) => s.wrong_single += 1,
            DiagnosisState::Isolated(_) if overlap => {
                s.incomplete += 1;
                s.incomplete_until_s = rec.t_s - SECOND.0;
            }
            DiagnosisState::Multiple(set) if overlap => {
                assert!(set.contains(first) && set.contains(second), "{set:?}");
                s.both += 1;
                for (sums, k) in squared.iter_mut().zip([first, second]) {
                    let (estimate, _) = out.estimates.of(k);
                    let t = truth[k.column()];
                    sums.0 += (estimate - t).powi(2);
                    sums.1 += t * t;
                }
            }
            DiagnosisState::Unisolable(c) if overlap && c.contains(first) && c.contains(second) => {
                s.unisolable += 1
            }
            DiagnosisState::Isolated(k) if k == second && rec.t_s >= FIRST.1 => {
                s.alone_after_s.get_or_insert(rec.t_s - FIRST.1);
            }
            _ => {}
        }
    });
    s.worst_rms = squared
        .iter()
        .map(|(e, t)| if *t > 0.0 { (e / t).sqrt() } else { 0.0 })
        .fold(0.0, f64::max);
    s
}

#[test]
fn overlapping_faults_are_both_identified_or_unisolable_never_a_wrong_single_kind() {
    use FaultKind::*;
    let overlap_samples = ((FIRST.1 - SECOND.0) * 1000.0) as usize;
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for (first, second) in [
            (Torque, SpeedSensor),
            (Torque, Resistance),
            (SpeedSensor, Torque),
            (Resistance, Torque),
            (SpeedSensor, Resistance),
        ] {
            let s = score(params, first, second);
            println!("{name} {first:?} then {second:?}: {s:?}");
            assert_eq!(s.wrong_single, 0, "{name} {first:?} + {second:?}");
            // One kind alone only until the second is detected.
            assert!(s.incomplete_until_s < 0.15, "{name} {first:?} + {second:?}");
            let labelled = s.both + s.unisolable + s.incomplete;
            assert!(labelled > overlap_samples * 98 / 100, "{s:?}");
            if s.both > 0 {
                assert!(s.worst_rms <= 0.05, "{name} {first:?} + {second:?}: {s:?}");
            }
            let alone = s.alone_after_s.expect("the second fault alone is labelled");
            assert!(alone <= 0.5, "{name} {first:?} + {second:?}: {alone} s");
        }
        // With torque first, the paper's pairs are told apart.
        for second in [SpeedSensor, Resistance] {
            let s = score(params, Torque, second);
            assert!(
                s.both > overlap_samples * 9 / 10,
                "{name} {second:?}: {s:?}"
            );
        }
    }
}
