//! The bank's side of commissioning: learning its baseline from the
//! innovations, and adopting it.

use crate::commissioning::{Baseline, Learner};
use crate::config::InputPath;
use crate::isolation::{DiagnosisState, Isolator, RESIDUALS, Transition};
use std::sync::Arc;

use super::Bank;
use super::synthesis::*;
use super::types::*;

impl Bank {
    /// Diagnoses against `design` (the commissioned model) from the next
    /// sample on; the noise is measured afresh while the last estimate
    /// stands in ([`crate::evidence::Evidence::renewed`]). The baseline's
    /// λ, of standard error `input_ramp_error` (∞: not determined), starts
    /// the bank's own fit of it.
    pub(super) fn adopt(
        &mut self,
        design: Arc<BankDesign>,
        baseline: Baseline,
        input_ramp_error: f32,
    ) {
        // The noise is measured afresh: the datasheet's mismatch moved the
        // innovations with the operating point. What stands in is read on
        // the design it was measured on.
        self.evidence = self.evidence.renewed(&self.design.evidence);
        self.isolator = Isolator::new(&design.syndrome, design.timing);
        self.design = design;
        self.reinit_pending = true;
        self.cache_h_ns = 0;
        self.flags_before = [false; RESIDUALS];
        self.estimates = Estimates::default();
        self.estimates_at = None;
        // λ is refined afresh on the commissioned model, from what
        // commissioning learned (a restored baseline too).
        self.ramp_fit = [0.0; 2];
        self.ramp_block = [0.0; 2];
        // So is the inductance's (the evidence's correction starts at 0).
        self.inductance_sums = [0.0; 2];
        if self.design.input_path == InputPath::Auto {
            self.input_ramp = baseline.input_ramp;
            self.input_ramp_error = input_ramp_error;
        }
        let memory = self.design.config.commissioning.drift_memory_s;
        self.learner = Some(Box::new(Learner::new(memory)));
        self.baseline = Some(Box::new(baseline));
        self.commissioning = false;
        self.announce_from = None;
        self.baseline_revision = self.baseline_revision.wrapping_add(1);
    }

    /// The λ commissioning learned ([`crate::commissioning`]'s
    /// electrical fit), by the rule of the bank's own fit (used once its
    /// standard error is below 0.05, 0 within 3 of them, at most 1), so
    /// that a thinned stream's tests have it from their start. The bank's
    /// fit refines it from there.
    /// Returns λ and its standard error (∞ where commissioning did not
    /// determine it).
    fn input_path_from(&self, shift: Option<(f64, f64)>) -> (f64, f64) {
        let Some((shift, se)) = shift.filter(|&(_, se)| se < 0.05) else {
            return (0.0, f64::INFINITY);
        };
        let lambda = self.input_ramp - shift;
        if lambda < 3.0 * se {
            (0.0, se)
        } else {
            (lambda.min(1.0), se)
        }
    }

    /// Resumes a commissioning that a fault cut short (parameters that
    /// matter still undetermined), now that the fault has cleared: the
    /// learner goes on from the data before the fault, on the datasheet
    /// model. Diagnosing on the half-learned model would take the
    /// datasheet's error in what was never determined (an inertia 5% off
    /// gave false torque faults at every input step) for a fault. Called
    /// before a sample's step, which then reports the change.
    #[cold]
    #[inline(never)]
    pub(super) fn resume_commissioning(&mut self) {
        let Some(learner) = self.learner.as_mut().and_then(|l| l.take_interrupted()) else {
            return;
        };
        self.recommission();
        self.learner = Some(learner);
    }

    /// Whether a commissioning that a fault cut short waits for it to clear
    /// (only the drift learner keeps one).
    pub(super) fn commissioning_interrupted(&self) -> bool {
        self.learner.as_ref().is_some_and(|l| l.has_interrupted())
    }

    /// Feeds the closed block to the learner: while commissioning, and on
    /// healthy quiet blocks after (the drift). Returns the end of
    /// commissioning when it concludes.
    pub(super) fn learn(&mut self, t_ns: i64) -> Option<Transition> {
        let block = self.evidence.block_means(&self.design.evidence);
        if t_ns <= self.learn_quiet_until_ns {
            if let Some(learner) = self.learner.as_mut() {
                learner.break_sequence();
            }
            return None;
        }
        if self.commissioning {
            let learner = self.learner.as_mut()?;
            let design = self.datasheet.learner();
            learner.add(&design, block);
            let mut baseline = learner.check(&design, t_ns)?;
            let shift = learner.input_path_shift(&design);
            let cut_short = learner.cut_short();
            let (input_ramp, input_ramp_error) = self.input_path_from(shift);
            baseline.input_ramp = input_ramp;
            // A commissioned model the synthesis refuses leaves the datasheet's.
            let design =
                BankDesign::with_config(baseline.commissioned, self.datasheet.config.clone())
                    .unwrap_or_else(|_| self.datasheet.clone());
            let interrupted = self.learner.take().filter(|_| cut_short);
            self.adopt(design, baseline, input_ramp_error as f32);
            if let (Some(drift), Some(interrupted)) = (self.learner.as_mut(), interrupted) {
                drift.keep_interrupted(interrupted);
            }
            return Some(Transition {
                from: DiagnosisState::Commissioning,
                to: DiagnosisState::Healthy,
                at_ns: t_ns,
                onset_ns: t_ns,
                residuals: self.residuals,
                pattern: [0; RESIDUALS],
            });
        }
        let quiet = self.block_was_quiet();
        let (Some(learner), Some(baseline)) = (self.learner.as_mut(), self.baseline.as_mut())
        else {
            return None;
        };
        if !quiet {
            learner.break_sequence();
            return None;
        }
        let design = self.design.learner();
        learner.add(&design, block);
        self.drift_blocks += 1;
        if self.drift_blocks >= 1000 {
            self.drift_blocks = 0;
            let mut moved = false;
            for (p, drift) in baseline.parameters.iter_mut().zip(learner.drift(&design)) {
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
}
