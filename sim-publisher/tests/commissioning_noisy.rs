//! Commissioning under heavy sensor noise: ten times the light noise, where
//! the data take more than a minute to determine the baseline, so that a
//! fault in the first minute of a thruster's stream meets a bank that is
//! still commissioning (default configuration, dynamic input and vehicle
//! speed, the other thruster).

use fleetdiag_fdi::{BankConfig, DiagnosisState, FaultKind, Parameter};
use fleetdiag_sim::paper::score_run;
use fleetdiag_sim::scenario::{FaultSpec, Noise};
use fleetdiag_sim::telemetry::{OTHER_THRUSTER, commission, healthy_run};

/// A 0.1 N·m torque and a 0.3 rad/s sensor error starting 20 s in, at
/// 1 kHz and 100 Hz: each ends commissioning by change and is isolated as
/// its own kind, nothing else. Their shift of the mechanical prediction
/// error is below the per-block change test's reference (the torque's
/// −0.76σ at 1 kHz); only the windows' sums find it (`change.rs`), and
/// without them both were learned as part of the baseline and never
/// reported.
#[test]
fn a_small_fault_while_commissioning_under_heavy_noise_is_not_learned() {
    for (kind, magnitude) in [(FaultKind::Torque, 0.1), (FaultKind::SpeedSensor, 0.3)] {
        for rate_hz in [1000.0, 100.0] {
            let fault = FaultSpec::step(kind, magnitude, 20.0, Some(30.0));
            let mut run = healthy_run(OTHER_THRUSTER, rate_hz, 30.0, Noise::TEN_TIMES_LIGHT, 31);
            run.faults = vec![fault];
            let seen = commission(&run, OTHER_THRUSTER, BankConfig::default()).expect("bank");
            let cut_at = seen.ended.map(|(t, b)| (t, b.ended_by_change));
            let isolated_at = seen
                .alarms
                .iter()
                .find(|(_, to)| *to == DiagnosisState::Isolated(kind))
                .map(|&(t, _)| t);
            let wrong: Vec<_> = seen
                .alarms
                .iter()
                .filter(|(_, to)| is_isolation(*to) && *to != DiagnosisState::Isolated(kind))
                .collect();
            let what = format!("{kind:?} at {rate_hz} Hz");
            println!("{what}: commissioning ended {cut_at:.2?}, isolated at {isolated_at:.2?}");
            let (at_s, by_change) = cut_at.expect("commissioning ended");
            assert!(
                by_change && (20.0..23.0).contains(&at_s),
                "{what}: {cut_at:?}"
            );
            assert!(
                isolated_at.is_some_and(|t| t < 28.0),
                "{what}: {isolated_at:?}"
            );
            assert!(wrong.is_empty(), "{what}: {wrong:?}");
        }
    }
}

/// The scorer counts alarms before a fault's onset, not commissioning's
/// start and end: a commissioning bank scores no early event on a fault it
/// then isolates (the start of commissioning at the first sample was
/// counted as one).
#[test]
fn the_scorer_does_not_count_commissioning_as_an_early_event() {
    let fault = FaultSpec::step(FaultKind::Torque, 0.3, 25.0, None);
    let mut run = healthy_run(OTHER_THRUSTER, 1000.0, 28.0, Noise::LIGHT, 7);
    run.faults = vec![fault];
    let (score, trace) = score_run(&run, &fault, BankConfig::default()).expect("run");
    assert_eq!(trace.states.first(), Some(&DiagnosisState::Commissioning));
    assert_eq!(score.early_events, 0, "{score:?}");
    assert!(score.correctly_isolated(), "{score:?}");
}

/// The window sums do not take a healthy thruster's own misfit for a
/// change: healthy runs of both thrusters at light and ten times the
/// noise, 1 kHz and 100 Hz, 80 s each, never end commissioning by change
/// and raise no alarm.
#[test]
fn healthy_noisy_commissioning_is_not_ended_by_change() {
    let thrusters = [
        ("paper", fleetdiag_fdi::ThrusterParams::PAPER),
        ("other", OTHER_THRUSTER),
    ];
    for (name, params) in thrusters {
        for (noise_name, noise) in [
            ("light", Noise::LIGHT),
            ("ten times", Noise::TEN_TIMES_LIGHT),
        ] {
            for rate_hz in [1000.0, 100.0] {
                let run = healthy_run(params, rate_hz, 80.0, noise, 701);
                let seen = commission(&run, params, BankConfig::default()).expect("bank");
                let by_change = seen.ended.is_some_and(|(_, b)| b.ended_by_change);
                let what = format!("{name} at {rate_hz} Hz, {noise_name} noise");
                assert!(!by_change, "{what}: ended by change");
                assert!(seen.alarms.is_empty(), "{what}: {:?}", seen.alarms);
            }
        }
    }
}

/// A motor whose flux is 5% above its datasheet (kw and km), with J and Rm
/// 5% high, under ten times the light noise: after the longest window kw's
/// standard error is still above its target (about 2.5 times at 1 kHz), but
/// its estimate is hundreds of standard errors from the datasheet's. It is
/// used, not the datasheet's value the data refute: with kw held at the
/// datasheet, Rm took kw's share at the mean operating point, and the same
/// runs raised 7 (1 kHz) and 3 (100 Hz) `detected` states in 25 s.
#[test]
fn a_significant_estimate_beats_the_datasheet_at_the_longest_window() {
    let datasheet = fleetdiag_fdi::ThrusterParams::PAPER;
    let mut plant = datasheet;
    plant.kw *= 1.05;
    plant.km *= 1.05;
    plant.j *= 1.05;
    plant.rm *= 1.05;
    for rate_hz in [1000.0, 100.0] {
        let mut run = healthy_run(plant, rate_hz, 90.0, Noise::TEN_TIMES_LIGHT, 800);
        run.params = plant;
        let seen = commission(&run, datasheet, BankConfig::default()).expect("bank");
        let alarms = seen.alarms;
        let what = format!("{rate_hz} Hz");
        let (at_s, baseline) = seen.ended.expect("commissioning ended in 90 s");
        let parameters = baseline.parameters;
        let kw = parameters[Parameter::BackEmf as usize];
        let rm = parameters[Parameter::ArmatureResistance as usize];
        println!("{what}: ended at {at_s:.2} s, kw {kw:?}, alarms {alarms:?}");
        assert!(kw.determined, "{what}: {kw:?}");
        assert!((kw.deviation() - 0.05).abs() < 0.002, "{what}: {kw:?}");
        assert!((rm.deviation() - 0.05).abs() < 0.002, "{what}: {rm:?}");
        assert!(alarms.is_empty(), "{what}: {alarms:?}");
    }
}

/// A big motor (τ = Lm/Rm = 0.28 ms, 350 A) at 50 Hz under ten times the
/// light noise, its inertia and resistance 5% above the datasheet: a 3 N·m
/// torque 30 s in ends commissioning by change before the inertia is
/// determined, and is isolated; once it has cleared, commissioning resumes
/// from the data before the fault, and nothing else is raised.
/// - Diagnosing on the half-learned model took the datasheet's inertia
///   error at every input step for a torque fault (0.15–1 N·m, 1–5 s after
///   the clear).
/// - The inductance fit starts only after the warm-up (the fault that ended
///   commissioning may be in its data); with the inertia exact, its first
///   block, still 3σ off from the fault's tail, made θ significant at
///   800 τ, and its correction raised a false resistance fault of 10% of Rm
///   0.1 s after the clear.
#[test]
fn the_fault_that_ended_commissioning_leaves_nothing_when_it_clears() {
    let params = fleetdiag_fdi::ThrusterParams {
        kv: 8.9e-4,
        j: 0.0387,
        rm: 0.439,
        lm: 1.31e-4,
        kw: 0.222,
        km: 0.222,
        ku: 40.5,
        diameter: 0.154,
        ..fleetdiag_fdi::ThrusterParams::PAPER
    };
    let noise = Noise {
        speed_quantum_rad_s: 0.05,
        current_quantum_a: 0.01,
        ..Noise::TEN_TIMES_LIGHT
    };
    for inertia in [1.0, 1.05] {
        let plant = fleetdiag_fdi::ThrusterParams {
            j: params.j * inertia,
            rm: params.rm * 1.05,
            ..params
        };
        let fault = FaultSpec::step(FaultKind::Torque, 3.0, 30.0, Some(36.0));
        let mut run = healthy_run(plant, 50.0, 50.0, noise, 958);
        run.faults = vec![fault];
        let seen = commission(&run, params, BankConfig::default()).expect("bank");
        let cut_at = seen.ended.map(|(t, b)| (t, b.ended_by_change));
        let resumed_at = seen.resumed.first().copied();
        let isolations: Vec<_> = seen
            .alarms
            .into_iter()
            .filter(|&(_, to)| is_isolation(to))
            .collect();
        let what = format!("inertia ×{inertia}");
        println!(
            "{what}: commissioning ended {cut_at:.2?}, resumed {resumed_at:.2?}; isolations {isolations:.2?}"
        );
        let (at_s, by_change) = cut_at.expect("commissioning ended");
        assert!(
            by_change && (30.0..31.0).contains(&at_s),
            "{what}: {cut_at:?}"
        );
        assert!(
            matches!(isolations.first(), Some(&(t, DiagnosisState::Isolated(FaultKind::Torque))) if t < 31.0),
            "{what}: {isolations:?}"
        );
        assert_eq!(isolations.len(), 1, "{what}: {isolations:?}");
        assert!(
            resumed_at.is_some_and(|t| (36.0..37.0).contains(&t)),
            "{what}: {resumed_at:?}"
        );
    }
}

/// Whether `state` names a fault: one kind, or two at once.
fn is_isolation(state: DiagnosisState) -> bool {
    matches!(
        state,
        DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_)
    )
}
