//! The observer bank of one thruster: two diagnostic observers for
//! isolation, three sliding mode observers for identification, one
//! `step` per sample.

use crate::commissioning::{Baseline, Learner, LearnerDesign};
use crate::config::{BankConfig, CommissionMode, FixedGain, InputPath, SlidingGain};
use crate::design::{FaultRef, RANK_TOLERANCE, ReducedModel, SyndromeMatrix};
use crate::discrete::{channel_weights, first_order_hold, phi1, phi2};
use crate::evidence::{Evidence, EvidenceDesign, MODELS, ModelSignature};
use crate::isolation::{
    DiagnosisState, FaultKind, IsolationTiming, Isolator, RESIDUALS, Transition,
};
use crate::model::ThrusterParams;
use crate::tracking::TrackerTuning;
use std::sync::Arc;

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
    /// All reasons, for counters.
    pub const ALL: [RejectReason; 4] = [
        RejectReason::NonFinite,
        RejectReason::OutOfRange,
        RejectReason::DuplicateTime,
        RejectReason::TimeWentBackwards,
    ];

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
    Gain(String),
    /// A configuration value is out of its domain.
    Config(String),
}

impl std::fmt::Display for BankError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BankError::Params(e) => e.fmt(f),
            BankError::Design(e) => write!(f, "reduced-order design: {e}"),
            BankError::Gain(s) => write!(f, "sliding mode gain refused: {s}"),
            BankError::Config(s) => write!(f, "invalid bank configuration: {s}"),
        }
    }
}

impl std::error::Error for BankError {}

/// The identified fault sizes, each from its own sliding mode observer
/// through its tracker ([`crate::tracking`]), with their standard errors.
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
    /// the residuals' scale, not a crossing level ([`crate::sequential`]).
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

/// Runtime form of a one-dimensional reduced model for the two-channel
/// thruster: z = R*y, z' = αz + (J* − αR*)y + G*u + C*Ψ + q.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ScalarModel {
    r_star: [f64; 2],
    alpha: f64,
    j_perp: [f64; 2],
    g_star: f64,
    c_star: f64,
}

impl ScalarModel {
    fn from_design(m: &ReducedModel) -> Self {
        let r = [m.r_star[0], m.r_star[1]];
        let norm2 = r[0] * r[0] + r[1] * r[1];
        let alpha = (m.j_star[0] * r[0] + m.j_star[1] * r[1]) / norm2;
        Self {
            r_star: r,
            alpha,
            j_perp: [m.j_star[0] - alpha * r[0], m.j_star[1] - alpha * r[1]],
            g_star: m.g_star[0],
            c_star: m.c_star.first().copied().unwrap_or(0.0),
        }
    }

    /// The innovation rate q over one interval in the form the module docs
    /// of [`crate::discrete`] derive it; `drift[j]` is the known drift c₁ of
    /// channel j's forcing over the interval. The step uses the same linear
    /// form expanded once per interval ([`Self::innovation_row`]); this one
    /// is its reference in the tests.
    #[cfg(test)]
    fn innovation(
        &self,
        c: &IntervalCoefficients,
        prev: &Point,
        next: &Point,
        drift: &[f64; 2],
    ) -> f64 {
        let z0 = self.r_star[0] * prev.y[0] + self.r_star[1] * prev.y[1];
        let z1 = self.r_star[0] * next.y[0] + self.r_star[1] * next.y[1];
        let beta0 = self.j_perp[0] * prev.y[0]
            + self.j_perp[1] * prev.y[1]
            + self.g_star * prev.u
            + self.c_star * prev.psi;
        let paths = self.j_perp[0]
            * (c.w_delta[0] * (next.y[0] - prev.y[0]) + c.w_drift[0] * drift[0])
            + self.j_perp[1] * (c.w_delta[1] * (next.y[1] - prev.y[1]) + c.w_drift[1] * drift[1]);
        let ramp = self.c_star * (next.psi - prev.psi) * c.gamma_ramp;
        (z1 - c.decay * z0 - c.gamma * beta0 - paths - ramp) * c.inv_gamma
    }
}

/// The innovation q of a model is linear in the interval's end points, so
/// its formula (module docs of [`crate::discrete`]) is expanded once per
/// interval length into one coefficient per term of [`innovation_terms`]:
/// the step then takes a dot product instead of the nested form, ~55 fewer
/// instructions a sample for the three models. Rounding differs from the
/// nested form's: by at most 4·10⁻¹² in residuals that reach 7·10⁻⁴ over
/// the paper's torque scenario (no state decision changed).
impl ScalarModel {
    fn innovation_row(
        &self,
        c: &IntervalCoefficients,
        input: &[f64; 2],
    ) -> [f64; INNOVATION_TERMS] {
        let [r0, r1] = self.r_star;
        let [j0, j1] = self.j_perp;
        let g = c.gamma;
        let psi_ramp = self.c_star * c.gamma_ramp;
        // Γ q = z(h) − e^{αh} z(0) − Γ β(0) − Σ_j J⊥_j (W_Δ,j Δy_j + W_c,j c₁,j) − C* Γ₁ ΔΨ
        let row = [
            r0 - j0 * c.w_delta[0],
            r1 - j1 * c.w_delta[1],
            -c.decay * r0 - g * j0 + j0 * c.w_delta[0],
            -c.decay * r1 - g * j1 + j1 * c.w_delta[1],
            -g * self.g_star,
            -g * self.c_star + psi_ramp,
            -psi_ramp,
            -j0 * c.w_drift[0],
            -j1 * c.w_drift[1],
            // u ramping by λΔu over the interval: G* Γ₁ in the model's own
            // integral and G_j in each channel's forcing drift.
            -(self.g_star * c.gamma_ramp
                + j0 * c.w_drift[0] * input[0]
                + j1 * c.w_drift[1] * input[1]),
        ];
        row.map(|coefficient| coefficient * c.inv_gamma)
    }
}

/// Terms of the innovation's linear form, in this order: y(h) (2), y(0)
/// (2), u(0), Ψ(0), Ψ(h), the channels' drifts c₁ (2), and λΔu, the part
/// of the next sample's input change applied over the interval
/// ([`InputPath`]).
const INNOVATION_TERMS: usize = 10;

/// Index of λΔu in [`innovation_terms`].
const RAMP_TERM: usize = 9;

/// The terms of [`ScalarModel::innovation_row`] for one interval.
#[inline]
fn innovation_terms(
    prev: &Point,
    next: &Point,
    drift: &[f64; 2],
    ramp: f64,
) -> [f64; INNOVATION_TERMS] {
    [
        next.y[0], next.y[1], prev.y[0], prev.y[1], prev.u, prev.psi, next.psi, drift[0], drift[1],
        ramp,
    ]
}

/// Interval constants of one model for one sample interval h.
#[derive(Debug, Clone, Copy, PartialEq)]
struct IntervalCoefficients {
    decay: f64,
    gamma: f64,
    inv_gamma: f64,
    gamma_ramp: f64,
    /// [`channel_weights`] of both channels.
    w_delta: [f64; 2],
    w_drift: [f64; 2],
}

/// The interval constants of model `m` for an interval of `h` s; `f` is
/// the F of (1) whose diagonal sets the channels' inter-sample paths.
fn interval_coefficients(m: &ScalarModel, f: &[[f64; 2]; 2], h: f64) -> IntervalCoefficients {
    let x = m.alpha * h;
    let w0 = channel_weights(m.alpha, f[0][0], h);
    let w1 = channel_weights(m.alpha, f[1][1], h);
    IntervalCoefficients {
        decay: x.exp(),
        gamma: h * phi1(x),
        inv_gamma: 1.0 / (h * phi1(x)),
        gamma_ramp: h * phi2(x),
        w_delta: [w0.0, w1.0],
        w_drift: [w0.1, w1.1],
    }
}

/// What the bank keeps of the previous sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Point {
    t_ns: i64,
    y: [f64; 2],
    u: f64,
    psi: f64,
}

/// Index of the models: r₁ model (17), r₂ model (18), and the model of SO3.
const MODEL_R1: usize = 0;
const MODEL_R2: usize = 1;

/// A sliding mode observer's gain law.
#[derive(Debug, Clone, Copy, PartialEq)]
enum GainLaw {
    /// g|D*| = scale × max(|I|, I_min) (resistance) or scale (others); δ = g|D*|/bandwidth.
    Adaptive {
        scale: f64,
        per_ampere: bool,
        time_constant_s: f64,
    },
    /// Fixed g|D*| and δ.
    Fixed { gain: f64, delta: f64 },
}

/// A sliding mode observer's design: which model's innovation it takes and
/// its gain law. Its sliding variable (the error) is per bank.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SlidingObserver {
    model: usize,
    law: GainLaw,
}

impl SlidingObserver {
    /// The constants of
    /// [`implicit_injection_step`](crate::discrete::implicit_injection_step)
    /// for an interval of `h` s with feedback gain `k`, per unit of the gain
    /// law's multiplier (max(|I|, I_min) for the per-ampere law, else 1): G
    /// and δ are both proportional to it.
    fn interval(&self, h: f64, k: f64) -> SlidingInterval {
        let a = 1.0 + h * k;
        let (gain, delta) = self.gain_and_width(1.0);
        SlidingInterval {
            p_per_unit: a * delta + h * gain,
            disc_per_unit: 4.0 * a * delta,
            numerator_per_unit: 2.0 * delta,
            per_ampere: matches!(
                self.law,
                GainLaw::Adaptive {
                    per_ampere: true,
                    ..
                }
            ),
        }
    }

    /// G = g|D*| and δ of the gain law at `gain_current_a` = max(|I|,
    /// I_min), A (used by the per-ampere law only).
    fn gain_and_width(&self, gain_current_a: f64) -> (f64, f64) {
        match self.law {
            GainLaw::Adaptive {
                scale,
                per_ampere,
                time_constant_s,
            } => {
                let g = if per_ampere {
                    scale * gain_current_a
                } else {
                    scale
                };
                (g, g * time_constant_s)
            }
            GainLaw::Fixed { gain, delta } => (gain, delta),
        }
    }
}

/// [`implicit_injection_step`](crate::discrete::implicit_injection_step)
/// factored for one interval length and gain law: with a = 1 + hK,
/// c = e₀ − hq and G, δ = m·(G₁, δ₁) for the law's multiplier m,
/// p = m(aδ₁ + hG₁) − |c| and the discriminant is p² + m·4aδ₁·|c|.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct SlidingInterval {
    p_per_unit: f64,
    disc_per_unit: f64,
    numerator_per_unit: f64,
    per_ampere: bool,
}

impl SlidingInterval {
    /// One interval; returns v_eq − K e at the new error, which by the
    /// implicit equation equals q + (e₁ − e₀)/h exactly (no second division).
    /// `gain_current_a` is max(|I|, I_min), A, for the per-ampere law;
    /// `two_a` is 2(1 + hK).
    #[inline]
    fn step(
        &self,
        error: &mut f64,
        q: f64,
        h: f64,
        inv_h: f64,
        two_a: f64,
        gain_current_a: f64,
    ) -> f64 {
        let m = if self.per_ampere { gain_current_a } else { 1.0 };
        let e0 = *error;
        let c = e0 - h * q;
        let mag = c.abs();
        let p = m * self.p_per_unit - mag;
        let disc = (p * p + m * self.disc_per_unit * mag).sqrt();
        // The cancellation-free root of `implicit_injection_step`.
        let root = if p > 0.0 {
            m * self.numerator_per_unit * mag / (p + disc)
        } else {
            (disc - p) / two_a
        };
        // Beyond 4δ the observer is not sliding (an innovation the gain
        // cannot hold, such as another kind's fault far outside this one's
        // envelope): the error is held there, so that the output is the
        // innovation itself and it slides again as soon as the gain holds.
        let root = root.min(2.0 * m * self.numerator_per_unit);
        *error = root.copysign(c);
        q + (*error - e0) * inv_h
    }
}

/// Everything about a bank that follows from the thruster's model and the
/// configuration alone: the synthesised reduced models (17), (18) and SO3's,
/// the gain laws checked against Theorems 1–2, the syndrome and the initial
/// thresholds. Built once per model and shared (an [`Arc`]) by every bank of
/// that model, so that a new thruster costs no synthesis and each bank keeps
/// only its own state.
#[derive(Debug)]
pub struct BankDesign {
    params: ThrusterParams,
    config: BankConfig,
    models: [ScalarModel; 3],
    /// F and C of (1) for the inter-sample paths of the channels (u is held,
    /// so G adds no drift).
    f: [[f64; 2]; 2],
    /// G of (1): the input's entry in each channel.
    g_input: [f64; 2],
    input_path: InputPath,
    /// `F[j][i]` when channel j's drift carries the other channel i's change
    /// (only when i is the slower channel, module docs of `discrete`).
    cross_drift: [Option<f64>; 2],
    c_psi: [f64; 2],
    /// The model whose output is channel j, if any: the trend of its
    /// innovation is the trend of the channel's unexplained forcing.
    channel_model: [Option<usize>; 2],
    /// SO2 (torque), SO1 (resistance), SO3 (speed bias).
    sliding: [SlidingObserver; 3],
    /// From v_eq − Ke to the physical estimate: −J/D*₁ (torque),
    /// −Lm/D*₂ (resistance, before dividing by I), −1/(J*D_s) (speed bias).
    estimate_scale: [f64; 3],
    syndrome: SyndromeMatrix,
    evidence: EvidenceDesign,
    timing: IsolationTiming,
    hole_factor: f64,
    /// Which models are mechanical: not driven by u (G* = 0) but by the load.
    mechanical: [bool; 3],
    /// The shaft's time constant J/(kv + ∂M/∂ω) at the nominal point, ns.
    mechanical_time_ns: i64,
    max_gap_ns: i64,
    warmup_ns: i64,
    learner: LearnerDesign,
}

/// The observer bank of one thruster: a shared [`BankDesign`] and this
/// thruster's observer states.
#[derive(Debug, Clone)]
pub struct Bank {
    design: Arc<BankDesign>,
    /// Innovation q of every model on the last interval.
    innovation: [f64; 3],
    /// Its change over the last two intervals, for the minmod trend.
    innovation_change: [[f64; 2]; 3],
    /// Sliding variables (errors) of SO2, SO1, SO3.
    sliding_error: [f64; 3],
    residuals: [f64; RESIDUALS],
    evidence: Evidence,
    isolator: Isolator,
    /// The stream's typical interval, ns (holes are measured against it).
    typical_h_ns: i64,
    /// The residual flags after the last block.
    flags_before: [bool; RESIDUALS],
    /// λ of the input path: the fraction of the next sample's input change
    /// applied over an interval.
    input_ramp: f64,
    /// Least-squares sums of λ (forgetting): −Σ x q₀ and Σ x², x = a Δu.
    ramp_fit: [f64; 2],
    /// The same sums over the block in progress.
    ramp_block: [f64; 2],
    /// Mean square of the input's change per interval (1/256 memory), V².
    input_change_ms: f64,
    /// Until this sample time the mechanical models carry no evidence, ns.
    mechanical_quiet_until_ns: i64,
    prev: Option<Point>,
    cache_h_ns: i64,
    /// [`ScalarModel::innovation_row`] of the three models for the cached
    /// interval, term by term (lanes: the models), so that the
    /// three dot products are computed side by side.
    cache_innovation: [[f64; 3]; INNOVATION_TERMS],
    /// [`SlidingObserver::interval`] of SO2, SO1, SO3 for the cached interval.
    cache_sliding: [SlidingInterval; 3],
    /// 2(1 + hK) for the cached interval.
    cache_two_a: f64,
    cache_diag: (f64, f64),
    cache_inv_h: f64,
    warm_until_ns: i64,
    estimates: Estimates,
    /// The design of the datasheet model (the same as `design` until
    /// commissioned).
    datasheet: Arc<BankDesign>,
    /// The commissioning learner, then the drift learner.
    learner: Option<Box<Learner>>,
    /// The commissioned baseline.
    baseline: Option<Box<Baseline>>,
    /// Learning the baseline; no diagnosis yet.
    commissioning: bool,
    /// Commissioning started and the next sample reports it: the state
    /// it leaves.
    announce_from: Option<DiagnosisState>,
    /// Incremented when the baseline is learned or its drift moves.
    baseline_revision: u32,
    /// Closed blocks since the drift was last read.
    drift_blocks: u32,
    /// Until this sample time (3τ after an input step) no block is learned
    /// from, ns.
    learn_quiet_until_ns: i64,
    /// The next sample re-initialises the observers (a new design); the
    /// last sample is kept for the time checks.
    reinit_pending: bool,
}

/// The smaller of two slopes when they agree in sign, else 0: a trend is
/// only extrapolated where it is smooth, never across a step or noise.
#[inline]
fn minmod(a: f64, b: f64) -> f64 {
    if a * b <= 0.0 {
        0.0
    } else if a.abs() < b.abs() {
        a
    } else {
        b
    }
}

fn seconds_to_ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

impl BankDesign {
    /// Synthesises the reduced models (17), (18) and SO3's model from the
    /// thruster's matrices, checks the gains against the envelope and
    /// derives the thresholds.
    pub fn new(params: ThrusterParams, config: BankConfig) -> Result<Arc<Self>, BankError> {
        params.validate().map_err(BankError::Params)?;
        validate_config(&config)?;
        let system = params.linear_system();
        let design = |decoupled: &[FaultRef], sensor| {
            system
                .reduced_model(decoupled, sensor, RANK_TOLERANCE)
                .map_err(BankError::Design)
        };
        // One residual per actuator fault, insensitive to it (Section 5).
        let m17 = design(&[FaultRef::Actuator(0)], None)?;
        let m18 = design(&[FaultRef::Actuator(1)], None)?;
        // SO3 needs R* D_s = 0 (Section 3.2).
        let m_sensor = design(&[], Some(0))?;
        let syndrome = SyndromeMatrix::from_models(&[m17.clone(), m18.clone()]);
        if let Some(&(a, b)) = syndrome.indistinguishable().first() {
            return Err(BankError::Config(format!(
                "the residual bank cannot tell fault {a} from fault {b}: S = {:?}",
                syndrome.rows
            )));
        }
        let models = [
            ScalarModel::from_design(&m17),
            ScalarModel::from_design(&m18),
            ScalarModel::from_design(&m_sensor),
        ];
        let sensor_model = if m_sensor.r_star == m17.r_star {
            MODEL_R1
        } else {
            2
        };

        let env = config.envelope;
        let gains = config.observers;
        let i_max = env.current_limit_a(&params);
        // |D* d| bounds over the envelope: d₁ = −M̃/J, d₂ = −R̃I/Lm, d_s = ω̃.
        let d_torque = m18.d_star[0];
        let d_resistance = m17.d_star[1];
        let jd_s = m_sensor.j_star_d_s[0];
        let law = |which: &str,
                   cfg: &SlidingGain,
                   d_star: f64,
                   bound: f64,
                   bound_text: String,
                   per_ampere_scale: Option<f64>|
         -> Result<GainLaw, BankError> {
            match cfg.fixed {
                Some(FixedGain { g, delta }) => {
                    if g.partial_cmp(&bound) != Some(std::cmp::Ordering::Greater) {
                        return Err(BankError::Gain(format!(
                            "{which}: g = {g} cannot hold {bound_text}: Theorem {} needs g > {bound:.6}",
                            if which.starts_with("SO3") { 2 } else { 1 }
                        )));
                    }
                    Ok(GainLaw::Fixed {
                        gain: g * d_star.abs(),
                        delta,
                    })
                }
                None => Ok(match per_ampere_scale {
                    Some(per_a) => GainLaw::Adaptive {
                        scale: gains.gain_margin * d_star.abs() * per_a,
                        per_ampere: true,
                        time_constant_s: 1.0 / cfg.bandwidth_per_s,
                    },
                    None => GainLaw::Adaptive {
                        scale: gains.gain_margin * d_star.abs() * bound,
                        per_ampere: false,
                        time_constant_s: 1.0 / cfg.bandwidth_per_s,
                    },
                }),
            }
        };
        let torque_bound = env.max_torque_nm / params.j;
        let resistance_bound = env.max_resistance_ohm * i_max / params.lm;
        let sliding = [
            SlidingObserver {
                model: MODEL_R2,
                law: law(
                    "SO2 (torque, eq. 22)",
                    &gains.torque,
                    d_torque,
                    torque_bound,
                    format!(
                        "M~ = {} N·m: |d1| = M~/J = {torque_bound:.6}",
                        env.max_torque_nm
                    ),
                    None,
                )?,
            },
            SlidingObserver {
                model: MODEL_R1,
                law: law(
                    "SO1 (resistance, eq. 20)",
                    &gains.resistance,
                    d_resistance,
                    resistance_bound,
                    format!(
                        "R~ = {} Ω at I = {i_max:.1} A: |d2| = R~·I/Lm = {resistance_bound:.6}",
                        env.max_resistance_ohm
                    ),
                    Some(env.max_resistance_ohm / params.lm),
                )?,
            },
            SlidingObserver {
                model: sensor_model,
                law: law(
                    "SO3 (speed sensor, eq. 24)",
                    &gains.speed_bias,
                    jd_s,
                    env.max_speed_bias_rad_s,
                    format!("ω~ = {} rad/s", env.max_speed_bias_rad_s),
                    None,
                )?,
            },
        ];

        let reference = reference_drifts(&params, &config, &models);
        let det = config.detection;
        let timing = IsolationTiming {
            debounce_ns: seconds_to_ns(det.debounce_s),
            clear_after_ns: seconds_to_ns(det.clear_after_s),
            relabel_ns: seconds_to_ns(det.relabel_s),
        };
        let f = &system.f;
        let channel_model = [0, 1].map(|j| {
            models
                .iter()
                .position(|m| m.r_star[j] == 1.0 && m.r_star[1 - j] == 0.0)
        });
        let cross_drift = [0usize, 1].map(|j| {
            let i = 1 - j;
            (f[(i, i)].abs() < f[(j, j)].abs()).then_some(f[(j, i)])
        });
        let c = &system.nonlinear[0].c;
        let estimate_scale = [-params.j / d_torque, -params.lm / d_resistance, -1.0 / jd_s];
        let evidence = evidence_design(
            &params,
            &config,
            &models,
            [sliding[0].model, sliding[1].model, sliding[2].model],
            reference,
            estimate_scale,
        );
        Ok(Arc::new(Self {
            params,
            config,
            models,
            f: [[f[(0, 0)], f[(0, 1)]], [f[(1, 0)], f[(1, 1)]]],
            g_input: [system.g[(0, 0)], system.g[(1, 0)]],
            input_path: config.observers.input_path,
            cross_drift,
            c_psi: [c[0], c[1]],
            channel_model,
            sliding,
            estimate_scale,
            syndrome,
            evidence,
            timing,
            hole_factor: det.hole_factor,
            // Zero at the synthesis' rounding level is a structural zero.
            mechanical: models.map(|m| {
                let input = system.g[(0, 0)].abs() + system.g[(1, 0)].abs();
                m.g_star.abs() <= 1e-9 * input && m.c_star.abs() > 0.0
            }),
            mechanical_time_ns: mechanical_time_ns(&params, det.nominal_input_v),
            max_gap_ns: seconds_to_ns(det.max_gap_s),
            warmup_ns: seconds_to_ns(det.warmup_s),
            learner: LearnerDesign::new(&params, &config, m17.r_star[1], m18.r_star[0]),
        }))
    }

    /// The thruster parameters.
    pub fn params(&self) -> &ThrusterParams {
        &self.params
    }

    /// The configuration.
    pub fn config(&self) -> &BankConfig {
        &self.config
    }
}

impl Bank {
    /// Builds the bank with a design of its own ([`BankDesign::new`]).
    pub fn new(params: ThrusterParams, config: BankConfig) -> Result<Self, BankError> {
        Ok(Self::from_design(BankDesign::new(params, config)?))
    }

    /// A fresh bank on a shared design: no synthesis; with commissioning
    /// `auto` it first learns the thruster's baseline ([`crate::commissioning`]).
    pub fn from_design(design: Arc<BankDesign>) -> Self {
        let commissioning = design.config.commissioning.commission == CommissionMode::Auto;
        let mut evidence = Evidence::default();
        evidence.restart();
        Self {
            datasheet: design.clone(),
            learner: commissioning.then(|| Box::new(Learner::new(f64::INFINITY))),
            baseline: None,
            commissioning,
            announce_from: commissioning.then_some(DiagnosisState::Healthy),
            baseline_revision: 0,
            drift_blocks: 0,
            learn_quiet_until_ns: i64::MIN,
            reinit_pending: false,
            innovation: [0.0; 3],
            innovation_change: [[0.0; 2]; 3],
            sliding_error: [0.0; 3],
            residuals: [0.0; RESIDUALS],
            evidence,
            isolator: Isolator::new(&design.syndrome, design.timing),
            typical_h_ns: 0,
            flags_before: [false; RESIDUALS],
            input_ramp: match design.config.observers.input_path {
                InputPath::Linear => 1.0,
                InputPath::Held | InputPath::Auto => 0.0,
            },
            ramp_fit: [0.0; 2],
            ramp_block: [0.0; 2],
            input_change_ms: 0.0,
            mechanical_quiet_until_ns: i64::MIN,
            prev: None,
            cache_h_ns: 0,
            cache_innovation: [[0.0; 3]; INNOVATION_TERMS],
            cache_sliding: [SlidingInterval::default(); 3],
            cache_two_a: 0.0,
            cache_diag: (0.0, 0.0),
            cache_inv_h: 0.0,
            warm_until_ns: i64::MIN,
            estimates: Estimates::default(),
            design,
        }
    }

    /// A bank on a baseline learned before (a stored one): it diagnoses
    /// against the commissioned model at once and follows its drift.
    pub fn with_baseline(design: Arc<BankDesign>, baseline: Baseline) -> Result<Self, BankError> {
        let commissioned = BankDesign::new(baseline.commissioned, design.config)?;
        let mut bank = Self::from_design(design);
        bank.adopt(commissioned, baseline);
        Ok(bank)
    }

    /// Starts commissioning afresh on the datasheet model (an operator's
    /// request, or a changed model). The next sample reports the change.
    pub fn recommission(&mut self) {
        let datasheet = self.datasheet.clone();
        let revision = self.baseline_revision;
        let prev = self.prev;
        let before = self.state();
        *self = Self::from_design(datasheet);
        self.prev = prev;
        self.announce_from = Some(before);
        self.reinit_pending = true;
        self.commissioning = true;
        self.learner = Some(Box::new(Learner::new(f64::INFINITY)));
        self.baseline_revision = revision.wrapping_add(1);
    }

    /// Whether the bank is learning its baseline, and how far (0–1).
    pub fn commissioning_progress(&self) -> Option<f64> {
        if !self.commissioning {
            return None;
        }
        Some(self.learner.as_ref().map_or(0.0, |l| l.progress()))
    }

    /// The commissioned baseline, with the learned parameters' drift.
    pub fn baseline(&self) -> Option<&Baseline> {
        self.baseline.as_deref()
    }

    /// Changes when the baseline is learned, restarted or its drift moves.
    pub fn baseline_revision(&self) -> u32 {
        self.baseline_revision
    }

    /// The shared design (the commissioned model's once commissioned).
    pub fn design(&self) -> &Arc<BankDesign> {
        &self.design
    }

    /// The design of the datasheet model.
    pub fn datasheet_design(&self) -> &Arc<BankDesign> {
        &self.datasheet
    }

    /// Diagnoses against `design` (the commissioned model) from the next
    /// sample on, after a new noise warm-up.
    fn adopt(&mut self, design: Arc<BankDesign>, baseline: Baseline) {
        self.isolator = Isolator::new(&design.syndrome, design.timing);
        self.design = design;
        self.reinit_pending = true;
        self.cache_h_ns = 0;
        self.flags_before = [false; RESIDUALS];
        // The noise is measured afresh: the datasheet's mismatch moved the
        // innovations with the operating point.
        self.evidence = Evidence::default();
        self.evidence.restart();
        self.estimates = Estimates::default();
        // λ is learned afresh on the commissioned model.
        self.ramp_fit = [0.0; 2];
        self.ramp_block = [0.0; 2];
        let memory = self.design.config.commissioning.drift_memory_s;
        self.learner = Some(Box::new(Learner::new(memory)));
        self.baseline = Some(Box::new(baseline));
        self.commissioning = false;
        self.announce_from = None;
        self.baseline_revision = self.baseline_revision.wrapping_add(1);
    }

    /// Feeds the closed block to the learner: while commissioning, and on
    /// healthy quiet blocks after (the drift). Returns the end of
    /// commissioning when it concludes.
    fn learn(&mut self, t_ns: i64) -> Option<Transition> {
        let block = self.evidence.block_means(&self.design.evidence);
        if t_ns <= self.learn_quiet_until_ns {
            if let Some(learner) = self.learner.as_mut() {
                learner.break_sequence();
            }
            return None;
        }
        if self.commissioning {
            let learner = self.learner.as_mut()?;
            learner.add(&self.datasheet.learner, block);
            let baseline = learner.check(&self.datasheet.learner, t_ns)?;
            // A commissioned model the synthesis refuses leaves the datasheet's.
            let design = BankDesign::new(baseline.commissioned, self.datasheet.config)
                .unwrap_or_else(|_| self.datasheet.clone());
            self.adopt(design, baseline);
            return Some(Transition {
                from: DiagnosisState::Commissioning,
                to: DiagnosisState::Healthy,
                at_ns: t_ns,
                onset_ns: t_ns,
                residuals: self.residuals,
                pattern: [0; RESIDUALS],
            });
        }
        let quiet = !self.isolator.state().is_active()
            && !self.evidence.flags().iter().any(|&f| f)
            && self.evidence.surprise() < 4.0;
        let (Some(learner), Some(baseline)) = (self.learner.as_mut(), self.baseline.as_mut())
        else {
            return None;
        };
        if !quiet {
            learner.break_sequence();
            return None;
        }
        learner.add(&self.design.learner, block);
        self.drift_blocks += 1;
        if self.drift_blocks >= 1000 {
            self.drift_blocks = 0;
            let mut moved = false;
            for (p, drift) in baseline
                .parameters
                .iter_mut()
                .zip(learner.drift(&self.design.learner))
            {
                if let Some((value, se)) = drift {
                    moved |= (value - p.drift).abs() > se.max(1e-3 * p.datasheet.abs());
                    p.drift = value;
                    p.drift_std_error = se;
                }
            }
            if moved {
                self.baseline_revision = self.baseline_revision.wrapping_add(1);
            }
        }
        None
    }

    /// The thruster parameters.
    pub fn params(&self) -> &ThrusterParams {
        &self.design.params
    }

    /// The configuration.
    pub fn config(&self) -> &BankConfig {
        &self.design.config
    }

    /// The syndrome matrix of the residual bank.
    pub fn syndrome(&self) -> &SyndromeMatrix {
        &self.design.syndrome
    }

    /// Current diagnosis state.
    pub fn state(&self) -> DiagnosisState {
        if self.commissioning {
            DiagnosisState::Commissioning
        } else {
            self.isolator.state()
        }
    }

    /// Latest estimates.
    pub fn estimates(&self) -> Estimates {
        self.estimates
    }

    /// Time of the last accepted sample, ns.
    pub fn last_sample_ns(&self) -> Option<i64> {
        self.prev.map(|p| p.t_ns)
    }

    /// The steady residuals of the smallest detectable shifts (None while
    /// the noise is being measured), see [`Output::thresholds`].
    pub fn thresholds(&self) -> Option<[f64; RESIDUALS]> {
        self.evidence
            .established()
            .then(|| self.evidence.thresholds())
    }

    /// The smallest detectable faults at the measured noise (None while the
    /// noise is being measured).
    pub fn detectable(&self) -> Option<Detectable> {
        self.evidence.established().then(|| {
            let [torque_nm, resistance_ohm, speed_bias_rad_s] = self.evidence.detectable();
            Detectable {
                torque_nm,
                resistance_ohm,
                speed_bias_rad_s,
            }
        })
    }

    /// λ of the input path in use: the fraction of the next sample's input
    /// change applied over an interval ([`InputPath`]).
    pub fn input_ramp(&self) -> f64 {
        self.input_ramp
    }

    /// Each residual's test statistic relative to its threshold after the
    /// last block (≥ 1: the residual is flagged).
    pub fn test_levels(&self) -> [f64; RESIDUALS] {
        self.evidence.levels()
    }

    /// Forgets the previous sample: the next one re-initialises the
    /// observers (used by the service when a stream is known to have lost
    /// samples). The diagnosis state is kept.
    pub fn resynchronise(&mut self) {
        self.prev = None;
    }

    fn validate(&self, s: &Sample) -> Result<(), SampleError> {
        let lim = &self.design.config.limits;
        let fields = [
            ("input_v", s.input_v, lim.max_input_v),
            ("omega_rad_s", s.omega_rad_s, lim.max_speed_rad_s),
            ("current_a", s.current_a, lim.max_current_a),
            ("eta_m_s", s.eta_m_s, lim.max_vehicle_speed_m_s),
        ];
        // The common case in one branch: every field finite and in range
        // (NaN fails `<=`, and an infinite limit still needs `is_finite`).
        let fine = fields.iter().fold(true, |fine, &(_, value, limit)| {
            fine & (value.abs() <= limit) & value.is_finite()
        });
        if fine {
            return self.validate_time(s);
        }
        for (field, value, limit) in fields {
            if !value.is_finite() {
                return Err(SampleError::NonFinite { field });
            }
            if value.abs() > limit {
                return Err(SampleError::OutOfRange { field, value });
            }
        }
        self.validate_time(s)
    }

    #[inline]
    fn validate_time(&self, s: &Sample) -> Result<(), SampleError> {
        if let Some(prev) = self.prev {
            if s.t_ns == prev.t_ns {
                return Err(SampleError::DuplicateTime { t_ns: s.t_ns });
            }
            if s.t_ns < prev.t_ns {
                return Err(SampleError::TimeWentBackwards {
                    t_ns: s.t_ns,
                    last_ns: prev.t_ns,
                });
            }
        }
        Ok(())
    }

    fn coefficients(&mut self, h_ns: i64) -> f64 {
        let h = h_ns as f64 * 1e-9;
        if h_ns != self.cache_h_ns {
            let d = &*self.design;
            for (lane, m) in d.models.iter().enumerate() {
                let row = m.innovation_row(&interval_coefficients(m, &d.f, h), &d.g_input);
                for (term, coefficient) in self.cache_innovation.iter_mut().zip(row) {
                    term[lane] = coefficient;
                }
            }
            let k = d.config.observers.feedback_gain_per_s;
            for (cached, so) in self.cache_sliding.iter_mut().zip(&d.sliding) {
                *cached = so.interval(h, k);
            }
            self.cache_two_a = 2.0 * (1.0 + h * k);
            self.cache_diag = first_order_hold(d.config.observers.diagnostic_gain_per_s, h);
            self.cache_inv_h = 1.0 / h;
            self.cache_h_ns = h_ns;
        }
        h
    }

    fn reinitialise(&mut self, point: Point) {
        self.prev = Some(point);
        self.reinit_pending = false;
        self.residuals = [0.0; RESIDUALS];
        self.sliding_error = [0.0; 3];
        self.innovation = [0.0; 3];
        self.innovation_change = [[0.0; 2]; 3];
        self.warm_until_ns = point.t_ns.saturating_add(self.design.warmup_ns);
        self.evidence.restart();
        self.estimates = Estimates::default();
    }

    /// Processes one sample. A rejected sample leaves the bank untouched.
    pub fn step(&mut self, sample: &Sample) -> Result<Output, SampleError> {
        self.validate(sample)?;
        let point = Point {
            t_ns: sample.t_ns,
            y: [sample.omega_rad_s, sample.current_a],
            u: sample.input_v,
            psi: self
                .design
                .params
                .load_torque(sample.omega_rad_s, sample.eta_m_s),
        };
        let mut closed_block = false;
        let reinitialised = match self.prev {
            // Saturating: sample times an i64 apart (garbage clocks) are a
            // gap like any other, never an overflow.
            Some(prev)
                if !self.reinit_pending
                    && sample.t_ns.saturating_sub(prev.t_ns) <= self.design.max_gap_ns =>
            {
                let h_ns = sample.t_ns - prev.t_ns;
                let closed = self.interval(&prev, &point, h_ns, sample.eta_m_s);
                self.prev = Some(point);
                if self.state_is_finite() {
                    closed_block = closed;
                    if closed {
                        self.raise_trackers();
                        if self.design.input_path == InputPath::Auto {
                            self.close_input_ramp();
                        }
                    }
                    false
                } else {
                    // Last line of defence: an interval that produced a
                    // non-finite number (no input known to do so remains)
                    // restarts the observers here instead of poisoning them.
                    self.reinitialise(point);
                    true
                }
            }
            _ => {
                self.reinitialise(point);
                true
            }
        };
        let mut transition = None;
        if let Some(from) = self.announce_from.take() {
            transition = Some(Transition {
                from,
                to: DiagnosisState::Commissioning,
                at_ns: sample.t_ns,
                onset_ns: sample.t_ns,
                residuals: self.residuals,
                pattern: [0; RESIDUALS],
            });
        }
        if closed_block && self.learner.is_some() {
            transition = self.learn(sample.t_ns).or(transition);
        }
        let learning = !self.evidence.established();
        let frozen = learning || sample.t_ns < self.warm_until_ns || self.commissioning;
        let isolated = self.isolator.update(
            sample.t_ns,
            self.residuals,
            self.evidence.flags(),
            &self.evidence.sizes(),
            frozen,
        );
        let transition = transition.or(isolated);
        // After the update: a new state's first sample reports its sizes.
        let (size, error) =
            self.evidence
                .sizes_at(&self.design.evidence, sample.t_ns, self.state());
        self.estimates = Estimates {
            torque_nm: size[0],
            resistance_ohm: size[1],
            speed_bias_rad_s: size[2],
            torque_std_nm: error[0],
            resistance_std_ohm: error[1],
            speed_bias_std_rad_s: error[2],
        };
        Ok(Output {
            t_ns: sample.t_ns,
            residuals: self.residuals,
            thresholds: self.evidence.thresholds(),
            state: self.state(),
            estimates: self.estimates,
            transition,
            reinitialised,
            learning,
        })
    }

    /// A residual's flag that rose at the block just closed, outside a
    /// fault episode, starts a new one: the trackers of the sizes it is
    /// sensitive to restart, so that they average only the fault's data.
    fn raise_trackers(&mut self) {
        let flags = self.evidence.flags();
        let in_episode = self.isolator.state().is_active();
        for (i, (&now, was)) in flags.iter().zip(&mut self.flags_before).enumerate() {
            if now && !*was && !in_episode {
                self.evidence.residual_raised(&self.design.evidence, i);
            }
            *was = now;
        }
    }

    /// One interval's evidence on λ ([`InputPath::Auto`]): model (17)'s
    /// innovation is q(λ) = q(0) + a λ Δu, with a the ramp coefficient, and a
    /// healthy thruster has q(0) + a λ Δu = noise, so λ is the least-squares
    /// fit of −q(0) on x = a Δu. The sums of a block join the fit only if
    /// the block closed with no residual flagged (so the block in which a
    /// fault starts is left out); the fit forgets over about 10³ blocks and
    /// is used once its standard error s is below 0.05. A fit within 3s of
    /// 0 is taken as 0 (a held input, the common case, stays exactly held:
    /// noise in λ would otherwise show at every input step).
    #[inline]
    fn learn_input_ramp(&mut self, q: f64, x: f64) {
        let q0 = q - self.input_ramp * x;
        self.ramp_block[0] -= x * q0;
        self.ramp_block[1] += x * x;
    }

    /// Folds the closed block's λ sums into the fit if it was healthy.
    fn close_input_ramp(&mut self) {
        let block = std::mem::take(&mut self.ramp_block);
        // The datasheet's mismatch would be learned as an input path.
        if self.commissioning {
            return;
        }
        // The noise warm-up counts as healthy, as it does for the noise;
        // afterwards a block that surprises a residual (a fault starting
        // before its test flags) is left out.
        let healthy = !self.isolator.state().is_active()
            && !self.evidence.flags().iter().any(|&f| f)
            && self.evidence.surprise() < 4.0;
        if !healthy {
            return;
        }
        const FORGET: f64 = 1.0 - 1e-3;
        for (fit, b) in self.ramp_fit.iter_mut().zip(block) {
            *fit = FORGET * *fit + b;
        }
        let [sxy, sxx] = self.ramp_fit;
        let noise = self
            .evidence
            .per_sample_variance(MODEL_R1, self.typical_h_ns);
        if sxx > 0.0 && noise / sxx < 0.05 * 0.05 {
            let fit = sxy / sxx;
            let error = (noise / sxx).sqrt();
            self.input_ramp = if fit < 3.0 * error { 0.0 } else { fit.min(1.0) };
        }
    }

    /// Whether every observer state and output is a finite number.
    #[inline]
    fn state_is_finite(&self) -> bool {
        // One test: a NaN or an infinity anywhere makes the sum non-finite.
        let sum = self.residuals[0]
            + self.residuals[1]
            + self.sliding_error[0]
            + self.sliding_error[1]
            + self.sliding_error[2];
        sum.is_finite()
    }

    /// One interval: the observers, then the evidence. Returns whether an
    /// evidence block closed.
    #[inline]
    fn interval(&mut self, prev: &Point, next: &Point, h_ns: i64, eta: f64) -> bool {
        // An input step between samples of a stream that is not held
        // (λ > 0) happened at an unknown instant: its interval is a hole too.
        let du = next.u - prev.u;
        let step = du * du > 25.0 * self.input_change_ms + 1e-12;
        let jump = self.input_ramp > 0.0 && step;
        // After an input step the shaft's speed curves towards its new value
        // with τ = J/(kv + ∂M/∂ω); over intervals not short against τ the
        // load's linear interpolation misses that curvature, so the
        // mechanical model carries no evidence for 2τ.
        if step {
            // The learner's block model misses an input step's transients.
            self.learn_quiet_until_ns =
                next.t_ns.saturating_add(3 * self.design.mechanical_time_ns);
        }
        if step && h_ns * 20 > self.design.mechanical_time_ns {
            self.mechanical_quiet_until_ns =
                next.t_ns.saturating_add(2 * self.design.mechanical_time_ns);
        }
        let mechanical_counted = next.t_ns > self.mechanical_quiet_until_ns;
        self.input_change_ms += (du * du - self.input_change_ms) / 256.0;
        let hole = jump
            || self.typical_h_ns > 0
                && (h_ns as f64) > self.design.hole_factor * self.typical_h_ns as f64;
        if !hole {
            // The typical interval follows the stream slowly (1/16 per sample).
            self.typical_h_ns = if self.typical_h_ns == 0 {
                h_ns
            } else {
                self.typical_h_ns + ((h_ns - self.typical_h_ns) >> 4)
            };
        }
        let (q, injected) = self.advance(prev, next, h_ns, hole);
        if hole {
            return false;
        }
        self.evidence.in_episode = self.isolator.state().is_active();
        self.evidence.commissioning = self.commissioning;
        self.evidence.isolated = self.isolator.base_kind();
        let d = &*self.design;
        let current = next.y[1];
        let [torque, resistance, speed] = d.estimate_scale;
        let size = [
            torque * injected[0],
            if current.abs() >= d.config.observers.min_current_a {
                resistance * injected[1] / current
            } else {
                f64::NAN
            },
            speed * injected[2],
        ];
        let counted = d.mechanical.map(|m| !m || mechanical_counted);
        self.evidence.add(
            &d.evidence,
            next.t_ns,
            h_ns,
            &q,
            &size,
            next.y,
            eta,
            self.typical_h_ns,
            counted,
        )
    }

    /// One interval of every observer; returns the models' innovations and
    /// the sliding mode observers' v_eq − Ke. A hole's interval (samples
    /// missing) is given the last block's mean innovations instead of its
    /// own, which the unknown inputs in between would falsify.
    #[inline]
    fn advance(
        &mut self,
        prev: &Point,
        next: &Point,
        h_ns: i64,
        hole: bool,
    ) -> ([f64; MODELS], [f64; 3]) {
        let h = self.coefficients(h_ns);
        let inv_h = self.cache_inv_h;
        let d = &*self.design;
        // Each channel's known forcing drift: slower channels' changes
        // through F, and its own SO's identified trend (module docs of
        // `discrete`).
        let mut drift = [0.0; 2];
        for (j, dj) in drift.iter_mut().enumerate() {
            if let Some(f_ji) = d.cross_drift[j] {
                let i = 1 - j;
                *dj = f_ji * (next.y[i] - prev.y[i]);
            }
            *dj += d.c_psi[j] * (next.psi - prev.psi);
            if let Some(m) = d.channel_model[j] {
                let [last, before] = self.innovation_change[m];
                *dj += minmod(last, before);
            }
        }
        let du = next.u - prev.u;
        let terms = innovation_terms(prev, next, &drift, self.input_ramp * du);
        let mut lanes = [0.0; 3];
        for (coefficients, x) in self.cache_innovation.iter().zip(terms) {
            for (lane, c) in lanes.iter_mut().zip(coefficients) {
                *lane += c * x;
            }
        }
        let mut q = [
            lanes[MODEL_R1],
            lanes[MODEL_R2],
            if d.sliding[2].model == 2 {
                lanes[2]
            } else {
                0.0
            },
        ];
        if hole {
            q = self.evidence.last_innovation;
            self.innovation_change = [[0.0; 2]; 3];
        }
        let learn_ramp = !hole && d.input_path == InputPath::Auto;
        // Diagnostic observers (19): r' = −K_D r + q, exact for held q.
        let (decay, gain) = self.cache_diag;
        for (r, &qi) in self.residuals.iter_mut().zip(&q) {
            *r = decay * *r + gain * qi;
        }
        let min_i = d.config.observers.min_current_a;
        let current = next.y[1];
        // SO1's gain follows |I|, floored (module docs of the gain law).
        let gain_current = current.abs().max(min_i);
        let mut injected = [0.0; 3];
        for (((out, so), interval), error) in injected
            .iter_mut()
            .zip(&d.sliding)
            .zip(&self.cache_sliding)
            .zip(&mut self.sliding_error)
        {
            *out = interval.step(error, q[so.model], h, inv_h, self.cache_two_a, gain_current);
        }
        if !hole {
            for ((last, change), &value) in self
                .innovation
                .iter_mut()
                .zip(&mut self.innovation_change)
                .zip(&q)
            {
                *change = [value - *last, change[0]];
                *last = value;
            }
        }
        if learn_ramp {
            let ramp_coefficient = self.cache_innovation[RAMP_TERM][MODEL_R1];
            self.learn_input_ramp(q[MODEL_R1], ramp_coefficient * du);
        }
        (q, injected)
    }
}

/// Half the innovation of the smallest fault each residual must see, at
/// the nominal operating point (steady state at the nominal input): the
/// reference drift of each residual's CUSUM ([`crate::sequential`]).
fn reference_drifts(
    params: &ThrusterParams,
    config: &BankConfig,
    models: &[ScalarModel; 3],
) -> [f64; RESIDUALS] {
    let det = &config.detection;
    let (omega0, current0) = params.steady_state(det.nominal_input_v, 0.0);
    let mut out = [f64::INFINITY; RESIDUALS];
    for (i, m) in models.iter().take(RESIDUALS).enumerate() {
        // q of each fault at its minimum size: actuator faults enter as R*D d.
        let d1 = -det.min_torque_nm / params.j;
        let d2 = -det.min_resistance_ohm * current0 / params.lm;
        let torque = m.r_star[0] * d1;
        let resistance = m.r_star[1] * d2;
        // A sensor error ω̃ shifts y₁: q = −J*D_s ω̃ − C*(Ψ(ω+ω̃) − Ψ(ω)).
        let w = det.min_speed_bias_rad_s;
        let j_ds = m.alpha * m.r_star[0] + m.j_perp[0];
        let sensor = -j_ds * w
            - m.c_star * (params.load_torque(omega0 + w, 0.0) - params.load_torque(omega0, 0.0));
        for q in [torque, resistance, sensor] {
            if q.abs() > 1e-12 {
                out[i] = out[i].min(0.5 * q.abs());
            }
        }
    }
    out
}

/// The shaft's time constant J/(kv + ∂M/∂ω) at the nominal operating
/// point, ns (capped at 1 s).
fn mechanical_time_ns(params: &ThrusterParams, input_v: f64) -> i64 {
    let (omega, _) = params.steady_state(input_v, 0.0);
    let step = 1e-3 * (1.0 + omega.abs());
    let slope = (params.load_torque(omega + step, 0.0) - params.load_torque(omega - step, 0.0))
        / (2.0 * step);
    let tau = params.j / (params.kv + slope).max(1e-12);
    seconds_to_ns(tau.min(1.0))
}

/// The evidence's constants: the models' sensor signatures, the reference
/// drifts, and the trackers' tuning from `identification` and the smallest
/// faults (module docs of [`crate::tracking`]).
fn evidence_design(
    params: &ThrusterParams,
    config: &BankConfig,
    models: &[ScalarModel; 3],
    kind_model: [usize; 3],
    reference: [f64; RESIDUALS],
    estimate_scale: [f64; 3],
) -> EvidenceDesign {
    let det = &config.detection;
    let id = &config.identification;
    let min_size = [
        det.min_torque_nm,
        det.min_resistance_ohm,
        det.min_speed_bias_rad_s,
    ];
    let gains = &config.observers;
    let bandwidth = [
        gains.torque.bandwidth_per_s,
        gains.resistance.bandwidth_per_s,
        gains.speed_bias.bandwidth_per_s,
    ];
    let tuning = [0, 1, 2].map(|k| {
        let min = min_size[k];
        TrackerTuning {
            level_rate: min * min / id.level_drift_time_s,
            acceleration_rate: min * min * id.agility_per_s.powi(3),
            to_trend_per_s: 1.0 / id.steady_time_s,
            to_level_per_s: 1.0 / id.moving_time_s,
            restart_sigma: id.restart_sigma,
            lag_s: 1.0 / bandwidth[k],
        }
    });
    EvidenceDesign {
        params: *params,
        block_ns: seconds_to_ns(det.block_s),
        residual_model: [MODEL_R1, MODEL_R2],
        kind_model,
        signatures: models.map(|m| ModelSignature {
            // An entry at rounding level of the synthesis is a structural zero.
            r_star: m.r_star.map(|x| if x.abs() < 1e-9 { 0.0 } else { x }),
            j_ds: m.alpha * m.r_star[0] + m.j_perp[0],
            c_star: m.c_star,
        }),
        reference,
        min_size,
        estimate_scale,
        tuning,
        false_alarms_per_hour: det.false_alarms_per_hour,
        diagnostic_gain_per_s: config.observers.diagnostic_gain_per_s,
        warmup_ns: seconds_to_ns(det.noise_warmup_s),
        memory_s: det.noise_memory_s,
        detectable_within_s: det.detectable_within_s,
    }
}

fn validate_config(c: &BankConfig) -> Result<(), BankError> {
    let positive = [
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
    ];
    for (name, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return Err(BankError::Config(format!(
                "{name} = {v} must be finite and > 0"
            )));
        }
    }
    let non_negative = [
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
    ];
    for (name, v) in non_negative {
        if !(v.is_finite() && v >= 0.0) {
            return Err(BankError::Config(format!(
                "{name} = {v} must be finite and >= 0"
            )));
        }
    }
    if let Some(i) = c.envelope.max_current_a
        && !(i.is_finite() && i > 0.0)
    {
        return Err(BankError::Config(format!(
            "envelope.max_current_a = {i} must be > 0"
        )));
    }
    for (name, g) in [
        ("torque", c.observers.torque.fixed),
        ("resistance", c.observers.resistance.fixed),
        ("speed_bias", c.observers.speed_bias.fixed),
    ] {
        if let Some(FixedGain { g, delta }) = g
            && !(g.is_finite() && delta.is_finite() && delta > 0.0)
        {
            return Err(BankError::Config(format!(
                "observers.{name}.fixed: g = {g} and delta = {delta} must be finite, delta > 0"
            )));
        }
    }
    let k = &c.commissioning;
    for (name, v) in [
        ("commissioning.resolution", k.resolution),
        ("commissioning.precision", k.precision),
        ("commissioning.datasheet_tolerance", k.datasheet_tolerance),
        ("commissioning.drift_memory_s", k.drift_memory_s),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(BankError::Config(format!(
                "{name} = {v} must be finite and > 0"
            )));
        }
    }
    if !(k.max_window_s >= k.min_window_s && k.max_window_s.is_finite()) {
        return Err(BankError::Config(format!(
            "commissioning.max_window_s = {} must be finite and >= min_window_s = {}",
            k.max_window_s, k.min_window_s
        )));
    }
    if c.detection.hole_factor <= 1.0 {
        return Err(BankError::Config(format!(
            "detection.hole_factor = {} must be > 1",
            c.detection.hole_factor
        )));
    }
    Ok(())
}

#[cfg(test)]
mod factored_tests {
    use super::*;
    use crate::discrete::implicit_injection_step;

    /// The sliding mode step factored per interval gives the implicit step
    /// of `discrete` for every gain law of the paper's design, over errors,
    /// innovations and currents from sliding (|c| ≪ δ) to reaching (|c| ≫ δ)
    /// and interval lengths from 0.1 to 20 ms, the error held within 4δ
    /// (out of sliding).
    #[test]
    fn factored_sliding_step_matches_the_implicit_step() {
        let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
        let k = design.config.observers.feedback_gain_per_s;
        let mut compared = 0;
        let mut held = 0;
        for so in &design.sliding {
            for h in [1e-4, 1e-3, 1e-2, 2e-2] {
                let interval = so.interval(h, k);
                for gain_current in [0.5, 20.0, 193.0, 1500.0] {
                    let (gain, delta) = so.gain_and_width(gain_current);
                    for e0 in [-3.0, -1e-3, 0.0, 2e-7, 0.4, 50.0] {
                        for q in [-1e4, -2.5, 0.0, 1e-5, 7.0, 3e3] {
                            let implicit = implicit_injection_step(e0, q, h, gain, delta, k);
                            let reference = implicit.abs().min(4.0 * delta).copysign(implicit);
                            held += usize::from(reference != implicit);
                            let mut error = e0;
                            let out = interval.step(
                                &mut error,
                                q,
                                h,
                                1.0 / h,
                                2.0 * (1.0 + h * k),
                                gain_current,
                            );
                            let tolerance =
                                1e-12 * (e0.abs() + h * q.abs()).max(1e-300) + 1e-15 * delta;
                            assert!(
                                (error - reference).abs() <= tolerance,
                                "h {h} I {gain_current} e0 {e0} q {q}: {error} against {reference}"
                            );
                            assert!(
                                (out - (q + (error - e0) / h)).abs()
                                    <= 1e-9 * (1.0 + q.abs() + (error - e0).abs() / h)
                            );
                            compared += 1;
                        }
                    }
                }
            }
        }
        assert_eq!(compared, 3 * 4 * 4 * 6 * 6);
        assert!(held > 0 && held < compared / 2, "{held}");
    }

    /// The expanded form the step uses gives the nested form's innovation
    /// (module docs of `discrete`) for every model, interval length and
    /// kind of interval: steady, a voltage step, a ramp with drifts, and
    /// the paper's operating point at ten times its speed. The bound is
    /// relative to the size of the terms that cancel in q, which is where
    /// the two forms round differently.
    #[test]
    fn expanded_innovation_matches_the_nested_form() {
        let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
        let params = ThrusterParams::PAPER;
        let (omega, current) = params.steady_state(5.0, 0.0);
        let point = |t_ns: i64, y0: f64, y1: f64, u: f64, eta: f64| Point {
            t_ns,
            y: [y0, y1],
            u,
            psi: params.load_torque(y0, eta),
        };
        let cases = [
            (
                point(0, omega, current, 5.0, 0.0),
                [0.0, 0.0],
                (1.0, 1.0, 5.0, 0.0),
            ),
            (
                point(0, omega, current, 5.0, 0.0),
                [0.0, 0.0],
                (1.0, 1.4, 7.5, 0.0),
            ),
            (
                point(0, omega, current, 5.0, 0.3),
                [0.7, -40.0],
                (1.02, 0.95, 5.0, 0.35),
            ),
            (
                point(0, 10.0 * omega, 3.0 * current, 24.0, -1.0),
                [-3.0, 900.0],
                (0.99, 1.1, 24.0, -1.1),
            ),
        ];
        let mut compared = 0;
        for h_ns in [100_000_i64, 1_000_000, 10_000_000, 20_000_000] {
            let h = h_ns as f64 * 1e-9;
            for (prev, drift, (ky0, ky1, u1, eta1)) in cases {
                let next = point(h_ns, prev.y[0] * ky0, prev.y[1] * ky1, u1, eta1);
                let terms = innovation_terms(&prev, &next, &drift, 0.0);
                for m in &design.models {
                    let c = interval_coefficients(m, &design.f, h);
                    let nested = m.innovation(&c, &prev, &next, &drift);
                    let row = m.innovation_row(&c, &design.g_input);
                    let expanded: f64 = row.iter().zip(terms).map(|(a, x)| a * x).sum();
                    let size: f64 = row.iter().zip(terms).map(|(a, x)| (a * x).abs()).sum();
                    assert!(
                        (expanded - nested).abs() <= 1e-13 * size,
                        "h {h_ns} ns: expanded {expanded} nested {nested} (terms of size {size})"
                    );
                    compared += 1;
                }
            }
        }
        assert_eq!(compared, 4 * 4 * 3);
    }
}
