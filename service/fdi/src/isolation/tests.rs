use super::*;

const ALL: [bool; 3] = [true; 3];

fn isolator() -> Isolator {
    let s = SyndromeMatrix {
        rows: vec![vec![0, 1, 1], vec![1, 0, 1]],
    };
    Isolator::new(
        &s,
        IsolationTiming {
            debounce_ns: 50,
            clear_after_ns: 100,
            relabel_ns: 200,
        },
    )
}

fn flags(r1: bool, r2: bool) -> [bool; RESIDUALS] {
    [r1, r2]
}

#[test]
fn debounce_then_isolate_then_clear() {
    let mut iso = isolator();
    let r = [0.0; 2];
    assert!(
        iso.update(
            0,
            r,
            flags(false, false),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
    let t = iso
        .update(
            10,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("detected");
    assert_eq!(t.to, DiagnosisState::Detected);
    assert!(
        iso.update(
            40,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
    let t = iso
        .update(
            60,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("isolated");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Torque));
    assert_eq!(t.onset_ns, 10);
    assert!(
        iso.update(
            300,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
    assert!(
        iso.update(
            310,
            r,
            flags(false, false),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
    let t = iso
        .update(
            420,
            r,
            flags(false, false),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("cleared");
    assert_eq!(t.to, DiagnosisState::Cleared);
}

#[test]
fn a_kind_the_sizes_do_not_support_waits_in_detected() {
    let mut iso = isolator();
    let r = [0.0; 2];
    iso.update(
        0,
        r,
        flags(true, false),
        &SizeEvidence::credible([true, false, true]),
        false,
    );
    assert!(
        iso.update(
            100,
            r,
            flags(true, false),
            &SizeEvidence::credible([true, false, true]),
            false
        )
        .is_none(),
        "resistance not credible: stays detected"
    );
    assert_eq!(iso.state(), DiagnosisState::Detected);
    iso.update(
        110,
        r,
        flags(true, true),
        &SizeEvidence::credible([true, false, true]),
        false,
    );
    let t = iso
        .update(
            170,
            r,
            flags(true, true),
            &SizeEvidence::credible([true, false, true]),
            false,
        )
        .expect("isolated");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
}

#[test]
fn relabelling_needs_the_longer_hold_and_credibility() {
    let mut iso = isolator();
    let r = [0.0; 2];
    iso.update(
        0,
        r,
        flags(false, true),
        &SizeEvidence::credible(ALL),
        false,
    );
    iso.update(
        60,
        r,
        flags(false, true),
        &SizeEvidence::credible(ALL),
        false,
    );
    assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Torque));
    // A flag on r1 (noise) on top: the sensor is not credible, no relabel.
    let no_sensor = [true, true, false];
    iso.update(
        100,
        r,
        flags(true, true),
        &SizeEvidence::credible(no_sensor),
        false,
    );
    assert!(
        iso.update(
            400,
            r,
            flags(true, true),
            &SizeEvidence::credible(no_sensor),
            false
        )
        .is_none()
    );
    // Credible, but not held for the relabel time yet.
    iso.update(
        410,
        r,
        flags(false, true),
        &SizeEvidence::credible(ALL),
        false,
    );
    iso.update(
        420,
        r,
        flags(true, true),
        &SizeEvidence::credible(ALL),
        false,
    );
    assert!(
        iso.update(
            500,
            r,
            flags(true, true),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
    let t = iso
        .update(
            620,
            r,
            flags(true, true),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("relabel");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    // (1,0) is a subset of the speed sensor's (1,1): a fading signature.
    iso.update(
        630,
        r,
        flags(true, false),
        &SizeEvidence::credible(ALL),
        false,
    );
    assert!(
        iso.update(
            1000,
            r,
            flags(true, false),
            &SizeEvidence::credible(ALL),
            false
        )
        .is_none()
    );
}

#[test]
fn frozen_never_transitions() {
    let mut iso = isolator();
    assert!(
        iso.update(
            0,
            [0.0; 2],
            flags(true, true),
            &SizeEvidence::credible(ALL),
            true
        )
        .is_none()
    );
    assert!(
        iso.update(
            1000,
            [0.0; 2],
            flags(true, true),
            &SizeEvidence::credible(ALL),
            true
        )
        .is_none()
    );
    assert_eq!(iso.state(), DiagnosisState::Healthy);
}

#[test]
fn a_pattern_matching_no_single_column_is_unisolable() {
    let s = SyndromeMatrix {
        rows: vec![vec![1, 1, 0], vec![0, 0, 1]],
    };
    let mut iso = Isolator::new(
        &s,
        IsolationTiming {
            debounce_ns: 1,
            clear_after_ns: 100,
            relabel_ns: 1,
        },
    );
    let r = [0.0; 2];
    iso.update(
        0,
        r,
        flags(true, false),
        &SizeEvidence::credible(ALL),
        false,
    );
    let t = iso
        .update(
            1,
            r,
            flags(true, false),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("outcome");
    // Columns 0 and 1 share the pattern (1,0): not isolable.
    assert_eq!(
        t.to,
        DiagnosisState::Unisolable(FaultSet::pair(FaultKind::Torque, FaultKind::Resistance))
    );
    iso.update(
        2,
        r,
        flags(false, true),
        &SizeEvidence::credible(ALL),
        false,
    );
    let t = iso
        .update(
            3,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        )
        .expect("outcome");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
}

#[test]
fn a_second_fault_joins_through_unisolable_and_leaves_by_its_joint_size() {
    let mut iso = isolator();
    let r = [0.0; 2];
    let torque_only = SizeEvidence::credible([true, false, false]);
    iso.update(0, r, flags(false, true), &torque_only, false);
    iso.update(60, r, flags(false, true), &torque_only, false);
    assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Torque));
    // r1 rises and the torque alone no longer fits; the change is a
    // sensor error's.
    let sensor_added = SizeEvidence {
        misfit: [true, false, false],
        added: [
            FaultSet::of(FaultKind::SpeedSensor),
            FaultSet::EMPTY,
            FaultSet::EMPTY,
        ],
        ..torque_only
    };
    iso.update(100, r, flags(true, true), &sensor_added, false);
    assert!(
        iso.update(140, r, flags(true, true), &sensor_added, false)
            .is_none()
    );
    let t = iso
        .update(150, r, flags(true, true), &sensor_added, false)
        .expect("a second fault: unisolable first");
    assert_eq!(
        t.to,
        DiagnosisState::Unisolable(FaultSet::pair(FaultKind::Torque, FaultKind::SpeedSensor))
    );
    assert_eq!(iso.base_kind(), Some(FaultKind::Torque));
    // The pair is proposed from 160 on and must hold 200 − 50.
    for t in (160..310).step_by(10) {
        assert!(
            iso.update(t, r, flags(true, true), &sensor_added, false)
                .is_none()
        );
    }
    let t = iso
        .update(310, r, flags(true, true), &sensor_added, false)
        .expect("both identified after the relabel time");
    let both = FaultSet::pair(FaultKind::Torque, FaultKind::SpeedSensor);
    assert_eq!(t.to, DiagnosisState::Multiple(both));
    assert_eq!(t.to.faults(), both);
    // The torque's joint size fades: the sensor alone remains.
    let sensor_left = SizeEvidence {
        pair_significant: [
            FaultSet::EMPTY,
            FaultSet::of(FaultKind::SpeedSensor),
            FaultSet::EMPTY,
        ],
        ..SizeEvidence::default()
    };
    iso.update(400, r, flags(true, true), &sensor_left, false);
    assert!(
        iso.update(550, r, flags(true, true), &sensor_left, false)
            .is_none()
    );
    let t = iso
        .update(600, r, flags(true, true), &sensor_left, false)
        .expect("the remaining kind");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
}

#[test]
fn a_change_no_single_kind_explains_is_unisolable_among_all_and_a_passing_misfit_returns() {
    let mut iso = isolator();
    let r = [0.0; 2];
    let resistance_only = SizeEvidence::credible([false, true, false]);
    iso.update(0, r, flags(true, false), &resistance_only, false);
    iso.update(60, r, flags(true, false), &resistance_only, false);
    assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Resistance));
    let ambiguous = SizeEvidence {
        misfit: [false, true, false],
        ..resistance_only
    };
    iso.update(100, r, flags(true, true), &ambiguous, false);
    let t = iso
        .update(150, r, flags(true, true), &ambiguous, false)
        .expect("unisolable");
    assert_eq!(t.to, DiagnosisState::Unisolable(FaultSet::ALL));
    // Never joined by a guess: the misfit persists, nothing explains it.
    assert!(
        iso.update(900, r, flags(true, true), &ambiguous, false)
            .is_none()
    );
    // The misfit passes (noise): back to the kind it came from.
    iso.update(910, r, flags(true, false), &resistance_only, false);
    let t = iso
        .update(960, r, flags(true, false), &resistance_only, false)
        .expect("back");
    assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Resistance));
}

#[test]
fn several_faults_from_the_start_are_unisolable_among_all() {
    let mut iso = isolator();
    let r = [0.0; 2];
    let several = SizeEvidence {
        several: true,
        ..SizeEvidence::default()
    };
    iso.update(0, r, flags(true, true), &several, false);
    for t in (10..210).step_by(10) {
        assert!(
            iso.update(t, r, flags(true, true), &several, false)
                .is_none()
        );
    }
    let t = iso
        .update(210, r, flags(true, true), &several, false)
        .expect("unisolable");
    assert_eq!(t.to, DiagnosisState::Unisolable(FaultSet::ALL));
    assert_eq!(t.to.candidates(), FaultSet::ALL);
    assert!(t.to.faults().is_empty());
}

#[test]
fn fault_sets_hold_what_is_put_in() {
    let set = FaultSet::of(FaultKind::Torque).with(FaultKind::SpeedSensor);
    assert_eq!(set.len(), 2);
    assert!(set.contains(FaultKind::Torque) && !set.contains(FaultKind::Resistance));
    assert_eq!(set.single(), None);
    assert_eq!(
        set.without(FaultKind::Torque).single(),
        Some(FaultKind::SpeedSensor)
    );
    assert_eq!(
        set.iter().collect::<Vec<_>>(),
        vec![FaultKind::Torque, FaultKind::SpeedSensor]
    );
    assert_eq!(
        set.union(FaultSet::of(FaultKind::Resistance)),
        FaultSet::ALL
    );
}
