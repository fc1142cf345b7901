//! A simulated fleet from a scenario file: N vehicles × M thrusters, each
//! with its own (optionally perturbed) parameters, input and vehicle-speed
//! profiles, noise, and the faults whose patterns match it.

use fleetdiag_fdi::{FaultKind, ThrusterParams};
use fleetdiag_proto::keys::{KeyError, ThrusterId};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::scenario::{FaultShape, FaultSpec, Noise, Signal, ThrusterRun, paper_fault};
use crate::truth::SimThruster;

/// A scenario that cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file is not a scenario.
    #[error("scenario TOML")]
    Parse(#[from] toml::de::Error),
    /// Its thruster parameters are not physical.
    #[error("scenario thruster")]
    Params(#[from] fleetdiag_fdi::InvalidParams),
    /// A value is out of its domain.
    #[error("invalid scenario: {0}")]
    Invalid(String),
}

/// 2026-01-01T00:00:00Z, ns: the default time of the first sample, so that
/// the same seed gives the same bytes.
pub const DEFAULT_EPOCH_NS: i64 = 1_767_225_600_000_000_000;

/// Shape of the fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetShape {
    /// Number of vehicles, named `{vehicle_prefix}1…`.
    pub vehicles: usize,
    /// Thrusters per vehicle, named `{thruster_prefix}0…`.
    pub thrusters: usize,
    /// Prefix of vehicle ids.
    pub vehicle_prefix: String,
    /// Prefix of thruster ids.
    pub thruster_prefix: String,
    /// Relative standard deviation of a per-thruster perturbation of every
    /// model parameter (0: all thrusters identical).
    pub parameter_spread: f64,
    /// Publish each thruster's `ThrusterModel` before its data.
    pub announce_models: bool,
}

impl Default for FleetShape {
    fn default() -> Self {
        Self {
            vehicles: 4,
            thrusters: 6,
            vehicle_prefix: "auv-".into(),
            thruster_prefix: "t".into(),
            parameter_spread: 0.0,
            announce_models: false,
        }
    }
}

/// The name of a fault shape in a scenario file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeName {
    /// [`FaultShape::Step`].
    Step,
    /// [`FaultShape::Ramp`] (needs `rise_s`).
    Ramp,
    /// [`FaultShape::SmoothStep`] (needs `rise_s`).
    SmoothStep,
    /// [`FaultShape::Sine`] (needs `period_s`).
    Sine,
    /// [`FaultShape::Intermittent`] (needs `on_s`, `off_s`).
    Intermittent,
}

/// A fault injected into every thruster whose ids match the patterns
/// (`*` globs), as written in a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultRule {
    /// Vehicle id pattern.
    pub vehicle: String,
    /// Thruster id pattern.
    pub thruster: String,
    /// torque, resistance or speed_sensor.
    pub kind: FaultKind,
    /// step, ramp, smooth_step, sine or intermittent.
    pub shape: ShapeName,
    /// Amplitude in the kind's unit: N·m, Ω or rad/s.
    pub magnitude: f64,
    /// Onset, s from the start of the run.
    pub start_s: f64,
    /// End, s; absent: until the end of the run.
    pub end_s: Option<f64>,
    /// Rise time of ramp and smooth_step, s.
    pub rise_s: Option<f64>,
    /// Period of sine, s.
    pub period_s: Option<f64>,
    /// On time of intermittent, s.
    pub on_s: Option<f64>,
    /// Off time of intermittent, s.
    pub off_s: Option<f64>,
}

impl FaultRule {
    /// A rule for a fault spec.
    pub fn new(vehicle: &str, thruster: &str, f: FaultSpec) -> Self {
        let (shape, rise_s, period_s, on_s, off_s) = match f.shape {
            FaultShape::Step => (ShapeName::Step, None, None, None, None),
            FaultShape::Ramp { rise_s } => (ShapeName::Ramp, Some(rise_s), None, None, None),
            FaultShape::SmoothStep { rise_s } => {
                (ShapeName::SmoothStep, Some(rise_s), None, None, None)
            }
            FaultShape::Sine { period_s } => (ShapeName::Sine, None, Some(period_s), None, None),
            FaultShape::Intermittent { on_s, off_s } => {
                (ShapeName::Intermittent, None, None, Some(on_s), Some(off_s))
            }
        };
        Self {
            vehicle: vehicle.into(),
            thruster: thruster.into(),
            kind: f.kind,
            shape,
            magnitude: f.magnitude,
            start_s: f.start_s,
            end_s: f.end_s,
            rise_s,
            period_s,
            on_s,
            off_s,
        }
    }

    /// The fault it injects.
    pub fn spec(&self) -> Result<FaultSpec, String> {
        let need = |v: Option<f64>, name: &str| {
            v.filter(|x| x.is_finite() && *x > 0.0)
                .ok_or_else(|| format!("a {:?} fault needs {name} > 0", self.shape))
        };
        let shape = match self.shape {
            ShapeName::Step => FaultShape::Step,
            ShapeName::Ramp => FaultShape::Ramp {
                rise_s: need(self.rise_s, "rise_s")?,
            },
            ShapeName::SmoothStep => FaultShape::SmoothStep {
                rise_s: need(self.rise_s, "rise_s")?,
            },
            ShapeName::Sine => FaultShape::Sine {
                period_s: need(self.period_s, "period_s")?,
            },
            ShapeName::Intermittent => FaultShape::Intermittent {
                on_s: need(self.on_s, "on_s")?,
                off_s: need(self.off_s, "off_s")?,
            },
        };
        if !(self.magnitude.is_finite() && self.start_s.is_finite()) {
            return Err("magnitude and start_s must be finite".into());
        }
        if self.end_s.is_some_and(|e| e.is_nan() || e <= self.start_s) {
            return Err(format!("end_s must be after start_s = {}", self.start_s));
        }
        Ok(FaultSpec {
            kind: self.kind,
            shape,
            magnitude: self.magnitude,
            start_s: self.start_s,
            end_s: self.end_s,
        })
    }
}

/// A scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Seed of every random draw (noise, spreads, random walks).
    pub seed: u64,
    /// Simulated duration, s.
    pub duration_s: f64,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Samples per batch (1–1000).
    pub batch: usize,
    /// Time of the first sample, ns since the Unix epoch.
    pub epoch_ns: i64,
    /// Fleet shape.
    pub fleet: FleetShape,
    /// Base thruster parameters (the paper's by default).
    pub thruster: ThrusterParams,
    /// Control input u(t), V.
    pub input: Signal,
    /// Vehicle speed η(t), m/s.
    pub vehicle_speed: Signal,
    /// Sensor noise and quantisation.
    pub noise: Noise,
    /// Injected faults.
    pub faults: Vec<FaultRule>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            seed: 1,
            duration_s: 12.0,
            rate_hz: 1000.0,
            batch: 100,
            epoch_ns: DEFAULT_EPOCH_NS,
            fleet: FleetShape::default(),
            thruster: ThrusterParams::PAPER,
            input: Signal::paper_input(),
            vehicle_speed: Signal::constant(0.0),
            noise: Noise::default(),
            faults: Vec::new(),
        }
    }
}

/// splitmix64: a per-thruster seed from the scenario seed and an index.
fn derive_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn perturb(p: &ThrusterParams, spread: f64, seed: u64) -> ThrusterParams {
    if spread <= 0.0 {
        return *p;
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let Ok(n) = Normal::new(0.0, spread) else {
        return *p;
    };
    let mut f = |x: f64| x * (1.0 + n.sample(&mut rng)).clamp(0.5, 1.5);
    ThrusterParams {
        kv: f(p.kv),
        j: f(p.j),
        rm: f(p.rm),
        lm: f(p.lm),
        kw: f(p.kw),
        ku: f(p.ku),
        km: f(p.km),
        diameter: f(p.diameter),
        k: p.k,
        rho: p.rho,
    }
}

impl Scenario {
    /// The paper's scenario on a fleet: the torque, resistance and
    /// speed-sensor faults of Section 5 each on one thruster of the first
    /// three vehicles (thruster 1, 2, 3), everything else healthy.
    pub fn paper(vehicles: usize, thrusters: usize) -> Self {
        let mut s = Scenario {
            fleet: FleetShape {
                vehicles,
                thrusters,
                ..FleetShape::default()
            },
            ..Scenario::default()
        };
        for (v, kind) in FaultKind::ALL.iter().enumerate().take(vehicles) {
            if v + 1 < thrusters {
                let vehicle = format!("{}{}", s.fleet.vehicle_prefix, v + 1);
                let thruster = format!("{}{}", s.fleet.thruster_prefix, v + 1);
                s.faults
                    .push(FaultRule::new(&vehicle, &thruster, paper_fault(*kind)));
            }
        }
        s
    }

    /// Parses a scenario file.
    pub fn parse(text: &str) -> Result<Self, ScenarioError> {
        Ok(toml::from_str(text)?)
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let invalid = |message: String| Err(ScenarioError::Invalid(message));
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1e6) {
            return invalid(format!("rate_hz = {} must be in (0, 1e6]", self.rate_hz));
        }
        if !(self.duration_s > 0.0 && self.duration_s.is_finite()) {
            return invalid(format!("duration_s = {} must be > 0", self.duration_s));
        }
        if self.batch == 0 || self.batch > fleetdiag_proto::codec::MAX_BATCH_SAMPLES {
            return invalid(format!("batch = {} must be 1..=1000", self.batch));
        }
        self.thruster.validate()?;
        self.noise.validate().map_err(ScenarioError::Invalid)?;
        for (i, r) in self.faults.iter().enumerate() {
            r.spec()
                .map_err(|e| ScenarioError::Invalid(format!("faults[{i}]: {e}")))?;
        }
        Ok(())
    }

    /// Every thruster of the fleet with its run.
    pub fn thrusters(&self) -> Result<Vec<SimThruster>, KeyError> {
        let mut out = Vec::with_capacity(self.fleet.vehicles * self.fleet.thrusters);
        for v in 0..self.fleet.vehicles {
            for t in 0..self.fleet.thrusters {
                let id = ThrusterId::new(
                    &format!("{}{}", self.fleet.vehicle_prefix, v + 1),
                    &format!("{}{}", self.fleet.thruster_prefix, t),
                )?;
                let index = (v * self.fleet.thrusters + t) as u64;
                let seed = derive_seed(self.seed, index);
                let faults = self
                    .faults
                    .iter()
                    .filter(|r| {
                        fleetdiag_proto::keys::glob_match(&r.vehicle, &id.vehicle)
                            && fleetdiag_proto::keys::glob_match(&r.thruster, &id.thruster)
                    })
                    .filter_map(|r| r.spec().ok())
                    .collect();
                let run = ThrusterRun {
                    params: perturb(
                        &self.thruster,
                        self.fleet.parameter_spread,
                        derive_seed(seed, 1),
                    ),
                    input_v: self.input.realise(self.duration_s, derive_seed(seed, 2)),
                    eta_m_s: self
                        .vehicle_speed
                        .realise(self.duration_s, derive_seed(seed, 3)),
                    faults,
                    rate_hz: self.rate_hz,
                    duration_s: self.duration_s,
                    noise: self.noise,
                    seed: derive_seed(seed, 4),
                    epoch_ns: self.epoch_ns,
                };
                out.push(SimThruster { id, run });
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::truth::{faults_from_truth, ground_truth};

    #[test]
    fn the_example_scenario_file_parses_and_matches_its_patterns() {
        let text = include_str!("../scenarios/example.toml");
        let s = Scenario::parse(text).expect("example parses");
        s.validate().expect("valid");
        let fleet = s.thrusters().expect("ids");
        assert_eq!(fleet.len(), s.fleet.vehicles * s.fleet.thrusters);
        let faulty: Vec<String> = fleet
            .iter()
            .filter(|t| !t.run.faults.is_empty())
            .map(|t| t.id.to_string())
            .collect();
        assert!(!faulty.is_empty());
        // Every rule matched at least one thruster.
        for r in &s.faults {
            assert!(fleet.iter().any(|t| fleetdiag_proto::keys::glob_match(
                &r.vehicle,
                &t.id.vehicle
            ) && fleetdiag_proto::keys::glob_match(
                &r.thruster,
                &t.id.thruster
            )));
        }
    }

    #[test]
    fn the_deploy_soak_scenario_speaks_only_for_auv_1() {
        let s = Scenario::parse(include_str!("../../deploy/sim/soak.toml")).expect("soak parses");
        s.validate().expect("valid");
        let fleet = s.thrusters().expect("ids");
        assert!(
            fleet.iter().all(|t| t.id.vehicle == "auv-1"),
            "the ACL lets auv-1 write only its own keys"
        );
        assert_eq!(fleet.iter().filter(|t| !t.run.faults.is_empty()).count(), 3);
    }

    #[test]
    fn truth_round_trips_every_shape() {
        let shapes = [
            FaultShape::Step,
            FaultShape::Ramp { rise_s: 1.5 },
            FaultShape::SmoothStep { rise_s: 2.0 },
            FaultShape::Sine { period_s: 8.0 },
            FaultShape::Intermittent {
                on_s: 0.5,
                off_s: 1.0,
            },
        ];
        let mut s = Scenario::paper(1, 2);
        s.faults = shapes
            .iter()
            .map(|&shape| {
                FaultRule::new(
                    "*",
                    "t1",
                    FaultSpec {
                        kind: FaultKind::Resistance,
                        shape,
                        magnitude: 0.05,
                        start_s: 1.0,
                        end_s: Some(9.0),
                    },
                )
            })
            .collect();
        let fleet = s.thrusters().expect("ids");
        let t1 = fleet.iter().find(|t| t.id.thruster == "t1").expect("t1");
        let back = faults_from_truth(&ground_truth(t1));
        assert_eq!(back.len(), shapes.len());
        for (a, b) in back.iter().zip(&t1.run.faults) {
            assert_eq!(a.shape, b.shape);
            for k in 0..100 {
                let t = k as f64 * 0.1;
                assert!(
                    (a.value(t) - b.value(t)).abs() < 1e-9,
                    "{:?} at {t}",
                    a.shape
                );
            }
        }
        let t0 = fleet.iter().find(|t| t.id.thruster == "t0").expect("t0");
        assert!(
            ground_truth(t0).faults.is_empty(),
            "healthy thrusters have an empty truth"
        );
    }

    #[test]
    fn parameter_spread_is_seeded_per_thruster() {
        let mut s = Scenario::paper(2, 2);
        s.fleet.parameter_spread = 0.05;
        let a = s.thrusters().expect("ids");
        let b = s.thrusters().expect("ids");
        assert_eq!(a[0].run.params, b[0].run.params);
        assert_ne!(a[0].run.params, a[1].run.params);
        assert!(a.iter().all(|t| t.run.params.validate().is_ok()));
    }
}
