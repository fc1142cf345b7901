//! Fault scenarios, control-input and vehicle-speed profiles, and the sampled
//! simulation of one thruster.

use fleetdiag_fdi::{FaultKind, Sample, ThrusterParams};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::plant::{FaultValues, Plant};

mod signal;
pub use signal::Signal;

/// Time course of a fault between its start and end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "shape")]
pub enum FaultShape {
    /// Full magnitude from start to end.
    Step,
    /// Linear from 0 at start to the magnitude after `rise_s`, then held.
    Ramp {
        /// Rise time, s.
        rise_s: f64,
    },
    /// Smoothstep 3x²−2x³ from 0 to the magnitude over `rise_s`, then held.
    SmoothStep {
        /// Rise time, s.
        rise_s: f64,
    },
    /// magnitude · sin(2π (t − start)/period_s).
    Sine {
        /// Period, s.
        period_s: f64,
    },
    /// On for `on_s`, off for `off_s`, repeating from start.
    Intermittent {
        /// On time, s.
        on_s: f64,
        /// Off time, s.
        off_s: f64,
    },
}

/// One injected fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FaultSpec {
    /// Which fault.
    pub kind: FaultKind,
    /// Its time course.
    pub shape: FaultShape,
    /// Amplitude in the fault's unit: N·m, Ω or rad/s.
    pub magnitude: f64,
    /// Onset, s from the start of the run.
    pub start_s: f64,
    /// End, s; `None` means until the end of the run.
    pub end_s: Option<f64>,
}

impl FaultSpec {
    /// A fault of full `magnitude` (its kind's unit) from `start_s` to
    /// `end_s` (None: to the end of the run).
    pub fn step(kind: FaultKind, magnitude: f64, start_s: f64, end_s: Option<f64>) -> Self {
        Self {
            kind,
            shape: FaultShape::Step,
            magnitude,
            start_s,
            end_s,
        }
    }

    /// The fault's value at time t (0 outside [start, end)).
    pub fn value(&self, t_s: f64) -> f64 {
        if t_s < self.start_s || self.end_s.is_some_and(|end| t_s >= end) {
            return 0.0;
        }
        let x = t_s - self.start_s;
        let unit = match self.shape {
            FaultShape::Step => 1.0,
            FaultShape::Ramp { rise_s } => (x / rise_s).min(1.0),
            FaultShape::SmoothStep { rise_s } => {
                let s = (x / rise_s).min(1.0);
                s * s * (3.0 - 2.0 * s)
            }
            FaultShape::Sine { period_s } => (std::f64::consts::TAU * x / period_s).sin(),
            FaultShape::Intermittent { on_s, off_s } => {
                if x % (on_s + off_s) < on_s {
                    1.0
                } else {
                    0.0
                }
            }
        };
        self.magnitude * unit
    }

    /// Largest |value| over the fault's life: the amplitude errors are scored against.
    pub fn amplitude(&self) -> f64 {
        self.magnitude.abs()
    }
}

/// Sum of the faults' physical values at t.
pub fn fault_values(faults: &[FaultSpec], t_s: f64) -> FaultValues {
    let mut v = FaultValues::default();
    for f in faults {
        let x = f.value(t_s);
        match f.kind {
            FaultKind::Torque => v.torque_nm += x,
            FaultKind::Resistance => v.resistance_ohm += x,
            FaultKind::SpeedSensor => v.speed_bias_rad_s += x,
        }
    }
    v
}

/// The sensor and gateway model: per-channel noise and quantisation, and
/// the timing of what reaches the service.
///
/// The plant's control loop runs at the run's `rate_hz`, its input held
/// between the loop's instants. Each instant is moved by up to
/// `jitter_fraction` of the period (uniformly, the plant sees the moved
/// instants); a sample is dropped with probability `drop_probability` (lost
/// on the way: the loop went on); and only every `decimation`-th sample is
/// sent, as a gateway that thins a fast loop does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    /// Gaussian noise σ on the measured speed, rad/s.
    pub speed_rad_s: f64,
    /// Gaussian noise σ on the measured current, A.
    pub current_a: f64,
    /// Quantisation step of the speed reading, rad/s (0: none).
    pub speed_quantum_rad_s: f64,
    /// Quantisation step of the current reading, A (0: none).
    pub current_quantum_a: f64,
    /// Largest timing jitter of a sample instant, as a fraction of the
    /// period (0 ≤ j < 0.5).
    pub jitter_fraction: f64,
    /// Probability that a sample is lost (0 ≤ p < 1).
    pub drop_probability: f64,
    /// Only every n-th sample of the loop is sent (1: all).
    pub decimation: u32,
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            speed_rad_s: 0.0,
            current_a: 0.0,
            speed_quantum_rad_s: 0.0,
            current_quantum_a: 0.0,
            jitter_fraction: 0.0,
            drop_probability: 0.0,
            decimation: 1,
        }
    }
}

impl Noise {
    /// Light, realistic sensor noise: σ_ω = 0.002 rad/s, σ_I = 0.01 A, a
    /// 0.001 rad/s and 1 mA quantisation.
    pub const LIGHT: Noise = Noise {
        speed_rad_s: 0.002,
        current_a: 0.01,
        speed_quantum_rad_s: 0.001,
        current_quantum_a: 0.001,
        jitter_fraction: 0.0,
        drop_probability: 0.0,
        decimation: 1,
    };

    /// Ten times the light noise (σ_ω = 0.02 rad/s, σ_I = 0.1 A), the same
    /// quantisation.
    pub const TEN_TIMES_LIGHT: Noise = Noise {
        speed_rad_s: 0.02,
        current_a: 0.1,
        ..Noise::LIGHT
    };

    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
        let non_negative = [
            ("noise.speed_rad_s", self.speed_rad_s),
            ("noise.current_a", self.current_a),
            ("noise.speed_quantum_rad_s", self.speed_quantum_rad_s),
            ("noise.current_quantum_a", self.current_quantum_a),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v} must be finite and >= 0"));
            }
        }
        if !(0.0..0.5).contains(&self.jitter_fraction) {
            return Err(format!(
                "noise.jitter_fraction = {} must be in [0, 0.5)",
                self.jitter_fraction
            ));
        }
        if !(0.0..1.0).contains(&self.drop_probability) {
            return Err(format!(
                "noise.drop_probability = {} must be in [0, 1)",
                self.drop_probability
            ));
        }
        if self.decimation == 0 {
            return Err("noise.decimation must be >= 1".into());
        }
        Ok(())
    }
}

fn quantise(x: f64, quantum: f64) -> f64 {
    if quantum > 0.0 {
        (x / quantum).round() * quantum
    } else {
        x
    }
}

/// Everything needed to simulate one thruster.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrusterRun {
    /// Plant parameters.
    pub params: ThrusterParams,
    /// Control input u(t), V.
    pub input_v: Signal,
    /// Vehicle speed η(t), m/s.
    pub eta_m_s: Signal,
    /// Injected faults.
    pub faults: Vec<FaultSpec>,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Measurement noise.
    pub noise: Noise,
    /// Seed of the noise.
    pub seed: u64,
    /// Time of the first sample, ns since the Unix epoch.
    pub epoch_ns: i64,
}

/// One simulated sample with the truth behind it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    /// Time since the start of the run, s.
    pub t_s: f64,
    /// What the sensors reported.
    pub sample: Sample,
    /// The faults acting at the sample instant.
    pub truth: FaultValues,
}

/// A smaller thruster than the paper's, every parameter different, so that
/// tests are not tuned to the paper's numbers.
pub fn small_thruster() -> ThrusterParams {
    ThrusterParams {
        kv: 3e-4,
        j: 0.012,
        rm: 1.1,
        lm: 0.0006,
        kw: 0.09,
        ku: 24.0,
        km: 0.09,
        diameter: 0.12,
        k: [0.02, 0.015, 0.0, -0.015],
        rho: 1025.0,
    }
}

/// The small thruster's mission command, V: a random walk from 12 V, a
/// knot every 0.5 s, steps of σ 0.6 V, within 6–18 V, realised for
/// `duration_s` from `seed`.
pub fn small_mission_input(duration_s: f64, seed: u64) -> Signal {
    Signal::RandomWalk {
        start: 12.0,
        step_std: 0.6,
        min: 6.0,
        max: 18.0,
        interval_s: 0.5,
        knots: Default::default(),
    }
    .realise(duration_s, seed)
}

/// The paper's single-fault scenario of Section 5 for one fault kind.
pub fn paper_fault(kind: FaultKind) -> FaultSpec {
    match kind {
        // M̃ = 0.2 sin((t − 3)π/4) N·m on 3–7 s.
        FaultKind::Torque => FaultSpec {
            kind,
            shape: FaultShape::Sine { period_s: 8.0 },
            magnitude: 0.2,
            start_s: 3.0,
            end_s: Some(7.0),
        },
        // R̃ rising smoothly to 0.1 Ω over 5–10 s, then held.
        FaultKind::Resistance => FaultSpec {
            kind,
            shape: FaultShape::SmoothStep { rise_s: 5.0 },
            magnitude: 0.1,
            start_s: 5.0,
            end_s: None,
        },
        // ω̃ = 0.2 rad/s on 4–10 s.
        FaultKind::SpeedSensor => FaultSpec::step(kind, 0.2, 4.0, Some(10.0)),
    }
}

impl ThrusterRun {
    /// The paper's thruster, input 5 + sin t, η = 0, noise-free, 12 s.
    pub fn paper(faults: Vec<FaultSpec>, rate_hz: f64) -> Self {
        Self {
            params: ThrusterParams::PAPER,
            input_v: Signal::paper_input(),
            eta_m_s: Signal::constant(0.0),
            faults,
            rate_hz,
            duration_s: 12.0,
            noise: Noise::default(),
            seed: 0,
            epoch_ns: 0,
        }
    }

    /// [`small_thruster`] on a moving mission, 14 s: the input a random
    /// walk of 0.6 V steps between knots 0.5 s apart within 6–18 V (from
    /// 12 V), the vehicle speeding up from 0 to 0.8 m/s over 1–9 s, light
    /// noise with sample times jittered by 20% and 1% of samples dropped.
    pub fn small_moving(faults: Vec<FaultSpec>, rate_hz: f64, seed: u64) -> Self {
        let duration_s = 14.0;
        Self {
            params: small_thruster(),
            input_v: small_mission_input(duration_s, seed),
            eta_m_s: Signal::Ramp {
                from: 0.0,
                to: 0.8,
                start_s: 1.0,
                end_s: 9.0,
            },
            faults,
            rate_hz,
            duration_s,
            noise: Noise {
                jitter_fraction: 0.2,
                drop_probability: 0.01,
                ..Noise::LIGHT
            },
            seed,
            epoch_ns: 1_700_000_000_000_000_000,
        }
    }

    /// Simulates the run and calls `sink` with every sample in time order.
    pub fn simulate(&self, mut sink: impl FnMut(&Record)) {
        for record in self.sampler() {
            sink(&record);
        }
    }

    /// The run as an iterator of samples, for interleaving many thrusters.
    pub fn sampler(&self) -> Sampler {
        let period_ns = (1e9 / self.rate_hz).round() as i64;
        let rng = StdRng::seed_from_u64(self.seed);
        // The timing draws have a stream of their own, so that adding
        // jitter or drops leaves the sensor noise sequence unchanged.
        let timing = StdRng::seed_from_u64(self.seed ^ 0x5EED_71A1_0000_0001);
        Sampler {
            plant: Plant::at_equilibrium(self.params, self.input_v.at(0.0), self.eta_m_s.at(0.0)),
            rng,
            timing,
            speed_noise: Normal::new(0.0, self.noise.speed_rad_s.max(0.0)).ok(),
            current_noise: Normal::new(0.0, self.noise.current_a.max(0.0)).ok(),
            period_ns,
            samples: (self.duration_s * self.rate_hz).round() as i64,
            k: 0,
            next_t_ns: 0,
            run: self.clone(),
        }
    }
}

/// The samples of one [`ThrusterRun`], produced one at a time.
#[derive(Debug, Clone)]
pub struct Sampler {
    run: ThrusterRun,
    plant: Plant,
    rng: StdRng,
    timing: StdRng,
    speed_noise: Option<Normal<f64>>,
    current_noise: Option<Normal<f64>>,
    period_ns: i64,
    samples: i64,
    k: i64,
    /// Time of the loop's next instant since the start, ns (jittered).
    next_t_ns: i64,
}

impl Iterator for Sampler {
    type Item = Record;

    fn next(&mut self) -> Option<Record> {
        loop {
            if self.k > self.samples {
                return None;
            }
            let record = self.instant();
            let noise = self.run.noise;
            let sent = self.k % i64::from(noise.decimation.max(1)) == 0;
            let lost = noise.drop_probability > 0.0
                && self.timing.random::<f64>() < noise.drop_probability;
            self.advance_to_next_instant();
            if sent && !lost {
                return Some(record);
            }
        }
    }
}

impl Sampler {
    /// The sensors' reading at the loop's current instant.
    fn instant(&mut self) -> Record {
        let run = &self.run;
        let t_ns = self.next_t_ns;
        let t_s = t_ns as f64 * 1e-9;
        let truth = fault_values(&run.faults, t_s);
        let u = run.input_v.at(t_s);
        let eta = run.eta_m_s.at(t_s);
        let mut omega = self.plant.omega_rad_s + truth.speed_bias_rad_s;
        let mut current = self.plant.current_a;
        if let Some(n) = self.speed_noise {
            omega += n.sample(&mut self.rng);
        }
        if let Some(n) = self.current_noise {
            current += n.sample(&mut self.rng);
        }
        let omega = quantise(omega, run.noise.speed_quantum_rad_s);
        let current = quantise(current, run.noise.current_quantum_a);
        Record {
            t_s,
            sample: Sample {
                t_ns: run.epoch_ns + t_ns,
                input_v: u,
                omega_rad_s: omega,
                current_a: current,
                eta_m_s: eta,
            },
            truth,
        }
    }

    /// Integrates the plant, input held, to the loop's next (jittered) instant.
    fn advance_to_next_instant(&mut self) {
        let run = &self.run;
        let t_ns = self.next_t_ns;
        let t_s = t_ns as f64 * 1e-9;
        self.k += 1;
        let jitter = run.noise.jitter_fraction;
        let offset = if jitter > 0.0 {
            let x: f64 = self.timing.random::<f64>() * 2.0 - 1.0;
            (x * jitter * self.period_ns as f64).round() as i64
        } else {
            0
        };
        self.next_t_ns = (self.k * self.period_ns + offset).max(t_ns + 1);
        let h = (self.next_t_ns - t_ns) as f64 * 1e-9;
        let u = run.input_v.at(t_s);
        self.plant.advance(
            t_s,
            h,
            u,
            |t| run.eta_m_s.at(t),
            |t| fault_values(&run.faults, t),
        );
    }
}

#[cfg(test)]
mod tests;
