use super::*;

#[test]
fn paper_fault_shapes() {
    let m = paper_fault(FaultKind::Torque);
    assert_eq!(m.value(2.9), 0.0);
    assert!((m.value(5.0) - 0.2).abs() < 1e-12, "peak at t = 5");
    assert!((m.value(4.0) - 0.2 * (std::f64::consts::PI / 4.0).sin()).abs() < 1e-12);
    assert_eq!(m.value(7.0), 0.0);
    let r = paper_fault(FaultKind::Resistance);
    assert_eq!(r.value(5.0), 0.0);
    assert!((r.value(7.5) - 0.05).abs() < 1e-12);
    assert!((r.value(11.0) - 0.1).abs() < 1e-12);
    let w = paper_fault(FaultKind::SpeedSensor);
    assert_eq!(w.value(3.99), 0.0);
    assert_eq!(w.value(4.0), 0.2);
    assert_eq!(w.value(10.0), 0.0);
}

#[test]
fn signals() {
    assert_eq!(Signal::constant(2.0).at(5.0), 2.0);
    let step = Signal::Step {
        before: 1.0,
        after: 3.0,
        at_s: 2.0,
    };
    assert_eq!((step.at(1.9), step.at(2.0)), (1.0, 3.0));
    let ramp = Signal::Ramp {
        from: 0.0,
        to: 10.0,
        start_s: 1.0,
        end_s: 3.0,
    };
    assert_eq!((ramp.at(0.0), ramp.at(2.0), ramp.at(9.0)), (0.0, 5.0, 10.0));
    assert!((Signal::paper_input().at(std::f64::consts::FRAC_PI_2) - 6.0).abs() < 1e-12);
    let walk = Signal::RandomWalk {
        start: 5.0,
        step_std: 0.5,
        min: 4.0,
        max: 6.0,
        interval_s: 0.5,
        knots: Default::default(),
    };
    let a = walk.realise(10.0, 3);
    let b = walk.realise(10.0, 3);
    let c = walk.realise(10.0, 4);
    let values: Vec<f64> = (0..200).map(|k| a.at(k as f64 * 0.05)).collect();
    assert_eq!(
        values,
        (0..200).map(|k| b.at(k as f64 * 0.05)).collect::<Vec<_>>(),
        "seeded"
    );
    assert_ne!(
        values,
        (0..200).map(|k| c.at(k as f64 * 0.05)).collect::<Vec<_>>()
    );
    assert!(values.iter().all(|v| (4.0..=6.0).contains(v)));
    assert_eq!(a.at(0.0), 5.0);
}

#[test]
fn intermittent_and_ramp() {
    let f = FaultSpec {
        kind: FaultKind::Torque,
        shape: FaultShape::Intermittent {
            on_s: 1.0,
            off_s: 0.5,
        },
        magnitude: 2.0,
        start_s: 1.0,
        end_s: Some(5.0),
    };
    assert_eq!(f.value(1.5), 2.0);
    assert_eq!(f.value(2.2), 0.0);
    assert_eq!(f.value(2.6), 2.0);
    let r = FaultSpec {
        shape: FaultShape::Ramp { rise_s: 2.0 },
        ..f
    };
    assert!((r.value(2.0) - 1.0).abs() < 1e-12);
    assert_eq!(r.value(4.0), 2.0);
}
