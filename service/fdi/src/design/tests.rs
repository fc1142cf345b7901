use super::*;
use crate::model::ThrusterParams;

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + b.abs())
}

#[test]
fn thruster_model_insensitive_to_d1_is_model_17() {
    let p = ThrusterParams::PAPER;
    let sys = p.linear_system();
    let m = sys
        .reduced_model(&[FaultRef::Actuator(0)], None, RANK_TOLERANCE)
        .expect("designs");
    assert!(
        close(m.r_star[0], 0.0) && close(m.r_star[1], 1.0),
        "{}",
        m.r_star
    );
    assert!(close(m.j_star[0], -p.kw / p.lm) && close(m.j_star[1], -p.rm / p.lm));
    assert!(close(m.g_star[0], p.ku / p.lm));
    assert!(close(m.c_star[0], 0.0));
    assert!(close(m.d_star[0], 0.0) && close(m.d_star[1], 1.0));
    assert!(close(m.d_star_s[0], 0.0) && close(m.j_star_d_s[0], -p.kw / p.lm));
    assert_eq!(m.syndrome_row(), vec![0, 1, 1]);
}

#[test]
fn thruster_model_insensitive_to_d2_is_model_18() {
    let p = ThrusterParams::PAPER;
    let sys = p.linear_system();
    let m = sys
        .reduced_model(&[FaultRef::Actuator(1)], None, RANK_TOLERANCE)
        .expect("designs");
    assert!(
        close(m.r_star[0], 1.0) && close(m.r_star[1], 0.0),
        "{}",
        m.r_star
    );
    assert!(close(m.j_star[0], -p.kv / p.j) && close(m.j_star[1], p.km / p.j));
    assert!(close(m.g_star[0], 0.0));
    assert!(close(m.c_star[0], -1.0 / p.j));
    assert!(close(m.d_star[0], 1.0) && close(m.d_star[1], 0.0));
    assert!(close(m.d_star_s[0], 1.0));
    assert_eq!(m.syndrome_row(), vec![1, 0, 1]);
}

#[test]
fn syndrome_matrix_of_section_5_isolates_all_three_faults() {
    let sys = ThrusterParams::PAPER.linear_system();
    let models: Vec<_> = [0, 1]
        .iter()
        .map(|&a| {
            sys.reduced_model(&[FaultRef::Actuator(a)], None, RANK_TOLERANCE)
                .expect("designs")
        })
        .collect();
    let s = SyndromeMatrix::from_models(&models);
    assert_eq!(s.rows, vec![vec![0, 1, 1], vec![1, 0, 1]]);
    assert!(s.indistinguishable().is_empty());
    assert_eq!(s.isolate(&[0, 1]), Some(0));
    assert_eq!(s.isolate(&[1, 0]), Some(1));
    assert_eq!(s.isolate(&[1, 1]), Some(2));
    assert_eq!(s.isolate(&[0, 0]), None);
}

#[test]
fn sensor_estimation_model_has_r_star_d_s_zero() {
    let p = ThrusterParams::PAPER;
    let sys = p.linear_system();
    let m = sys
        .reduced_model(&[], Some(0), RANK_TOLERANCE)
        .expect("designs");
    // Section 5: SO3 must use model (17), where R* D_s = 0.
    assert!(close(m.r_star[0], 0.0) && close(m.r_star[1], 1.0));
    assert!(close(m.j_star_d_s[0], -p.kw / p.lm));
}

#[test]
fn faults_that_cannot_be_decoupled_are_reported() {
    let sys = ThrusterParams::PAPER.linear_system();
    let both = sys.reduced_model(
        &[FaultRef::Actuator(0), FaultRef::Actuator(1)],
        None,
        RANK_TOLERANCE,
    );
    assert!(
        matches!(both, Err(DesignError::NoAnnihilator { .. })),
        "{both:?}"
    );
    // d1 and ds: L⁰ = (0 1), but (0 1)F has a nonzero ω entry, so (12) fails.
    let torque_and_sensor = sys.reduced_model(
        &[FaultRef::Actuator(0), FaultRef::Sensor(0)],
        None,
        RANK_TOLERANCE,
    );
    match torque_and_sensor {
        Err(DesignError::ConditionTwelveFails {
            rank_stacked,
            rank_sum,
            ..
        }) => {
            assert_eq!((rank_stacked, rank_sum), (2, 2));
        }
        other => panic!("expected (12) to fail, got {other:?}"),
    }
    let msg = sys
        .reduced_model(
            &[FaultRef::Actuator(0), FaultRef::Actuator(1)],
            None,
            RANK_TOLERANCE,
        )
        .expect_err("fails")
        .to_string();
    assert!(
        msg.contains("cannot decouple d1 (shaft torque) and d2 (armature resistance)"),
        "{msg}"
    );
}

#[test]
fn condition_12_admits_a_decouplable_sensor_fault() {
    // A 3-state chain where sensor 3 only feeds state 3 (F's third column
    // is zero apart from its own row): a model can drop it via (11).
    let f = DMatrix::from_row_slice(3, 3, &[-1.0, 0.5, 0.0, 0.2, -2.0, 0.0, 0.0, 0.3, -4.0]);
    let sys = LinearSystem {
        f,
        g: DMatrix::from_row_slice(3, 1, &[1.0, 0.0, 0.0]),
        nonlinear: vec![],
        disturbance: DMatrix::zeros(3, 0),
        actuator_faults: vec![],
        sensor_faults: vec![
            FaultColumn::new("s1", &[0.0, 0.0, 1.0]),
            FaultColumn::new("s2", &[1.0, 0.0, 0.0]),
        ],
    };
    let m = sys
        .reduced_model(&[FaultRef::Sensor(0)], None, RANK_TOLERANCE)
        .expect("(12) holds");
    let m1 = m.m1.clone().expect("M1 from (11)");
    assert!(m.d_star_s[0].abs() < 1e-9 && m.j_star_d_s[0].abs() < 1e-9);
    assert!(!m.sensitive_sensor[0] && m.sensitive_sensor[1]);
    // (11): M₁ D⁰_s1 = Φ F = J*.
    let ds1_0 = left_annihilator(
        &DMatrix::from_column_slice(3, 1, &[0.0, 0.0, 1.0]),
        RANK_TOLERANCE,
    );
    let lhs = &m1 * ds1_0;
    assert!((lhs - &m.j_star).norm() < 1e-9);
}

#[test]
fn left_annihilator_is_of_maximal_rank() {
    let m = DMatrix::from_row_slice(3, 1, &[1.0, 2.0, 0.0]);
    let a = left_annihilator(&m, RANK_TOLERANCE);
    assert_eq!(a.nrows(), 2);
    assert!((&a * &m).norm() < 1e-12);
    assert_eq!(rank(&a, RANK_TOLERANCE), 2);
    assert_eq!(
        left_annihilator(&DMatrix::zeros(2, 0), RANK_TOLERANCE).nrows(),
        2
    );
}
