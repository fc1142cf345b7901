//! A thruster whose steady current per henry I₀/Lm is larger than the
//! paper thruster's (a lower armature resistance and inductance: 1.7 times
//! the paper's here). The speed's model (18) is invariant to the
//! resistance; its synthesis leaves a rounding-level weight on the current
//! (2·10⁻¹⁶), which times R̃I₀/Lm once counted as r₂'s smallest fault and
//! set its tests for a shift of 10⁻¹²: a 0.1 N·m torque then went unseen.

use fleetdiag_fdi::{Bank, BankConfig, FaultKind, ThrusterParams};
use fleetdiag_sim::paper::score_run_on;
use fleetdiag_sim::scenario::{FaultSpec, Noise, ThrusterRun};
use fleetdiag_sim::telemetry::{
    count_alarms_on, dynamic_input, dynamic_vehicle_speed, healthy_run,
};

const STRONG: ThrusterParams = ThrusterParams {
    rm: ThrusterParams::PAPER.rm * 0.75,
    lm: ThrusterParams::PAPER.lm * 0.8,
    ..ThrusterParams::PAPER
};

fn run_with(fault: FaultSpec, seed: u64) -> ThrusterRun {
    ThrusterRun {
        params: STRONG,
        input_v: dynamic_input(20.0, seed),
        eta_m_s: dynamic_vehicle_speed(seed),
        faults: vec![fault],
        rate_hz: 1000.0,
        duration_s: 20.0,
        noise: Noise::TEN_TIMES_LIGHT,
        seed,
        epoch_ns: 1_700_000_000_000_000_000,
    }
}

#[test]
fn its_detectable_sizes_are_those_of_its_noise() {
    // The same light noise on the paper's thruster and on this one: the
    // detectable sizes differ by the physics (within 2×), not by 10⁴.
    let detectable = |params: ThrusterParams| {
        let run = healthy_run(params, 1000.0, 10.0, Noise::LIGHT, 931);
        let mut bank = Bank::new(params, BankConfig::default().datasheet()).expect("bank builds");
        run.simulate(|record| {
            bank.step(&record.sample).expect("valid sample");
        });
        bank.detectable().expect("noise measured")
    };
    let paper = detectable(ThrusterParams::PAPER);
    let strong = detectable(STRONG);
    for (name, a, b) in [
        ("torque", strong.torque_nm, paper.torque_nm),
        ("sensor", strong.speed_bias_rad_s, paper.speed_bias_rad_s),
    ] {
        assert!(
            (0.5..2.0).contains(&(a / b)),
            "{name}: {a} against the paper's {b}"
        );
    }
}

#[test]
fn under_heavy_noise_its_faults_are_isolated_as_their_kind_and_a_healthy_run_raises_no_alarm() {
    let healthy = healthy_run(STRONG, 1000.0, 40.0, Noise::TEN_TIMES_LIGHT, 932);
    let count =
        count_alarms_on(STRONG, &healthy, BankConfig::default().datasheet()).expect("bank builds");
    assert_eq!(count.alarms, 0, "{count:?}");
    let small = [
        (FaultKind::Torque, 0.15),
        (FaultKind::Resistance, 0.02),
        (FaultKind::SpeedSensor, 0.3),
    ];
    for (kind, magnitude) in small {
        let fault = FaultSpec::step(kind, magnitude, 8.0, Some(14.0));
        let (score, _) = score_run_on(
            STRONG,
            &run_with(fault, 933),
            &fault,
            BankConfig::default().datasheet(),
        )
        .expect("run completes");
        let case = format!("{kind:?} {magnitude}: {score:?}");
        assert_eq!(score.early_events, 0, "{case}");
        assert!(score.correctly_isolated(), "{case}");
        assert!(score.isolation_delay_s.is_some_and(|d| d <= 1.0), "{case}");
        assert!(score.rms_error_pct <= 10.0, "{case}");
    }
}
