//! Reproduction of Section 5 of the paper: the simulated thruster with one
//! fault at a time, diagnosed by the core's [`Bank`], scored against the
//! injected truth.

use fleetdiag_fdi::{
    Bank, BankConfig, BankError, DiagnosisState, FaultKind, SampleError, ThrusterParams,
};

use crate::scenario::{FaultSpec, ThrusterRun, paper_fault};
use crate::score::ErrorStats;

/// Why a paper run did not finish.
#[derive(Debug, thiserror::Error)]
pub enum PaperError {
    /// The bank could not be built.
    #[error("building the bank")]
    Bank(#[from] BankError),
    /// The bank refused a simulated sample (a simulator bug).
    #[error("a simulated sample was rejected")]
    Rejected(#[from] SampleError),
}

/// Settling time after each onset or end before errors are scored, s.
pub const SETTLING_S: f64 = 0.5;

/// Every sample of a run: truth, estimate of the scored fault, residuals, state.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// Time since the start, s.
    pub t_s: Vec<f64>,
    /// Injected value of the scored fault.
    pub truth: Vec<f64>,
    /// Its SO's estimate.
    pub estimate: Vec<f64>,
    /// r₁, r₂.
    pub residuals: Vec<[f64; 2]>,
    /// Diagnosis state.
    pub states: Vec<DiagnosisState>,
}

/// The score of one single-fault run.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultScore {
    /// The injected fault.
    pub kind: FaultKind,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Every fault kind the bank isolated during the run, in order.
    pub isolated_as: Vec<FaultKind>,
    /// Transitions into a fault state (detected, isolated, multiple,
    /// unisolable) before the onset: false alarms. Commissioning's start
    /// and end are not counted.
    pub early_events: usize,
    /// Delay from onset to the first detection, s.
    pub detection_delay_s: Option<f64>,
    /// Delay from onset to the first isolation, s.
    pub isolation_delay_s: Option<f64>,
    /// Largest |estimate − truth| after settling, % of the amplitude.
    pub max_error_pct: f64,
    /// RMS of the same, %.
    pub rms_error_pct: f64,
    /// Whether the fault was cleared after its end (true if it has no end).
    pub cleared_after_end: bool,
}

impl FaultScore {
    /// Isolated, and only as its own kind.
    pub fn correctly_isolated(&self) -> bool {
        !self.isolated_as.is_empty() && self.isolated_as.iter().all(|&k| k == self.kind)
    }
}

/// Runs one scenario through a fresh bank and scores the fault `scored`.
pub fn score_run(
    run: &ThrusterRun,
    scored: &FaultSpec,
    config: BankConfig,
) -> Result<(FaultScore, Trace), PaperError> {
    score_run_on(run.params, run, scored, config)
}

/// [`score_run`] with a bank on `model`, which may differ from the plant
/// the run simulates (`run.params`): a datasheet off its thruster.
pub fn score_run_on(
    model: ThrusterParams,
    run: &ThrusterRun,
    scored: &FaultSpec,
    config: BankConfig,
) -> Result<(FaultScore, Trace), PaperError> {
    let mut bank = Bank::new(model, config)?;
    let mut trace = Trace::default();
    let mut timeline = Timeline::default();
    let mut errors = ErrorStats::default();
    let end = scored.end_s;
    let scored_window = |t: f64| {
        let after_onset = t >= scored.start_s + SETTLING_S && end.is_none_or(|e| t < e);
        let after_end = end.is_some_and(|e| t >= e + SETTLING_S);
        after_onset || after_end
    };
    let mut failure = None;
    run.simulate(|rec| {
        let out = match bank.step(&rec.sample) {
            Ok(o) => o,
            Err(e) => {
                failure.get_or_insert(e);
                return;
            }
        };
        let truth = match scored.kind {
            FaultKind::Torque => rec.truth.torque_nm,
            FaultKind::Resistance => rec.truth.resistance_ohm,
            FaultKind::SpeedSensor => rec.truth.speed_bias_rad_s,
        };
        let est = out.estimates.of(scored.kind).0;
        if let Some(tr) = out.transition {
            timeline.record(tr.to, rec.t_s, scored.start_s);
        }
        if scored_window(rec.t_s) {
            errors.add(est, truth, scored.amplitude());
        }
        trace.t_s.push(rec.t_s);
        trace.truth.push(truth);
        trace.estimate.push(est);
        trace.residuals.push(out.residuals);
        trace.states.push(out.state);
    });
    if let Some(e) = failure {
        return Err(e.into());
    }
    let cleared_after_end = match end {
        None => true,
        Some(e) => {
            timeline.cleared_at.is_some_and(|c| c >= e)
                && !trace.states.last().is_some_and(|s| s.is_active())
        }
    };
    Ok((
        FaultScore {
            kind: scored.kind,
            rate_hz: run.rate_hz,
            isolated_as: timeline.isolated_as,
            early_events: timeline.early_events,
            detection_delay_s: timeline.detection_delay_s,
            isolation_delay_s: timeline.isolation_delay_s,
            max_error_pct: errors.max_pct().unwrap_or(0.0),
            rms_error_pct: errors.rms_pct().unwrap_or(0.0),
            cleared_after_end,
        },
        trace,
    ))
}

/// What a run's transitions say about its fault.
#[derive(Default)]
struct Timeline {
    /// Every kind it was isolated as, in order.
    isolated_as: Vec<FaultKind>,
    /// Alarms before the fault began.
    early_events: usize,
    /// From the fault's start to its first detection and isolation, s.
    detection_delay_s: Option<f64>,
    isolation_delay_s: Option<f64>,
    /// The last clear, s.
    cleared_at: Option<f64>,
}

impl Timeline {
    /// A transition to `to` at `t_s` of a fault that starts at `start_s`.
    fn record(&mut self, to: DiagnosisState, t_s: f64, start_s: f64) {
        // An alarm before the fault; commissioning's start and end are not.
        if t_s < start_s && to.is_active() {
            self.early_events += 1;
        }
        match to {
            DiagnosisState::Detected if t_s >= start_s => {
                self.detection_delay_s.get_or_insert(t_s - start_s);
            }
            DiagnosisState::Isolated(k) => {
                self.isolated_as.push(k);
                self.isolation_delay_s.get_or_insert(t_s - start_s);
            }
            DiagnosisState::Cleared => self.cleared_at = Some(t_s),
            _ => {}
        }
    }
}

/// Section 5: each fault alone at 100 Hz, 1 kHz and 10 kHz (and
/// `extra_rate_hz`, if it is none of them), in that order.
pub fn reproduce_section_5(extra_rate_hz: f64) -> Result<Vec<(FaultScore, Trace)>, PaperError> {
    let mut rates = vec![100.0, 1000.0, 10_000.0];
    if !rates.contains(&extra_rate_hz) {
        rates.push(extra_rate_hz);
    }
    let mut out = Vec::new();
    for rate in rates {
        for kind in FaultKind::ALL {
            out.push(reproduce(kind, rate)?);
        }
    }
    Ok(out)
}

/// The paper's scenario for one fault at one rate, with the default bank.
pub fn reproduce(kind: FaultKind, rate_hz: f64) -> Result<(FaultScore, Trace), PaperError> {
    let fault = paper_fault(kind);
    let run = ThrusterRun::paper(vec![fault], rate_hz);
    score_run(&run, &fault, BankConfig::default().datasheet())
}
