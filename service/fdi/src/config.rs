//! Tuning of a bank: fault envelope, observer gains, detection thresholds.
//! Every field has a default derived from the thruster model; a TOML file
//! only names what it changes. Units are SI and spelled in the field names.

use crate::bank::BankError;
use serde::{Deserialize, Serialize};

use crate::model::ThrusterParams;

/// The largest faults the sliding mode observers must identify, and the
/// operating limits where they must hold (Theorems 1 and 2 need
/// g > |D* d(t)| over the whole envelope).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultEnvelope {
    /// Largest external shaft torque |M̃|, N·m.
    pub max_torque_nm: f64,
    /// Largest armature-resistance deviation |R̃|, Ω.
    pub max_resistance_ohm: f64,
    /// Largest speed-sensor error |ω̃|, rad/s.
    pub max_speed_bias_rad_s: f64,
    /// Largest input voltage |u| the thruster is driven with, V.
    pub max_input_v: f64,
    /// Largest armature current |I|, A. `None`: the stall current
    /// ku·max_input_v/Rm of the model.
    pub max_current_a: Option<f64>,
}

impl Default for FaultEnvelope {
    fn default() -> Self {
        Self {
            max_torque_nm: 0.5,
            max_resistance_ohm: 0.3,
            max_speed_bias_rad_s: 1.0,
            max_input_v: 10.0,
            max_current_a: None,
        }
    }
}

impl FaultEnvelope {
    /// The current limit in force, A.
    pub fn current_limit_a(&self, p: &ThrusterParams) -> f64 {
        self.max_current_a.unwrap_or(p.ku * self.max_input_v / p.rm)
    }
}

/// A fixed sliding-mode gain pair, as the paper configures them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FixedGain {
    /// g of (10), in the units of the fault d it must dominate.
    pub g: f64,
    /// Boundary-layer width δ of (10), in the units of the model output.
    pub delta: f64,
}

/// What the input column `u` of a sample means between samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputPath {
    /// u is the voltage applied from the sample's instant until the next
    /// sample: exact for a gateway that sends every control update.
    Held,
    /// u moves linearly from this sample's value to the next one's.
    Linear,
    /// Learned from healthy data: u moves by λ times the next sample's
    /// change over the interval, 0 ≤ λ ≤ 1 (λ = 0 is `held`; a gateway that
    /// sends every n-th sample of a held loop gives λ ≈ 1 − 1/n).
    Auto,
}

/// Default linear bandwidth of the sliding mode observers inside their
/// boundary layer, 1/s: fast (a small δ, close to the discontinuous
/// injection of Section 3), so that the equivalent injection passes the
/// fault's time course and the noise is left to [`Identification`].
pub const DEFAULT_SLIDING_BANDWIDTH_PER_S: f64 = 5000.0;

/// How one sliding mode observer gets its gain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlidingGain {
    /// Linear bandwidth inside the boundary layer, 1/s: δ = g|D*|/bandwidth,
    /// so the estimate follows the fault with this time constant.
    pub bandwidth_per_s: f64,
    /// Paper-style fixed (g, δ), checked against the envelope. `None`: g is
    /// derived per sample from the envelope at the current operating point.
    pub fixed: Option<FixedGain>,
}

impl SlidingGain {
    const fn adaptive(bandwidth_per_s: f64) -> Self {
        Self {
            bandwidth_per_s,
            fixed: None,
        }
    }
}

impl Default for SlidingGain {
    fn default() -> Self {
        Self::adaptive(DEFAULT_SLIDING_BANDWIDTH_PER_S)
    }
}

/// Observer gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverGains {
    /// K_D of the diagnostic observers (19), 1/s.
    pub diagnostic_gain_per_s: f64,
    /// K of the sliding mode observers (8), 1/s (the paper's 0.1).
    pub feedback_gain_per_s: f64,
    /// Factor by which the adaptive g exceeds the envelope's |D* d|.
    pub gain_margin: f64,
    /// SO2, torque M̃ on model (18), eq. (22)–(23).
    pub torque: SlidingGain,
    /// SO1, resistance R̃ on model (17), eq. (20)–(21).
    pub resistance: SlidingGain,
    /// SO3, speed-sensor error ω̃ on model (17), eq. (24).
    pub speed_bias: SlidingGain,
    /// Below this |I| the resistance estimate R̃ = −Lm d₂/I is held, A.
    pub min_current_a: f64,
    /// What `u` means between samples.
    pub input_path: InputPath,
}

impl Default for ObserverGains {
    fn default() -> Self {
        Self {
            diagnostic_gain_per_s: 10.0,
            feedback_gain_per_s: 0.1,
            gain_margin: 2.0,
            torque: SlidingGain::adaptive(DEFAULT_SLIDING_BANDWIDTH_PER_S),
            resistance: SlidingGain::adaptive(DEFAULT_SLIDING_BANDWIDTH_PER_S),
            speed_bias: SlidingGain::adaptive(DEFAULT_SLIDING_BANDWIDTH_PER_S),
            min_current_a: 1.0,
            input_path: InputPath::Auto,
        }
    }
}

/// Fault detection and isolation logic.
///
/// Each residual is tested by a two-sided CUSUM (Basseville & Nikiforov,
/// §2.2) on the block means of its model's innovation, standardised by the
/// noise measured on the thruster's own data (`sequential.rs`). The
/// test's threshold follows from `false_alarms_per_hour`; the smallest
/// faults (`min_*`) set its reference drift and are the floor of every
/// reported detectable size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Detection {
    /// Target rate of false alarms of one healthy thruster, per hour of
    /// sample time (all residuals and both signs together).
    pub false_alarms_per_hour: f64,
    /// Length of the evidence blocks the test runs on, s (a block holds at
    /// least one sample interval).
    pub block_s: f64,
    /// The residual noise is first measured over this much healthy data
    /// before any decision, s (and at least 30 blocks).
    pub noise_warmup_s: f64,
    /// Memory of the running noise estimate afterwards, s.
    pub noise_memory_s: f64,
    /// Smallest torque fault to detect, N·m: half its signature is the
    /// test's reference drift, and no detectable size is reported below it.
    pub min_torque_nm: f64,
    /// Smallest resistance deviation to detect, Ω (as `min_torque_nm`).
    pub min_resistance_ohm: f64,
    /// Smallest speed-sensor error to detect, rad/s (as `min_torque_nm`).
    pub min_speed_bias_rad_s: f64,
    /// Input voltage of the nominal operating point the signatures of the
    /// smallest faults are taken at, V.
    pub nominal_input_v: f64,
    /// The reported detectable size of a fault kind is the one the test
    /// detects within this delay on average, s.
    pub detectable_within_s: f64,
    /// A residual pattern must hold this long before a fault is isolated, s.
    pub debounce_s: f64,
    /// An isolated fault is relabelled only when another kind's pattern and
    /// evidence have held this long, s.
    pub relabel_s: f64,
    /// All residuals must stay released this long before a fault is cleared, s.
    pub clear_after_s: f64,
    /// An interval longer than this many typical intervals is a hole: it
    /// carries no evidence, and its innovation is not fed to the observers.
    pub hole_factor: f64,
    /// Relative uncertainty of the armature inductance Lm (and so of the
    /// current's response to an input step). Right after an input step,
    /// the intervals whose innovation an Lm this far off would move enough
    /// to show in a block mean of an electrical model carry no evidence for
    /// it (at 1 kHz and up: the first few samples of the transient).
    pub inductance_tolerance: f64,
    /// A gap between samples longer than this re-initialises the observers, s.
    pub max_gap_s: f64,
    /// After (re-)initialisation no new fault is declared for this long, s.
    pub warmup_s: f64,
}

impl Default for Detection {
    fn default() -> Self {
        Self {
            false_alarms_per_hour: 1e-3,
            block_s: 0.01,
            noise_warmup_s: 1.0,
            noise_memory_s: 30.0,
            min_torque_nm: 0.01,
            min_resistance_ohm: 0.005,
            min_speed_bias_rad_s: 0.02,
            nominal_input_v: 5.0,
            detectable_within_s: 1.0,
            debounce_s: 0.05,
            relabel_s: 0.2,
            clear_after_s: 0.3,
            hole_factor: 1.5,
            inductance_tolerance: 0.3,
            max_gap_s: 0.1,
            warmup_s: 0.2,
        }
    }
}

/// Identification of the fault sizes from the sliding mode observers'
/// equivalent output injection (`tracking.rs`).
///
/// Each size is tracked by an interacting-multiple-model Kalman filter of
/// two fault models: a level that drifts slowly, and a level with a slope
/// driven by white acceleration. The measurement noise is the one the
/// detection measures; the process noises follow from the smallest fault of
/// each kind (`detection.min_*`) and the time scales below.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Identification {
    /// Time over which a steady fault's level may drift by the smallest
    /// fault's size, s (the level model's process noise).
    pub level_drift_time_s: f64,
    /// Angular rate at which a fault of the smallest size may move in the
    /// trend model, rad/s: its acceleration noise is min²·rate³.
    pub agility_per_s: f64,
    /// Mean time a fault is expected to hold steady before it starts to
    /// move, s (the IMM's switch from the level to the trend model).
    pub steady_time_s: f64,
    /// Mean time a fault is expected to keep moving, s (the switch back).
    pub moving_time_s: f64,
    /// A block whose innovation exceeds this many standard errors restarts
    /// the filter at the new level (a step).
    pub restart_sigma: f64,
}

impl Default for Identification {
    fn default() -> Self {
        Self {
            level_drift_time_s: 100.0,
            agility_per_s: 3.0,
            steady_time_s: 5.0,
            moving_time_s: 0.5,
            restart_sigma: 5.0,
        }
    }
}

/// Whether a bank learns its thruster's baseline before diagnosing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommissionMode {
    /// Learn the baseline from the thruster's first healthy data, then
    /// diagnose against it (`commissioning.rs`).
    Auto,
    /// Diagnose against the datasheet model from the first sample.
    Off,
}

/// Commissioning: learning each thruster's own baseline of model (16)
/// (`commissioning.rs`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Commissioning {
    /// `auto` (learn, then diagnose) or `off` (the datasheet as is).
    pub commission: CommissionMode,
    /// Least data to learn from, s of sample time.
    pub min_window_s: f64,
    /// After this much data, parameters the data do not determine keep
    /// their datasheet values, s.
    pub max_window_s: f64,
    /// The standard error each learned parameter must reach, in units of
    /// the smallest fault (`detection.min_*`) it could hide.
    pub resolution: f64,
    /// Relative standard error a parameter must reach to count as
    /// determined before `max_window_s`.
    pub precision: f64,
    /// A learned parameter this far from its datasheet value (relative) is
    /// not learned: the deviation is left for the diagnosis to report.
    pub datasheet_tolerance: f64,
    /// Memory of the lifetime tracking of the learned parameters after
    /// commissioning, s.
    pub drift_memory_s: f64,
}

impl Default for Commissioning {
    fn default() -> Self {
        Self {
            commission: CommissionMode::Auto,
            min_window_s: 10.0,
            max_window_s: 60.0,
            resolution: 0.2,
            precision: 0.005,
            datasheet_tolerance: 0.10,
            drift_memory_s: 3600.0,
        }
    }
}

/// Limits beyond which a sample is rejected as implausible.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SampleLimits {
    /// |u| limit, V.
    pub max_input_v: f64,
    /// |ω| limit, rad/s.
    pub max_speed_rad_s: f64,
    /// |I| limit, A.
    pub max_current_a: f64,
    /// |η| limit, m/s.
    pub max_vehicle_speed_m_s: f64,
}

impl Default for SampleLimits {
    fn default() -> Self {
        Self {
            max_input_v: 1e4,
            max_speed_rad_s: 1e5,
            max_current_a: 1e5,
            max_vehicle_speed_m_s: 100.0,
        }
    }
}

/// Everything a [`crate::Bank`] needs besides the thruster parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BankConfig {
    /// Fault envelope for the gains.
    pub envelope: FaultEnvelope,
    /// Observer gains.
    pub observers: ObserverGains,
    /// Detection and isolation.
    pub detection: Detection,
    /// Identification of the fault sizes.
    pub identification: Identification,
    /// Sample plausibility limits.
    pub limits: SampleLimits,
    /// Learning the thruster's own baseline.
    pub commissioning: Commissioning,
}

impl BankConfig {
    /// This configuration with commissioning off: the datasheet model is
    /// diagnosed against from the first sample.
    #[must_use]
    pub fn datasheet(mut self) -> Self {
        self.commissioning.commission = CommissionMode::Off;
        self
    }
}

/// Refuses a configuration that no bank can run.
pub(crate) fn validate_config(c: &BankConfig) -> Result<(), BankError> {
    check_all(&positive_values(c), |v| v > 0.0, "finite and > 0")?;
    check_all(&non_negative_values(c), |v| v >= 0.0, "finite and >= 0")?;
    check_gains_and_windows(c)
}

/// Every `(key, value)` finite and `ok`, else the first that is not.
fn check_all(
    values: &[(&'static str, f64)],
    ok: fn(f64) -> bool,
    must: &'static str,
) -> Result<(), BankError> {
    match values.iter().find(|(_, v)| !(v.is_finite() && ok(*v))) {
        Some(&(key, value)) => Err(BankError::Config { key, value, must }),
        None => Ok(()),
    }
}

/// The values that must be > 0.
fn positive_values(c: &BankConfig) -> Vec<(&'static str, f64)> {
    vec![
        (
            "observers.diagnostic_gain_per_s",
            c.observers.diagnostic_gain_per_s,
        ),
        ("observers.gain_margin", c.observers.gain_margin),
        (
            "observers.torque.bandwidth_per_s",
            c.observers.torque.bandwidth_per_s,
        ),
        (
            "observers.resistance.bandwidth_per_s",
            c.observers.resistance.bandwidth_per_s,
        ),
        (
            "observers.speed_bias.bandwidth_per_s",
            c.observers.speed_bias.bandwidth_per_s,
        ),
        ("observers.min_current_a", c.observers.min_current_a),
        ("envelope.max_torque_nm", c.envelope.max_torque_nm),
        ("envelope.max_resistance_ohm", c.envelope.max_resistance_ohm),
        (
            "envelope.max_speed_bias_rad_s",
            c.envelope.max_speed_bias_rad_s,
        ),
        ("envelope.max_input_v", c.envelope.max_input_v),
        ("detection.max_gap_s", c.detection.max_gap_s),
        (
            "detection.false_alarms_per_hour",
            c.detection.false_alarms_per_hour,
        ),
        ("detection.block_s", c.detection.block_s),
        ("detection.noise_memory_s", c.detection.noise_memory_s),
        (
            "detection.detectable_within_s",
            c.detection.detectable_within_s,
        ),
        ("detection.hole_factor", c.detection.hole_factor),
        (
            "identification.level_drift_time_s",
            c.identification.level_drift_time_s,
        ),
        (
            "identification.agility_per_s",
            c.identification.agility_per_s,
        ),
        (
            "identification.steady_time_s",
            c.identification.steady_time_s,
        ),
        (
            "identification.moving_time_s",
            c.identification.moving_time_s,
        ),
        (
            "identification.restart_sigma",
            c.identification.restart_sigma,
        ),
        ("detection.min_torque_nm", c.detection.min_torque_nm),
        (
            "detection.min_resistance_ohm",
            c.detection.min_resistance_ohm,
        ),
        (
            "detection.min_speed_bias_rad_s",
            c.detection.min_speed_bias_rad_s,
        ),
    ]
}

/// The values that must be >= 0.
fn non_negative_values(c: &BankConfig) -> Vec<(&'static str, f64)> {
    vec![
        (
            "observers.feedback_gain_per_s",
            c.observers.feedback_gain_per_s,
        ),
        ("detection.debounce_s", c.detection.debounce_s),
        ("detection.clear_after_s", c.detection.clear_after_s),
        ("detection.warmup_s", c.detection.warmup_s),
        ("detection.noise_warmup_s", c.detection.noise_warmup_s),
        ("detection.relabel_s", c.detection.relabel_s),
        ("commissioning.min_window_s", c.commissioning.min_window_s),
    ]
}

/// The current bound, fixed gains, commissioning windows and hole factor.
fn check_gains_and_windows(c: &BankConfig) -> Result<(), BankError> {
    if let Some(i) = c.envelope.max_current_a
        && !(i.is_finite() && i > 0.0)
    {
        return Err(BankError::Config {
            key: "envelope.max_current_a",
            value: i,
            must: "finite and > 0",
        });
    }
    for (gain_key, delta_key, fixed) in [
        (
            "observers.torque.fixed.g",
            "observers.torque.fixed.delta",
            c.observers.torque.fixed,
        ),
        (
            "observers.resistance.fixed.g",
            "observers.resistance.fixed.delta",
            c.observers.resistance.fixed,
        ),
        (
            "observers.speed_bias.fixed.g",
            "observers.speed_bias.fixed.delta",
            c.observers.speed_bias.fixed,
        ),
    ] {
        let Some(FixedGain { g, delta }) = fixed else {
            continue;
        };
        if !g.is_finite() {
            return Err(BankError::Config {
                key: gain_key,
                value: g,
                must: "finite",
            });
        }
        if !(delta.is_finite() && delta > 0.0) {
            return Err(BankError::Config {
                key: delta_key,
                value: delta,
                must: "finite and > 0",
            });
        }
    }
    let k = &c.commissioning;
    check_all(
        &[
            ("commissioning.resolution", k.resolution),
            ("commissioning.precision", k.precision),
            ("commissioning.datasheet_tolerance", k.datasheet_tolerance),
            ("commissioning.drift_memory_s", k.drift_memory_s),
        ],
        |v| v > 0.0,
        "finite and > 0",
    )?;
    if !(k.max_window_s >= k.min_window_s && k.max_window_s.is_finite()) {
        return Err(BankError::Config {
            key: "commissioning.max_window_s",
            value: k.max_window_s,
            must: "finite and >= commissioning.min_window_s",
        });
    }
    let tolerance = c.detection.inductance_tolerance;
    if !(0.0..1.0).contains(&tolerance) {
        return Err(BankError::Config {
            key: "detection.inductance_tolerance",
            value: tolerance,
            must: ">= 0 and < 1",
        });
    }
    if c.detection.hole_factor <= 1.0 {
        return Err(BankError::Config {
            key: "detection.hole_factor",
            value: c.detection.hole_factor,
            must: "> 1",
        });
    }
    Ok(())
}
