//! The observer bank of one thruster: two diagnostic observers for
//! isolation, three sliding mode observers for identification, one
//! `step` per sample.

use crate::commissioning::{Baseline, Learner};
use crate::config::{BankConfig, CommissionMode, InputPath};
use crate::design::SyndromeMatrix;
use crate::evidence::Evidence;
use crate::isolation::{DiagnosisState, Isolator, RESIDUALS};
use crate::model::ThrusterParams;
use std::sync::Arc;

mod commission;
mod kernel;
mod sliding;
mod step;
mod synthesis;
#[cfg(test)]
mod tests;
mod transient;
mod types;

pub use synthesis::BankDesign;
pub use types::*;

use kernel::*;
use sliding::*;

/// The standard error a stored baseline's λ is taken to have (it is not
/// stored): about what commissioning's fit reaches when it determines λ
/// (2·10⁻³ to 10⁻²), a prior the bank's fit forgets over its memory.
const RESTORED_RAMP_ERROR: f32 = 0.01;

/// The observer bank of one thruster: a shared [`BankDesign`] and this
/// thruster's observer states.
#[derive(Debug, Clone)]
pub struct Bank {
    design: Arc<BankDesign>,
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
    /// The standard error of a λ that commissioning learned (or a stored
    /// baseline's, [`RESTORED_RAMP_ERROR`]), until the bank's own fit takes
    /// it in as a prior at its first block with an established noise (∞:
    /// none waiting). f32: it fits the bank's padding.
    input_ramp_error: f32,
    /// Least-squares sums of λ (forgetting): −Σ x q₀ and Σ x², x = a Δu.
    ramp_fit: [f64; 2],
    /// The same sums over the block in progress.
    ramp_block: [f64; 2],
    /// Mean square of the input's change per interval (1/256 memory), V².
    input_change_ms: f64,
    /// Until this sample time the mechanical models carry no evidence, ns.
    mechanical_quiet_until_ns: i64,
    /// A bound on the current's departure from its path that the input
    /// steps left at the interval's start: ku/Rm |Δu| per step, decaying as
    /// the slowest current within `detection.inductance_tolerance`, A.
    step_transient_a: f64,
    /// The steady current's change (ku Δu − kw Δω)/Rm over the last
    /// interval, A: what drives the next interval's current.
    steady_current_change_a: f64,
    /// The largest [`Self::step_transient_a`] times the cached transient
    /// allowance that still counts as evidence for r₁'s model, A (∞: none).
    transient_limit_a: f64,
    /// For the cached interval: the bound's decay and the allowance on it
    /// (`transient::step_transient_allowance`).
    cache_transient: (f64, f64),
    /// Least-squares sums of r₁'s inductance fit (forgetting) over quiet
    /// blocks: Σ x q and Σ x².
    inductance_sums: [f64; 2],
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
    /// The evidence revision and state `estimates` were computed for.
    estimates_at: Option<(u64, DiagnosisState)>,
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
    drift_blocks: u16,
    /// Until this sample time (3τ after an input step) no block is learned
    /// from, ns.
    learn_quiet_until_ns: i64,
    /// The next sample re-initialises the observers (a new design); the
    /// last sample is kept for the time checks.
    reinit_pending: bool,
}

impl Bank {
    /// Builds the bank with a design of its own ([`BankDesign::new`]).
    pub fn new(params: ThrusterParams, config: BankConfig) -> Result<Self, BankError> {
        Ok(Self::from_design(BankDesign::new(params, config)?))
    }

    /// A fresh bank on a shared design: no synthesis; with commissioning
    /// `auto` it first learns the thruster's baseline (`commissioning.rs`).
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
            input_ramp_error: f32::INFINITY,
            ramp_fit: [0.0; 2],
            ramp_block: [0.0; 2],
            input_change_ms: 0.0,
            mechanical_quiet_until_ns: i64::MIN,
            step_transient_a: 0.0,
            steady_current_change_a: 0.0,
            transient_limit_a: f64::INFINITY,
            inductance_sums: [0.0; 2],
            prev: None,
            cache_h_ns: 0,
            cache_innovation: [[0.0; 3]; INNOVATION_TERMS],
            cache_sliding: [SlidingInterval::default(); 3],
            cache_two_a: 0.0,
            cache_diag: (0.0, 0.0),
            cache_inv_h: 0.0,
            cache_transient: (0.0, 0.0),
            warm_until_ns: i64::MIN,
            estimates: Estimates::default(),
            estimates_at: None,
            design,
        }
    }

    /// A bank on a baseline learned before (a stored one): it diagnoses
    /// against the commissioned model at once and follows its drift.
    pub fn with_baseline(design: Arc<BankDesign>, baseline: Baseline) -> Result<Self, BankError> {
        let commissioned = BankDesign::with_config(baseline.commissioned, design.config.clone())?;
        let mut bank = Self::from_design(design);
        let input_ramp_error = if baseline.input_ramp > 0.0 {
            RESTORED_RAMP_ERROR
        } else {
            f32::INFINITY
        };
        bank.adopt(commissioned, baseline, input_ramp_error);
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
}

impl Bank {
    /// The thruster parameters.
    pub fn params(&self) -> &ThrusterParams {
        self.design.params()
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
            let [torque_nm, resistance_ohm, speed_bias_rad_s] =
                self.evidence.detectable(&self.design.evidence);
            Detectable {
                torque_nm,
                resistance_ohm,
                speed_bias_rad_s,
            }
        })
    }

    /// The stream's typical sample interval, s (None before its second
    /// sample).
    pub fn sample_interval_s(&self) -> Option<f64> {
        (self.typical_h_ns > 0).then_some(self.typical_h_ns as f64 * 1e-9)
    }

    /// The shaft's time constant J/(kv + ∂M/∂ω + km kw/Rm) at the nominal
    /// operating point of the model in use, s. Diagnosis is tested for
    /// sample intervals up to about this (`docs/accuracy.md`): beyond it
    /// the speed's path between samples is no longer a small bend.
    pub fn shaft_time_constant_s(&self) -> f64 {
        let rate = self.design.shaft_rate_per_s;
        if rate > 0.0 {
            1.0 / rate
        } else {
            f64::INFINITY
        }
    }

    /// Whether the stream's typical interval is longer than the shaft's
    /// time constant ([`Self::shaft_time_constant_s`]): past the range the
    /// diagnosis is tested for, where a healthy thruster may raise the odd
    /// false alarm. False before the second sample.
    pub fn interval_past_time_constant(&self) -> bool {
        self.sample_interval_s()
            .is_some_and(|h| h > self.shaft_time_constant_s())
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

    /// Each flagged residual's progress towards its release after the last
    /// block: 0 when just flagged (or not flagged), its flag drops at 1
    /// (the mirror CUSUM of `sequential.rs`).
    pub fn release_levels(&self) -> [f64; RESIDUALS] {
        self.evidence.release_levels()
    }

    /// Forgets the previous sample: the next one re-initialises the
    /// observers (used by the service when a stream is known to have lost
    /// samples). The diagnosis state is kept.
    pub fn resynchronise(&mut self) {
        self.prev = None;
    }
}
