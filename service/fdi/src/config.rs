//! Tuning of a bank: fault envelope, observer gains, detection thresholds.
//! Every field has a default derived from the thruster model; a TOML file
//! only names what it changes. Units are SI and spelled in the field names.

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
        Self::adaptive(200.0)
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
    /// SO3, speed-sensor error ω̃ on model (17), eq. (24). Slower, because the
    /// current noise enters it multiplied by Rm/kw.
    pub speed_bias: SlidingGain,
    /// Below this |I| the resistance estimate R̃ = −Lm d₂/I is held, A.
    pub min_current_a: f64,
}

impl Default for ObserverGains {
    fn default() -> Self {
        Self {
            diagnostic_gain_per_s: 10.0,
            feedback_gain_per_s: 0.1,
            gain_margin: 2.0,
            torque: SlidingGain::adaptive(200.0),
            resistance: SlidingGain::adaptive(200.0),
            speed_bias: SlidingGain::adaptive(20.0),
            min_current_a: 1.0,
        }
    }
}

/// Where the residual thresholds come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case", tag = "mode")]
pub enum ThresholdMode {
    /// Half the steady residual of the smallest fault to detect
    /// ([`Detection::min_torque_nm`] …) at the nominal operating point.
    Model,
    /// Given thresholds.
    Fixed {
        /// |r₁| threshold (model (17), current), A.
        r1_a: f64,
        /// |r₂| threshold (model (18), speed), rad/s.
        r2_rad_s: f64,
    },
    /// Learned from the first `window_s` of healthy data: |mean| + z·σ per
    /// residual, z the two-sided Gaussian quantile of the per-sample
    /// false-alarm probability; never below a tenth of the model thresholds.
    Learn {
        /// Length of the healthy window, s.
        window_s: f64,
        /// Probability that one healthy sample exceeds the threshold.
        false_alarm_rate: f64,
    },
}

/// Fault detection and isolation logic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Detection {
    /// Threshold source.
    pub thresholds: ThresholdMode,
    /// Smallest torque fault to detect, N·m (model thresholds).
    pub min_torque_nm: f64,
    /// Smallest resistance deviation to detect, Ω (model thresholds).
    pub min_resistance_ohm: f64,
    /// Smallest speed-sensor error to detect, rad/s (model thresholds).
    pub min_speed_bias_rad_s: f64,
    /// Input voltage of the nominal operating point, V (model thresholds).
    pub nominal_input_v: f64,
    /// A residual pattern must hold this long before a fault is isolated, s.
    pub debounce_s: f64,
    /// All residuals must stay below the release level this long before a
    /// fault is cleared, s.
    pub clear_after_s: f64,
    /// A residual flag, once set, is released below this fraction of its threshold.
    pub hysteresis: f64,
    /// A gap between samples longer than this re-initialises the observers, s.
    pub max_gap_s: f64,
    /// After (re-)initialisation no new fault is declared for this long, s.
    pub warmup_s: f64,
}

impl Default for Detection {
    fn default() -> Self {
        Self {
            thresholds: ThresholdMode::Model,
            min_torque_nm: 0.01,
            min_resistance_ohm: 0.005,
            min_speed_bias_rad_s: 0.02,
            nominal_input_v: 5.0,
            debounce_s: 0.05,
            clear_after_s: 0.3,
            hysteresis: 0.5,
            max_gap_s: 0.1,
            warmup_s: 0.2,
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
    /// Sample plausibility limits.
    pub limits: SampleLimits,
}
