//! Commissioning on realistic telemetry (module docs of
//! `fleetdiag_fdi::commissioning`): light sensor noise, 1 kHz, the default
//! configuration, plants that do not match their datasheet, both thrusters,
//! the paper's input and a dynamic one with steps and vehicle speed.

use fleetdiag_fdi::{
    Bank, BankConfig, BankDesign, Baseline, DiagnosisState, FaultKind, LearnedParameter, Output,
    Parameter, ThrusterParams,
};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, Noise, Signal, ThrusterRun};
use fleetdiag_sim::telemetry::{OTHER_THRUSTER, dynamic_input, dynamic_vehicle_speed};

/// The datasheet with J and Rm 5 % low: the plant is 5 % above it.
fn five_percent_off(datasheet: ThrusterParams) -> ThrusterParams {
    ThrusterParams {
        j: datasheet.j * 1.05,
        rm: datasheet.rm * 1.05,
        ..datasheet
    }
}

fn run(
    plant: ThrusterParams,
    dynamic: bool,
    faults: Vec<FaultSpec>,
    duration_s: f64,
) -> ThrusterRun {
    let mut run = ThrusterRun {
        params: plant,
        noise: Noise::LIGHT,
        seed: 23,
        input_v: Signal::paper_input(),
        duration_s,
        ..ThrusterRun::paper(faults, 1000.0)
    };
    if dynamic {
        run.input_v = dynamic_input(duration_s, 23);
        run.eta_m_s = dynamic_vehicle_speed(23);
    }
    run
}

/// The baseline `bank` concluded commissioning with at the step that gave
/// `out`, if it did then.
fn concluded(bank: &Bank, out: &Output) -> Option<Baseline> {
    out.transition
        .filter(|t| t.from == DiagnosisState::Commissioning)
        .map(|_| {
            bank.baseline()
                .cloned()
                .expect("a concluded commissioning has a baseline")
        })
}

/// What a bank did over a run.
#[derive(Debug, Default)]
struct Outcome {
    commissioned_at_s: Option<f64>,
    parameters: Vec<LearnedParameter>,
    /// Transitions out of Healthy after commissioning, before any fault.
    false_alarms: usize,
    /// While the fault acts (after its first 0.5 s): samples labelled its
    /// kind, another kind, and the relative RMS error of its size.
    right: usize,
    wrong: usize,
    rms: f64,
}

fn diagnose(datasheet: ThrusterParams, run: &ThrusterRun, config: BankConfig) -> Outcome {
    let mut bank = Bank::new(datasheet, config).expect("bank builds");
    let mut o = Outcome::default();
    let fault = run.faults.first().copied();
    let (mut squared, mut truth_squared) = (0.0, 0.0);
    run.simulate(|rec| {
        let Ok(out) = bank.step(&rec.sample) else {
            return;
        };
        if let Some(b) = concluded(&bank, &out) {
            o.commissioned_at_s = Some(rec.t_s);
            o.parameters = b.parameters.to_vec();
        }
        if let Some(t) = out.transition {
            let before_fault = fault.is_none_or(|f| rec.t_s < f.start_s);
            let alarm = matches!(t.from, DiagnosisState::Healthy | DiagnosisState::Cleared)
                && t.to.is_active();
            if alarm && before_fault && o.commissioned_at_s.is_some() {
                o.false_alarms += 1;
            }
        }
        let Some(f) = fault else { return };
        let size = f.value(rec.t_s);
        if size == 0.0 || rec.t_s < f.start_s + 0.5 {
            return;
        }
        match out.state {
            DiagnosisState::Isolated(k) if k == f.kind => {
                o.right += 1;
                let (estimate, _) = out.estimates.of(k);
                squared += (estimate - size).powi(2);
                truth_squared += size * size;
            }
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) => o.wrong += 1,
            _ => {}
        }
    });
    o.rms = if truth_squared > 0.0 {
        (squared / truth_squared).sqrt()
    } else {
        0.0
    };
    o
}

fn learned(o: &Outcome, p: Parameter) -> LearnedParameter {
    *o.parameters
        .iter()
        .find(|l| l.parameter == p)
        .expect("every parameter is reported")
}

#[test]
fn a_plant_off_its_datasheet_is_learned_within_1_percent_and_raises_no_alarm() {
    for (name, datasheet) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for dynamic in [false, true] {
            let plant = five_percent_off(datasheet);
            let o = diagnose(
                datasheet,
                &run(plant, dynamic, vec![], 40.0),
                BankConfig::default(),
            );
            println!("{name} dynamic {dynamic}: {o:?}");
            let at = o.commissioned_at_s.expect("commissioned");
            assert!(at < 30.0, "{at}");
            assert_eq!(o.false_alarms, 0, "{name} dynamic {dynamic}");
            for (p, truth) in [
                (Parameter::ArmatureResistance, plant.rm),
                (Parameter::Inertia, plant.j),
            ] {
                let l = learned(&o, p);
                assert!(l.determined && !l.beyond_tolerance, "{l:?}");
                assert!(
                    (l.learned - truth).abs() <= 0.01 * truth,
                    "{name}: {l:?} vs {truth}"
                );
                assert!((l.deviation() - 0.05).abs() < 0.01, "{l:?}");
                assert!(l.std_error < 0.01 * truth, "{l:?}");
            }
            // What did not move is learned where it is.
            for p in [Parameter::BackEmf, Parameter::LoadScale] {
                assert!(
                    learned(&o, p).deviation().abs() < 0.01,
                    "{:?}",
                    learned(&o, p)
                );
            }
        }
    }
}

#[test]
fn faults_on_a_commissioned_baseline_are_isolated_and_sized_against_it() {
    for (name, datasheet) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for (kind, magnitude) in [
            (FaultKind::Torque, 0.2),
            (FaultKind::Resistance, 0.1),
            (FaultKind::SpeedSensor, 0.2),
        ] {
            for dynamic in [false, true] {
                let fault = FaultSpec::step(kind, magnitude, 32.0, Some(38.0));
                let plant = five_percent_off(datasheet);
                let o = diagnose(
                    datasheet,
                    &run(plant, dynamic, vec![fault], 40.0),
                    BankConfig::default(),
                );
                println!(
                    "{name} {kind:?} dynamic {dynamic}: right {} wrong {} rms {:.4}",
                    o.right, o.wrong, o.rms
                );
                assert_eq!(o.false_alarms, 0, "{name} {kind:?}");
                assert_eq!(o.wrong, 0, "{name} {kind:?}");
                assert!(o.right > 5000, "{name} {kind:?}: {o:?}");
                // The other thruster's speed-sensor estimate is 2.0–2.5 % RMS
                // on its own exact datasheet already (the weaker motor's r₁).
                let limit = if name == "other" && kind == FaultKind::SpeedSensor {
                    0.03
                } else {
                    0.02
                };
                assert!(
                    o.rms <= limit,
                    "{name} {kind:?} dynamic {dynamic}: {}",
                    o.rms
                );
            }
        }
    }
}

#[test]
fn without_commissioning_a_resistance_off_its_datasheet_is_a_resistance_fault() {
    let plant = ThrusterParams {
        rm: ThrusterParams::PAPER.rm * 1.05,
        ..ThrusterParams::PAPER
    };
    let mut bank =
        Bank::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("bank");
    let (mut isolated, mut other, mut sum, mut n) = (0, 0, 0.0, 0.0);
    run(plant, true, vec![], 20.0).simulate(|rec| {
        let Ok(out) = bank.step(&rec.sample) else {
            return;
        };
        match out.state {
            DiagnosisState::Isolated(FaultKind::Resistance) => {
                isolated += 1;
                sum += out.estimates.resistance_ohm;
                n += 1.0;
            }
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) => other += 1,
            _ => {}
        }
    });
    let mean = sum / n;
    println!("isolated {isolated}, other {other}, mean {mean}");
    assert_eq!(other, 0);
    assert!(isolated > 15_000);
    assert!((mean - 0.0325).abs() <= 0.05 * 0.0325, "{mean}");
}

#[test]
fn a_thruster_faulty_from_the_start_is_not_learned_as_normal() {
    let fault = FaultSpec::step(FaultKind::Resistance, 0.1, 0.0, None);
    let o = diagnose(
        ThrusterParams::PAPER,
        &run(ThrusterParams::PAPER, true, vec![fault], 30.0),
        BankConfig::default(),
    );
    let rm = learned(&o, Parameter::ArmatureResistance);
    println!("{rm:?} {o:?}");
    // Reported as the deviation it is, and left to the diagnosis.
    assert!(
        rm.beyond_tolerance && (rm.deviation() - 0.1 / 0.65).abs() < 0.01,
        "{rm:?}"
    );
    assert_eq!(rm.in_use(), ThrusterParams::PAPER.rm);
    assert_eq!(o.wrong, 0);
    assert!(o.right > 15_000, "{o:?}");
    assert!(o.rms < 0.02, "{o:?}");
}

#[test]
fn a_steady_input_does_not_determine_the_inertia_and_leaves_it_at_the_datasheet() {
    let mut config = BankConfig::default();
    config.commissioning.max_window_s = 15.0;
    let plant = five_percent_off(ThrusterParams::PAPER);
    let mut steady = run(plant, false, vec![], 25.0);
    steady.input_v = Signal::constant(5.0);
    let o = diagnose(ThrusterParams::PAPER, &steady, config);
    println!("{o:?}");
    let at = o
        .commissioned_at_s
        .expect("commissioned at the window's end");
    assert!((15.0..17.0).contains(&at), "{at}");
    let j = learned(&o, Parameter::Inertia);
    assert!(
        !j.determined && j.in_use() == ThrusterParams::PAPER.j,
        "{j:?}"
    );
    // Rm·I + kw·ω is all a steady point gives: Rm alone, kw held.
    let kw = learned(&o, Parameter::BackEmf);
    assert!(!kw.determined, "{kw:?}");
    let rm = learned(&o, Parameter::ArmatureResistance);
    assert!(
        rm.determined && (rm.learned - plant.rm).abs() < 0.002 * plant.rm,
        "{rm:?}"
    );
    assert_eq!(o.false_alarms, 0);
}

#[test]
fn a_fault_starting_while_commissioning_ends_it_and_is_diagnosed_not_learned() {
    for (kind, shape, magnitude) in [
        (FaultKind::Torque, FaultShape::Step, 0.2),
        (FaultKind::SpeedSensor, FaultShape::Step, 0.2),
        (
            FaultKind::Resistance,
            FaultShape::SmoothStep { rise_s: 5.0 },
            0.1,
        ),
    ] {
        let fault = FaultSpec {
            kind,
            shape,
            magnitude,
            start_s: 5.0,
            end_s: Some(14.0),
        };
        let plant = five_percent_off(ThrusterParams::PAPER);
        let run = run(plant, true, vec![fault], 15.0);
        let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
        let (mut ended, mut wrong, mut right_after_s) = (None, 0, None);
        run.simulate(|rec| {
            let Ok(out) = bank.step(&rec.sample) else {
                return;
            };
            if let Some(b) = concluded(&bank, &out) {
                ended = Some((rec.t_s, b.ended_by_change, b.parameters));
            }
            match out.state {
                DiagnosisState::Isolated(k) if k == kind => {
                    right_after_s.get_or_insert(rec.t_s - fault.start_s);
                }
                DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) => wrong += 1,
                _ => {}
            }
        });
        let (at_s, by_change, parameters) = ended.expect("commissioning ended");
        println!("{kind:?}: ended at {at_s:.3} s, isolated after {right_after_s:?} s");
        assert!(by_change && (5.0..5.5).contains(&at_s), "{kind:?}: {at_s}");
        assert_eq!(wrong, 0, "{kind:?}");
        // The tests decide from the commissioned model's first blocks on,
        // against the noise commissioning measured (they waited out a fresh
        // 1 s warm-up before, and isolated after 1.1-2 s).
        assert!(
            right_after_s.is_some_and(|s| s < 0.8),
            "{kind:?}: {right_after_s:?}"
        );
        // What was learned before the fault is the plant's.
        let rm = parameters[Parameter::ArmatureResistance as usize];
        assert!((rm.learned - plant.rm).abs() < 0.01 * plant.rm, "{rm:?}");
    }
}

/// The data a fault cut commissioning short on are those before the fault
/// began, not before it was found: the change test's rise to its threshold
/// (blocks of faulty data) stays out of the fit. Two runs with the same
/// noise whose different faults start at the same instant, one found in
/// the electrical group and one in the mechanical, are found at different
/// times but learn the same baseline, to the bit.
#[test]
fn a_fault_cutting_commissioning_short_leaves_the_baseline_of_the_data_before_it() {
    let plant = five_percent_off(ThrusterParams::PAPER);
    let baseline_after = |kind: FaultKind, magnitude: f64| {
        let fault = FaultSpec::step(kind, magnitude, 5.0, None);
        let run = run(plant, true, vec![fault], 6.0);
        let mut bank = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
        let mut ended = None;
        run.simulate(|rec| {
            let Ok(out) = bank.step(&rec.sample) else {
                return;
            };
            if let Some(b) = concluded(&bank, &out) {
                ended = Some((rec.t_s, b));
            }
        });
        ended.expect("commissioning ended")
    };
    // The torque is small enough to take several blocks to find.
    let (torque_at_s, torque) = baseline_after(FaultKind::Torque, 0.02);
    let (resistance_at_s, resistance) = baseline_after(FaultKind::Resistance, 0.01);
    println!("ended at {torque_at_s:.3} s (torque), {resistance_at_s:.3} s (resistance)");
    assert!(torque.ended_by_change && resistance.ended_by_change);
    assert_ne!(torque_at_s, resistance_at_s, "found at the same instant");
    assert_eq!(torque.window_s, resistance.window_s);
    for (a, b) in torque.parameters.iter().zip(&resistance.parameters) {
        assert_eq!(a.learned.to_bits(), b.learned.to_bits(), "{a:?} {b:?}");
    }
}

/// A fault that cuts commissioning short on a smaller thruster, under a
/// moving input and vehicle speed, with noise, jitter and drops, and then
/// ends: the baseline of the few seconds before it is the plant's (the
/// current's noise leaves kw undetermined, and the load and inertia are
/// then fitted with the datasheet's km, as the baseline uses it), so the
/// fault is isolated as its own kind, cleared after it ends, and nothing
/// else is reported. The fault is in the data from the commissioned
/// model's first sample, through its noise warm-up, where no test can flag
/// it: the input path λ must not be learned there after a change ended
/// commissioning (a resistance fault's innovation level leaked into it as
/// λ = 1 at 250 and 100 Hz, and the input path's error then flagged r₂
/// along the input's moves).
#[test]
fn a_short_baseline_under_a_moving_input_diagnoses_a_fault_to_its_end() {
    let plant = fleetdiag_sim::scenario::small_thruster();
    // At 100 Hz a 10 ms block holds one sample and the inertia's own
    // standard error is 0.13%: it is held to 0.3% there, to 0.05% above.
    let cases = [
        (FaultKind::Torque, 0.03, 1000.0, 5e-4),
        (FaultKind::Torque, 0.03, 250.0, 5e-4),
        (FaultKind::Torque, 0.03, 100.0, 3e-3),
        (FaultKind::Resistance, 0.15, 1000.0, 5e-4),
        (FaultKind::Resistance, 0.15, 250.0, 5e-4),
        (FaultKind::Resistance, 0.15, 100.0, 3e-3),
        (FaultKind::SpeedSensor, 0.5, 1000.0, 5e-4),
        (FaultKind::SpeedSensor, 0.5, 250.0, 5e-4),
        (FaultKind::SpeedSensor, 0.5, 100.0, 3e-3),
    ];
    for (kind, magnitude, rate_hz, inertia_tolerance) in cases {
        let fault = FaultSpec::step(kind, magnitude, 6.0, Some(10.0));
        let run = ThrusterRun::small_moving(vec![fault], rate_hz, 12);
        let mut bank = Bank::new(plant, BankConfig::default()).expect("bank");
        let (mut baseline, mut isolated_at, mut cleared_at) = (None, None, None);
        let mut wrong = Vec::new();
        run.simulate(|rec| {
            let Ok(out) = bank.step(&rec.sample) else {
                return;
            };
            if let Some(t) = out.transition {
                match (t.from, t.to) {
                    (DiagnosisState::Commissioning, _) => baseline = concluded(&bank, &out),
                    (_, DiagnosisState::Isolated(k)) if k == kind => {
                        isolated_at.get_or_insert(rec.t_s);
                    }
                    (_, DiagnosisState::Cleared) => cleared_at = Some(rec.t_s),
                    (_, to @ (DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_)))
                    | (_, to @ DiagnosisState::Unisolable(_)) => wrong.push((rec.t_s, to)),
                    _ => {}
                }
            }
        });
        let what = format!("{kind:?} at {rate_hz} Hz");
        let baseline = baseline.expect("commissioned");
        assert!(baseline.ended_by_change, "{what}");
        let load = baseline.parameters[Parameter::LoadScale as usize];
        let inertia = baseline.parameters[Parameter::Inertia as usize];
        assert!((load.learned - 1.0).abs() < 1e-4, "{what}: {load:?}");
        assert!(
            (inertia.learned - plant.j).abs() < inertia_tolerance * plant.j,
            "{what}: {inertia:?}"
        );
        assert!(wrong.is_empty(), "{what}: {wrong:?}");
        // The plant holds its input between samples.
        assert_eq!(bank.input_ramp(), 0.0, "{what}: the input path");
        assert!(
            isolated_at.is_some_and(|t| t < 7.5),
            "{what}: {isolated_at:?}"
        );
        assert!(
            cleared_at.is_some_and(|t| (10.0..11.0).contains(&t)),
            "{what}: {cleared_at:?}"
        );
    }
}

/// A thruster held at one input while the vehicle starts to move, sampled
/// at 100 Hz (natively, and a 1 kHz loop thinned to every 10th sample):
/// nothing changed, so commissioning must not end "by change". A block of
/// one sample has its own current noise in both its regressor Ī and its
/// innovation; ordinary least squares fitted it as δRm ≈ −Rm (δkw making
/// up for it at the operating point), and the first speed change of the
/// moving vehicle then broke that fit's prediction by 6σ (ended by change
/// 0.12 s after the vehicle started). The instruments remove it.
#[test]
fn a_vehicle_starting_to_move_at_a_held_input_is_no_change() {
    let plant = fleetdiag_sim::scenario::small_thruster();
    for (rate_hz, decimation) in [(100.0, 1), (1000.0, 10)] {
        let run = ThrusterRun {
            input_v: Signal::constant(12.0),
            eta_m_s: Signal::Ramp {
                from: 0.0,
                to: 0.8,
                start_s: 3.0,
                end_s: 11.0,
            },
            duration_s: 20.0,
            noise: Noise {
                decimation,
                ..Noise::LIGHT
            },
            ..ThrusterRun::small_moving(vec![], rate_hz, 12)
        };
        let mut bank = Bank::new(plant, BankConfig::default()).expect("bank");
        let mut ended = None;
        run.simulate(|rec| {
            if let Ok(out) = bank.step(&rec.sample) {
                if ended.is_none() {
                    ended = concluded(&bank, &out).map(|b| (rec.t_s, b));
                }
            }
        });
        let what = format!("{rate_hz} Hz thinned to 1/{decimation}");
        if let Some((at_s, baseline)) = ended {
            assert!(
                !baseline.ended_by_change,
                "{what}: ended by change at {at_s:.2} s"
            );
        }
    }
}

/// A gateway that sends every 10th sample of a 1 kHz loop (100 Hz) while
/// the input moves: between samples the input moved by λ ≈ 0.9 of the next
/// sample's change, which the bank learns (`observers.input_path = "auto"`).
/// Commissioning fits λ with the electrical parameters: without it, the
/// input path's error entered both models' innovations along the input's
/// moves and was learned as inertia (+9.5 % on the paper thruster) or
/// taken for a change 1–2 s in, and the diagnosis then false-alarmed.
/// Healthy for 50 s: no event but the baseline's, which is not cut by a
/// change, and λ from the start. With a fault at 8 s (cutting
/// commissioning short): isolated as its kind and cleared, then
/// commissioning resumes; nothing else.
#[test]
fn a_thinned_stream_under_a_moving_input_commissions_with_its_input_path() {
    let small = fleetdiag_sim::scenario::small_thruster();
    // The small thruster's mission (`ThrusterRun::small_moving`) over
    // `duration_s`; the paper thruster's input walks over its own range.
    let thinned = |params: ThrusterParams, faults: Vec<FaultSpec>, duration_s: f64| {
        let (start, step_std, min, max) = if params == small {
            (12.0, 0.6, 6.0, 18.0)
        } else {
            (5.0, 0.3, 2.0, 8.0)
        };
        ThrusterRun {
            params,
            input_v: Signal::RandomWalk {
                start,
                step_std,
                min,
                max,
                interval_s: 0.5,
                knots: Default::default(),
            }
            .realise(duration_s, 12),
            duration_s,
            noise: Noise {
                decimation: 10,
                ..Noise::LIGHT
            },
            ..ThrusterRun::small_moving(faults, 1000.0, 12)
        }
    };
    for (name, params) in [("small", small), ("paper", ThrusterParams::PAPER)] {
        let run = thinned(params, vec![], 50.0);
        let mut bank = Bank::new(params, BankConfig::default()).expect("bank");
        let mut events = Vec::new();
        let mut baseline = None;
        run.simulate(|rec| {
            let Ok(out) = bank.step(&rec.sample) else {
                return;
            };
            if let Some(b) = concluded(&bank, &out) {
                baseline = Some((rec.t_s, b, bank.input_ramp()));
            } else if let Some(t) = out.transition {
                events.push((rec.t_s, t.to));
            }
        });
        let (at_s, b, lambda) = baseline.expect("commissioned");
        println!("{name}: concluded at {at_s:.2} s, λ {lambda:.3}, events {events:?}");
        assert!(!b.ended_by_change, "{name}: cut by a change at {at_s:.2} s");
        assert!(
            events
                .iter()
                .all(|(_, to)| *to == DiagnosisState::Commissioning),
            "{name}: {events:?}"
        );
        assert!(
            (0.8..=1.0).contains(&lambda),
            "{name}: λ {lambda} at the baseline"
        );
        let j = b.parameters[Parameter::Inertia as usize];
        assert!(j.deviation().abs() < 0.01, "{name}: {j:?}");
        // Stored with the baseline, and a restored bank resumes with it.
        assert_eq!(b.input_ramp, lambda, "{name}");
        let design = BankDesign::new(params, BankConfig::default()).expect("design");
        let restored = Bank::with_baseline(design, b).expect("restored");
        assert_eq!(restored.input_ramp(), lambda, "{name}");
    }
    for (kind, magnitude) in [
        (FaultKind::Torque, 0.03),
        (FaultKind::Resistance, 0.15),
        (FaultKind::SpeedSensor, 0.5),
    ] {
        let fault = FaultSpec::step(kind, magnitude, 8.0, Some(12.0));
        let run = thinned(small, vec![fault], 16.0);
        let mut bank = Bank::new(small, BankConfig::default()).expect("bank");
        let mut states = Vec::new();
        run.simulate(|rec| {
            if let Ok(out) = bank.step(&rec.sample) {
                if let Some(t) = out.transition {
                    states.push((rec.t_s, t.to));
                }
            }
        });
        println!("{kind:?}: {states:?}");
        let to: Vec<_> = states.iter().map(|(_, to)| *to).collect();
        assert_eq!(
            to[1..],
            [
                DiagnosisState::Healthy,
                DiagnosisState::Detected,
                DiagnosisState::Isolated(kind),
                DiagnosisState::Cleared,
                DiagnosisState::Commissioning
            ],
            "{kind:?}: {states:?}"
        );
    }
}
