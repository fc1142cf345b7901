//! Faults that drift instead of stepping: a speed sensor that wanders off
//! and a resistance that climbs, under heavy sensor noise and at low rates.
//! The size trackers' trend model must follow them (module docs of
//! `fleetdiag_fdi::tracking`): the identified size tracks the truth, its
//! standard error covers the error, and the episode is one.

use fleetdiag_fdi::{Bank, BankConfig, DiagnosisState, FaultKind, ThrusterParams};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, Noise};
use fleetdiag_sim::telemetry::{OTHER_THRUSTER, healthy_run};

/// Ten times the light noise, quantised to 0.05 rad/s and 10 mA.
const HEAVY: Noise = Noise {
    speed_quantum_rad_s: 0.05,
    current_quantum_a: 0.01,
    ..Noise::TEN_TIMES_LIGHT
};

/// What a drifting fault's run showed while its kind was isolated.
#[derive(Debug)]
struct Following {
    episodes: usize,
    other_states_s: f64,
    /// Share of the isolated samples whose |estimate − truth| is within 3
    /// standard errors.
    covered: f64,
    /// RMS of estimate − truth over the isolated samples, of the amplitude.
    rms_of_amplitude: f64,
}

fn follow(params: ThrusterParams, rate_hz: f64, fault: FaultSpec, seed: u64) -> Following {
    let mut run = healthy_run(
        params,
        rate_hz,
        fault.end_s.expect("ends") + 5.0,
        HEAVY,
        seed,
    );
    run.faults = vec![fault];
    let mut bank = Bank::new(params, BankConfig::default().datasheet()).expect("bank");
    let (mut episodes, mut other, mut n, mut covered, mut sq) = (0, 0u32, 0u32, 0u32, 0.0);
    run.simulate(|rec| {
        let out = bank.step(&rec.sample).expect("accepted");
        if let Some(t) = out.transition {
            if t.to.is_active() && !t.from.is_active() {
                episodes += 1;
            }
        }
        match out.state {
            DiagnosisState::Isolated(k) if k == fault.kind => {
                let truth = fault.value(rec.t_s);
                let estimate = out.estimates.of(fault.kind).0;
                let se = out.estimates.std_error_of(fault.kind);
                n += 1;
                covered += u32::from((estimate - truth).abs() <= 3.0 * se);
                sq += (estimate - truth).powi(2);
            }
            DiagnosisState::Detected => {}
            s if s.is_active() => other += 1,
            _ => {}
        }
    });
    Following {
        episodes,
        other_states_s: f64::from(other) / rate_hz,
        covered: f64::from(covered) / f64::from(n.max(1)),
        rms_of_amplitude: (sq / f64::from(n.max(1))).sqrt() / fault.amplitude(),
    }
}

/// Each kind ramping over 40 s to a size isolated within seconds (the
/// sensor's three times its detectable size at 50 Hz), at 50 Hz, 100 Hz
/// and 1 kHz, on both thrusters: one episode of its kind, the size within
/// 12% RMS of the amplitude, and 3 standard errors covering the error at 80%
/// or more of the isolated samples. While the trackers' trend model took
/// the level model's absent slope for a certain 0 (`tracking`), the
/// sensor's estimate lagged the ramp and its standard error covered 47–81%
/// at 50 and 100 Hz.
#[test]
fn drifting_faults_are_followed_under_heavy_noise() {
    for (name, params, sensor_rad_s) in [
        ("paper", ThrusterParams::PAPER, 1.5),
        ("other", OTHER_THRUSTER, 4.7),
    ] {
        let sizes = [
            (FaultKind::Torque, 0.3),
            (FaultKind::Resistance, 0.1 * params.rm),
            (FaultKind::SpeedSensor, sensor_rad_s),
        ];
        for rate_hz in [50.0, 100.0, 1000.0] {
            for (seed, (kind, magnitude)) in sizes.into_iter().enumerate() {
                let fault = FaultSpec {
                    kind,
                    shape: FaultShape::Ramp { rise_s: 40.0 },
                    magnitude,
                    start_s: 10.0,
                    end_s: Some(60.0),
                };
                let f = follow(params, rate_hz, fault, 41 + seed as u64);
                println!("{name} {rate_hz} Hz {kind:?}: {f:?}");
                let case = format!("{name} at {rate_hz} Hz, {kind:?}");
                assert_eq!(f.episodes, 1, "{case}");
                assert_eq!(f.other_states_s, 0.0, "{case}: another state");
                assert!(
                    f.rms_of_amplitude <= 0.12,
                    "{case}: RMS {:.3}",
                    f.rms_of_amplitude
                );
                assert!(f.covered >= 0.8, "{case}: 3σ covered {:.2}", f.covered);
            }
        }
    }
}
