//! Realistic telemetry for scoring the diagnosis: a dynamic input (sines
//! and steps between 2 and 8 V) and vehicle speed (0–1.5 m/s), sensor
//! noise, two thrusters, and counts of false alarms on healthy runs.
//!
//! The tests of the core on real-looking data and the `telemetry` bench
//! both build their runs here, so that they score the same thing.

use fleetdiag_fdi::{
    Bank, BankConfig, BankError, Baseline, DiagnosisState, FaultKind, ThrusterParams,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use crate::scenario::{FaultShape, FaultSpec, Noise, Signal, ThrusterRun};

/// A thruster unlike the paper's: heavier rotor, higher resistance and
/// inductance, weaker motor, smaller propeller.
pub const OTHER_THRUSTER: ThrusterParams = ThrusterParams {
    kv: 1.2e-3,
    j: 0.04,
    rm: 1.1,
    lm: 6e-4,
    kw: 0.09,
    ku: 24.0,
    km: 0.09,
    diameter: 0.15,
    k: [0.015, 0.02, 0.0002, -0.02],
    rho: 1025.0,
};

/// A fault of `kind` on 1 s, off 1 s from 3 s to 10.5 s: four episodes.
pub fn intermittent(kind: FaultKind, magnitude: f64) -> FaultSpec {
    FaultSpec {
        kind,
        shape: FaultShape::Intermittent {
            on_s: 1.0,
            off_s: 1.0,
        },
        magnitude,
        start_s: 3.0,
        end_s: Some(10.5),
    }
}

/// Fault episodes in a run's states: how many began (a quiet state to an
/// active one) and how many were cleared (an active state to Cleared).
pub fn episodes(states: &[DiagnosisState]) -> (usize, usize) {
    let pairs = || states.windows(2);
    let began = pairs()
        .filter(|w| !w[0].is_active() && w[1].is_active())
        .count();
    let cleared = pairs()
        .filter(|w| w[0].is_active() && w[1] == DiagnosisState::Cleared)
        .count();
    (began, cleared)
}

/// The input u(t): 5 V, two sines and a step every 1.5–3 s, within 2–8 V.
pub fn dynamic_input(duration_s: f64, seed: u64) -> Signal {
    let mut rng = StdRng::seed_from_u64(seed);
    let tau = std::f64::consts::TAU;
    let mut parts = vec![Signal::Sines {
        offset: 5.0,
        terms: vec![
            (
                1.0,
                0.13 + 0.1 * rng.random::<f64>(),
                tau * rng.random::<f64>(),
            ),
            (
                0.4,
                0.9 + 0.5 * rng.random::<f64>(),
                tau * rng.random::<f64>(),
            ),
        ],
    }];
    // Steps of ±0.5–1.5 V, kept so that the sum stays in 2–8 V.
    let mut level = 0.0;
    let mut t = 1.0 + rng.random::<f64>();
    while t < duration_s {
        let size = 0.5 + rng.random::<f64>();
        let after = if level > 0.0 {
            level - size
        } else {
            level + size
        };
        let after = f64::clamp(after, -1.5, 1.5);
        parts.push(Signal::Step {
            before: 0.0,
            after: after - level,
            at_s: t,
        });
        level = after;
        t += 1.5 + 1.5 * rng.random::<f64>();
    }
    Signal::Sum { parts }
}

/// The vehicle speed η(t): a slow sine within 0–1.5 m/s.
pub fn dynamic_vehicle_speed(seed: u64) -> Signal {
    let mut rng = StdRng::seed_from_u64(seed ^ 0xE7A);
    let tau = std::f64::consts::TAU;
    Signal::Sines {
        offset: 0.75,
        terms: vec![(
            0.7,
            0.03 + 0.04 * rng.random::<f64>(),
            tau * rng.random::<f64>(),
        )],
    }
}

/// A healthy run with the dynamic profile.
pub fn healthy_run(
    params: ThrusterParams,
    rate_hz: f64,
    duration_s: f64,
    noise: Noise,
    seed: u64,
) -> ThrusterRun {
    ThrusterRun {
        params,
        input_v: dynamic_input(duration_s, seed),
        eta_m_s: dynamic_vehicle_speed(seed),
        faults: Vec::new(),
        rate_hz,
        duration_s,
        noise,
        seed,
        epoch_ns: 1_700_000_000_000_000_000,
    }
}

/// What a healthy run raised.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AlarmCount {
    /// Samples diagnosed (after the noise warm-up).
    pub samples: u64,
    /// Transitions out of Healthy.
    pub alarms: u64,
    /// Largest test level of any residual (1 = a flag).
    pub worst_level: f64,
    /// Detectable sizes at the end of the run, N·m, Ω, rad/s.
    pub detectable: [f64; 3],
}

impl AlarmCount {
    /// Adds another run's counts.
    pub fn add(&mut self, other: &AlarmCount) {
        self.samples += other.samples;
        self.alarms += other.alarms;
        self.worst_level = self.worst_level.max(other.worst_level);
        self.detectable = other.detectable;
    }
}

/// What a commissioning bank made of a run.
#[derive(Debug, Clone, Default)]
pub struct Commissioned {
    /// Sample time at which commissioning first ended, s, and the baseline
    /// it left (None: it had not ended).
    pub ended: Option<(f64, Baseline)>,
    /// Sample times at which a commissioning that a fault cut short
    /// resumed after the fault's clear, s.
    pub resumed: Vec<f64>,
    /// Every other transition into a reported fault (detected, isolated,
    /// multiple, unisolable), with its sample time, s.
    pub alarms: Vec<(f64, DiagnosisState)>,
}

/// Runs a bank on the model `datasheet` (the plant is `run.params`) over
/// `run`: when commissioning ended and with what, when it resumed, and
/// the alarms.
pub fn commission(
    run: &ThrusterRun,
    datasheet: ThrusterParams,
    config: BankConfig,
) -> Result<Commissioned, BankError> {
    let mut bank = Bank::new(datasheet, config)?;
    let mut seen = Commissioned::default();
    run.simulate(|rec| {
        let Some(t) = bank.step(&rec.sample).ok().and_then(|out| out.transition) else {
            return;
        };
        if t.from == DiagnosisState::Commissioning {
            if seen.ended.is_none() {
                seen.ended = bank.baseline().map(|b| (rec.t_s, b.clone()));
            }
        } else if (t.from, t.to) == (DiagnosisState::Cleared, DiagnosisState::Commissioning) {
            seen.resumed.push(rec.t_s);
        } else if t.to.is_active() {
            seen.alarms.push((rec.t_s, t.to));
        }
    });
    Ok(seen)
}

/// Runs a healthy run through a fresh bank and counts its alarms.
pub fn count_alarms(run: &ThrusterRun, config: BankConfig) -> Result<AlarmCount, BankError> {
    count_alarms_on(run.params, run, config)
}

/// [`count_alarms`] with a bank on `model`, which may differ from the
/// plant the run simulates (`run.params`).
pub fn count_alarms_on(
    model: ThrusterParams,
    run: &ThrusterRun,
    config: BankConfig,
) -> Result<AlarmCount, BankError> {
    let mut bank = Bank::new(model, config)?;
    let mut count = AlarmCount::default();
    run.simulate(|rec| {
        let Ok(out) = bank.step(&rec.sample) else {
            return;
        };
        if out.learning {
            return;
        }
        count.samples += 1;
        count.worst_level = count
            .worst_level
            .max(bank.test_levels()[0].max(bank.test_levels()[1]));
        if out
            .transition
            .is_some_and(|t| t.from == DiagnosisState::Healthy || t.from == DiagnosisState::Cleared)
        {
            count.alarms += 1;
        }
        let d = bank.detectable().unwrap_or_default();
        count.detectable = [d.torque_nm, d.resistance_ohm, d.speed_bias_rad_s];
    });
    Ok(count)
}
