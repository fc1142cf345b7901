//! What a bank takes and gives: samples, their rejection, estimates and
//! the output of one step.

use crate::isolation::{DiagnosisState, FaultKind, RESIDUALS, Transition};

/// One measurement of one thruster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Sample time, ns since the Unix epoch (any fixed origin works).
    pub t_ns: i64,
    /// Amplifier input voltage u applied from this instant on, V.
    pub input_v: f64,
    /// Measured shaft speed y₁ = ω + ω̃, rad/s.
    pub omega_rad_s: f64,
    /// Measured armature current y₂ = I, A.
    pub current_a: f64,
    /// Vehicle speed η, m/s.
    pub eta_m_s: f64,
}

/// Why a sample was rejected. The bank's state is unchanged by a rejection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SampleError {
    /// A field is NaN or infinite.
    NonFinite {
        /// Field name.
        field: &'static str,
    },
    /// A field is beyond the plausibility limits.
    OutOfRange {
        /// Field name.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// The sample time equals the previous one.
    DuplicateTime {
        /// The repeated time, ns.
        t_ns: i64,
    },
    /// The sample time is before the previous one.
    TimeWentBackwards {
        /// This sample's time, ns.
        t_ns: i64,
        /// The previous accepted sample's time, ns.
        last_ns: i64,
    },
}

/// Rejection reasons as counters name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectReason {
    /// [`SampleError::NonFinite`].
    NonFinite,
    /// [`SampleError::OutOfRange`].
    OutOfRange,
    /// [`SampleError::DuplicateTime`].
    DuplicateTime,
    /// [`SampleError::TimeWentBackwards`].
    TimeWentBackwards,
}

impl RejectReason {
    /// Stable snake-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            RejectReason::NonFinite => "non_finite",
            RejectReason::OutOfRange => "out_of_range",
            RejectReason::DuplicateTime => "duplicate_time",
            RejectReason::TimeWentBackwards => "time_went_backwards",
        }
    }
}

impl SampleError {
    /// The counter this rejection goes to.
    pub fn reason(&self) -> RejectReason {
        match self {
            SampleError::NonFinite { .. } => RejectReason::NonFinite,
            SampleError::OutOfRange { .. } => RejectReason::OutOfRange,
            SampleError::DuplicateTime { .. } => RejectReason::DuplicateTime,
            SampleError::TimeWentBackwards { .. } => RejectReason::TimeWentBackwards,
        }
    }
}

impl std::fmt::Display for SampleError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SampleError::NonFinite { field } => write!(f, "{field} is not finite"),
            SampleError::OutOfRange { field, value } => {
                write!(f, "{field} = {value} is out of range")
            }
            SampleError::DuplicateTime { t_ns } => {
                write!(f, "sample time {t_ns} ns repeats the previous one")
            }
            SampleError::TimeWentBackwards { t_ns, last_ns } => {
                write!(
                    f,
                    "sample time {t_ns} ns is before the previous {last_ns} ns"
                )
            }
        }
    }
}

impl std::error::Error for SampleError {}

/// Why a bank cannot be built.
#[derive(Debug, Clone, PartialEq)]
pub enum BankError {
    /// Bad thruster parameters.
    Params(crate::model::InvalidParams),
    /// The reduced-order design failed.
    Design(crate::design::DesignError),
    /// A fixed gain violates Theorem 1 or 2 over the envelope.
    Gain {
        /// The observer, e.g. `SO2 (torque)`.
        observer: &'static str,
        /// The configured gain g.
        gain: f64,
        /// The least gain the theorem allows over the envelope.
        required: f64,
        /// Theorem 1 (SO1, SO2) or 2 (SO3).
        theorem: u8,
        /// The fault bound the gain must hold, in words.
        holds: String,
    },
    /// A configuration value is out of its domain.
    Config {
        /// The key, e.g. `detection.debounce_s`.
        key: &'static str,
        /// Its value.
        value: f64,
        /// What it must be, e.g. `finite and > 0`.
        must: &'static str,
    },
    /// The residual bank cannot tell two faults apart (two equal columns of S).
    Indistinguishable {
        /// One fault's column.
        first: usize,
        /// The other's.
        second: usize,
    },
}

impl std::fmt::Display for BankError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BankError::Params(_) => write!(f, "thruster parameters refused"),
            BankError::Design(_) => write!(f, "reduced-order design failed"),
            BankError::Gain {
                observer,
                gain,
                required,
                theorem,
                holds,
            } => write!(
                f,
                "sliding mode gain refused: {observer}: g = {gain} cannot hold {holds}: \
                 Theorem {theorem} needs g > {required:.6}"
            ),
            BankError::Config { key, value, must } => {
                write!(
                    f,
                    "invalid bank configuration: {key} = {value} must be {must}"
                )
            }
            BankError::Indistinguishable { first, second } => write!(
                f,
                "the residual bank cannot tell fault {first} from fault {second}"
            ),
        }
    }
}

impl std::error::Error for BankError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            BankError::Params(e) => Some(e),
            BankError::Design(e) => Some(e),
            _ => None,
        }
    }
}

/// The identified fault sizes, each from its own sliding mode observer
/// through its tracker (`tracking.rs`), with their standard errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimates {
    /// M̃ from SO2 (22)–(23), N·m.
    pub torque_nm: f64,
    /// R̃ from SO1 (20)–(21), Ω.
    pub resistance_ohm: f64,
    /// ω̃ from SO3 (24), rad/s.
    pub speed_bias_rad_s: f64,
    /// Standard error of `torque_nm`, N·m (infinite before the first block).
    pub torque_std_nm: f64,
    /// Standard error of `resistance_ohm`, Ω.
    pub resistance_std_ohm: f64,
    /// Standard error of `speed_bias_rad_s`, rad/s.
    pub speed_bias_std_rad_s: f64,
}

impl Default for Estimates {
    fn default() -> Self {
        Self {
            torque_nm: 0.0,
            resistance_ohm: 0.0,
            speed_bias_rad_s: 0.0,
            torque_std_nm: f64::INFINITY,
            resistance_std_ohm: f64::INFINITY,
            speed_bias_std_rad_s: f64::INFINITY,
        }
    }
}

impl Estimates {
    /// The estimate of one fault kind with its unit.
    pub fn of(&self, kind: FaultKind) -> (f64, &'static str) {
        match kind {
            FaultKind::Torque => (self.torque_nm, "N·m"),
            FaultKind::Resistance => (self.resistance_ohm, "Ω"),
            FaultKind::SpeedSensor => (self.speed_bias_rad_s, "rad/s"),
        }
    }

    /// The standard error of the estimate of one fault kind.
    pub fn std_error_of(&self, kind: FaultKind) -> f64 {
        match kind {
            FaultKind::Torque => self.torque_std_nm,
            FaultKind::Resistance => self.resistance_std_ohm,
            FaultKind::SpeedSensor => self.speed_bias_std_rad_s,
        }
    }
}

/// The smallest fault of each kind that the bank detects and isolates
/// within `detection.detectable_within_s` at the noise and operating point
/// it measures, never below the configured `detection.min_*`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detectable {
    /// Torque M̃, N·m.
    pub torque_nm: f64,
    /// Resistance deviation R̃, Ω.
    pub resistance_ohm: f64,
    /// Speed-sensor error ω̃, rad/s.
    pub speed_bias_rad_s: f64,
}

/// What one accepted sample produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    /// The sample's time, ns.
    pub t_ns: i64,
    /// r₁ (model (17), A) and r₂ (model (18), rad/s): the diagnostic
    /// observers (19).
    pub residuals: [f64; RESIDUALS],
    /// The steady r₁, r₂ of the smallest innovation shift the sequential
    /// test detects within `detection.detectable_within_s` (A, rad/s):
    /// the residuals' scale, not a crossing level (`sequential.rs`).
    pub thresholds: [f64; RESIDUALS],
    /// State after this sample.
    pub state: DiagnosisState,
    /// Identified deviations (always filled).
    pub estimates: Estimates,
    /// The state change this sample caused, if any.
    pub transition: Option<Transition>,
    /// The observers were (re-)initialised at this sample (first sample or gap).
    pub reinitialised: bool,
    /// The residuals' noise is still being measured: no decision yet.
    pub learning: bool,
}

impl Output {
    /// The estimate of the isolated fault with its unit, if one is isolated.
    pub fn isolated_estimate(&self) -> Option<(FaultKind, f64, &'static str)> {
        self.state.fault().map(|k| {
            let (v, unit) = self.estimates.of(k);
            (k, v, unit)
        })
    }
}
