//! The current's response to an input step when the armature inductance
//! Lm is not exactly the model's: the first intervals of a step's
//! transient carry no evidence for the electrical models, and a bank's own
//! fit removes what a smoothly moving current adds to their block means.
//!
//! The current relaxes after a step as I_ss + D e^{−t/τ}, τ = Lm/Rm. An
//! inductance off by the relative ε moves the current at an interval's end
//! by about ε D x e^{−x} (x = h/τ): at 1 kHz on the paper's thruster
//! (x = 2.5) that is 2% of D per 10% of ε, where D = ku Δu / Rm is 43 A per
//! volt, far above the current's noise. Between steps the current lags its steady
//! value by τ İ, and the model's innovation carries ε τ İ: a level while
//! the input moves, which a block mean shows at 1 kHz and light noise.

use super::Bank;
use super::synthesis::BankDesign;

/// A transient whose whole tail moves a block mean by more than this many
/// of its σ carries no evidence.
const TRANSIENT_SHARE_SIGMA: f64 = 0.5;

/// The inductance fit's bound on a block's unexplained innovation, in σ of
/// a block mean.
const HUBER_SIGMA: f64 = 6.0;

/// The inductance fit is used where it lies this many standard errors from 0.
const SIGNIFICANT_ERRORS: f64 = 3.0;

/// For the interval h: how the step transient's bound decays over it, and
/// the allowance on it (module docs). With x = h/τ and x' = x/(1 + ε) for an
/// inductance off by ε, a departure D at an interval's start is D e^{−nx'}
/// after n intervals, and each interval's prediction from the measured
/// current misses D e^{−(n−1)x'} (e^{−x'} − e^{−x}): over the whole tail
/// |e^{−x'} − e^{−x}| / (1 − e^{−x'}) of D, the allowance at the larger of
/// ε = ±`inductance_tolerance` (→ ε where h ≪ τ, → 0 where h ≫ τ: at 100 Hz on
/// the paper's thruster, e^{−19}). The bound decays as the slowest such
/// current, e^{−x/(1 + tol)}, so that it stays above the departure.
pub(super) fn step_transient_allowance(h: f64, d: &BankDesign) -> (f64, f64) {
    let x = h / d.electrical_time_s;
    let tolerance = d.inductance_tolerance;
    let model = (-x).exp();
    let tail = |epsilon: f64| {
        let plant = (-x / (1.0 + epsilon)).exp();
        if plant < 1.0 {
            (plant - model).abs() / (1.0 - plant)
        } else {
            epsilon.abs()
        }
    };
    let allowance = tail(tolerance).max(tail(-tolerance));
    ((-x / (1.0 + tolerance)).exp(), allowance)
}

impl Bank {
    /// Each electrical model's limit on an interval's step transient
    /// allowance, A, from the noise measured so far (∞ while it is not).
    /// The tail's share of a block mean is its sum over the block's
    /// interval count n, and the block mean's σ is the interval's over √n.
    pub(super) fn update_transient_limits(&mut self) {
        let d = &*self.design;
        let block_s = d.evidence.block_ns as f64 * 1e-9;
        let intervals = d.evidence.block_ns as f64 / self.typical_h_ns.max(1) as f64;
        for (m, limit) in self.transient_limit_a.iter_mut().enumerate() {
            let current_weight = self.cache_innovation[1][m].abs();
            let sigma = self.evidence.block_sigma(&d.evidence, m, block_s);
            *limit = if d.mechanical[m] || current_weight == 0.0 || sigma <= 0.0 {
                f64::INFINITY
            } else {
                TRANSIENT_SHARE_SIGMA * intervals * sigma / current_weight
            };
        }
    }

    /// One closed block's evidence on the inductance (module docs): each
    /// electrical model's block mean q̄ is q̄₀ + θ x̄, with x̄ the block mean
    /// of its current weight times İ, so θ is the least-squares fit of q̄
    /// on x̄ over quiet blocks (forgetting over about 10³ blocks), used where
    /// it lies 3 standard errors from 0; the evidence removes θ x̄ before
    /// the tests. Learned as λ is ([`Self::block_teaches`]).
    pub(super) fn learn_inductance(&mut self) {
        if !self.block_may_teach_inductance() {
            return;
        }
        const FORGET: f64 = 1.0 - 1e-3;
        let (innovation, regressors) = self.evidence.inductance_evidence();
        let block_s = self.evidence.last_duration_s();
        for m in 0..3 {
            if self.design.mechanical[m] {
                continue;
            }
            let sigma = self.evidence.block_sigma(&self.design.evidence, m, block_s);
            if !sigma.is_finite() {
                continue;
            }
            let fit = &mut self.evidence.inductance_fit[m];
            let [sxq, sxx] = &mut self.inductance_sums[m];
            let x = regressors[m];
            // Huber's step: what the fit leaves unexplained counts up to
            // HUBER_SIGMA, so a fault's onset moves θ by little, and a
            // large mismatch is still learned, over several blocks.
            let bound = HUBER_SIGMA * sigma;
            let explained = *fit * x;
            let q = explained + (innovation[m] - explained).clamp(-bound, bound);
            *sxq = FORGET * *sxq + x * q;
            *sxx = FORGET * *sxx + x * x;
            *fit = if *sxx > 0.0 {
                let estimate = *sxq / *sxx;
                let error = sigma / sxx.sqrt();
                if estimate.abs() > SIGNIFICANT_ERRORS * error {
                    estimate
                } else {
                    0.0
                }
            } else {
                0.0
            };
        }
    }

    /// As [`Self::block_teaches`], but a block that surprises a residual
    /// counts ([`Self::learn_inductance`] bounds what it adds): a mismatch
    /// large against the noise surprises the blocks it must be learned from.
    fn block_may_teach_inductance(&self) -> bool {
        if self.commissioning {
            return false;
        }
        if self.evidence.warming() && self.baseline.as_ref().is_some_and(|b| b.ended_by_change) {
            return false;
        }
        !self.isolator.state().is_active() && !self.evidence.flags().iter().any(|&f| f)
    }
}
