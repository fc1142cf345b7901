//! The current's response to an input step when the armature inductance
//! Lm is not exactly the model's: the first intervals of a step's
//! transient are a hole for the current's model (r₁'s), and a bank's own
//! fit removes what a smoothly moving current adds to its innovation.
//!
//! The current relaxes after a step as I_ss + D e^{−t/τ}, τ = Lm/Rm. An
//! inductance off by the relative ε moves the current at an interval's end
//! by about ε D x e^{−x} (x = h/τ): at 1 kHz on the paper's thruster
//! (x = 2.5) that is 2% of D per 10% of ε, where D = ku Δu / Rm is 43 A per
//! volt, far above the current's noise. Between steps the current lags its
//! steady value by τ İ, and the model's innovation carries ε τ İ: a level
//! while the input moves, which a block mean shows at 1 kHz and light noise
//! (`docs/method.md` has the measurements).

use super::Bank;
use super::kernel::MODEL_R1;
use super::kernel::Point;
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
    let tail = |plant: f64, epsilon: f64| {
        if plant < 1.0 {
            (plant - model).abs() / (1.0 - plant)
        } else {
            epsilon
        }
    };
    let slowest = (-x / (1.0 + tolerance)).exp();
    let fastest = (-x / (1.0 - tolerance)).exp();
    let allowance = tail(slowest, tolerance).max(tail(fastest, tolerance));
    (slowest, allowance)
}

impl Bank {
    /// This interval's share of the input steps' current transient: whether
    /// the current's models count it (not where an Lm within the tolerance
    /// could move its innovation by half a block σ), and the inductance
    /// fit's regressor for it; then carries both to the next interval. Only
    /// steps start a transient: a smoothly moving current is the fit's. The
    /// regressor is the steady current's change over the interval before
    /// (what drives this one's current), from the noise-free input and the
    /// slow speed rather than the measured current, whose noise is in the
    /// innovation too and would bias the fit.
    /// Reads the interval's constants, which [`Self::coefficients`] cached.
    #[inline]
    pub(super) fn transient_interval(
        &mut self,
        prev: &Point,
        next: &Point,
        du: f64,
        step: bool,
    ) -> (bool, f64) {
        let (decay, allowance) = self.cache_transient;
        let counted = self.step_transient_a * allowance <= self.transient_limit_a;
        self.step_transient_a *= decay;
        if step {
            self.step_transient_a += self.design.step_current_a_per_v * du.abs();
        }
        let steady_change = self.steady_current_change_a;
        self.steady_current_change_a = self.design.step_current_a_per_v * du
            - self.design.current_per_speed_a_s * (next.y[0] - prev.y[0]);
        (counted, steady_change)
    }

    /// The limit on an interval's step transient allowance for r₁'s model
    /// (the current's), A, from the noise measured so far (∞ while it is
    /// not, or where the model is mechanical). The tail's share of a block
    /// mean is its sum over the block's interval count n.
    pub(super) fn update_transient_limits(&mut self) {
        let d = &*self.design;
        let block_s = d.evidence.block_ns as f64 * 1e-9;
        let intervals = d.evidence.block_ns as f64 / self.typical_h_ns.max(1) as f64;
        let current_weight = self.cache_innovation[1][MODEL_R1].abs();
        let sigma = self.evidence.block_sigma(&d.evidence, MODEL_R1, block_s);
        self.transient_limit_a = if d.mechanical[MODEL_R1] || current_weight == 0.0 || sigma <= 0.0
        {
            f64::INFINITY
        } else {
            TRANSIENT_SHARE_SIGMA * intervals * sigma / current_weight
        };
    }

    /// One closed block's evidence on the inductance (module docs): r₁'s
    /// block mean q̄ is q̄₀ + θ x̄, with x̄ the block mean of its current
    /// weight times the steady current's change, so θ is the least-squares
    /// fit of q̄ on x̄ over quiet blocks (forgetting over about 10³ blocks),
    /// used where it lies [`SIGNIFICANT_ERRORS`] standard errors from 0,
    /// and at most τ = Lm/Rm in size. [`Self::advance`] removes θ times
    /// each interval's regressor from that interval's innovation.
    ///
    /// θ is the current's extra lag, ε τ times a factor below one (0.2–0.7
    /// measured at 10 and 1 kHz for ε = ±0.3): a fit beyond τ, an inductance
    /// off by more than its own value, is not the inductance's. A single
    /// block ≥ 3σ off (the tail of a fault that just cleared) makes a fit
    /// from few blocks significant; at 50 Hz on a 0.3 ms motor one gave
    /// θ = 800 τ, whose correction, at the next blocks' larger regressor,
    /// raised a false resistance fault of 10% of Rm.
    pub(super) fn learn_inductance(&mut self) {
        if self.design.mechanical[MODEL_R1] || !self.block_may_teach_inductance() {
            return;
        }
        const FORGET: f64 = 1.0 - 1e-3;
        let d = &self.design.evidence;
        let (innovation, x) = self.evidence.inductance_evidence(d);
        let sigma = self
            .evidence
            .block_sigma(d, MODEL_R1, self.evidence.last_duration_s());
        if !sigma.is_finite() {
            return;
        }
        // Huber's step: what the fit leaves unexplained counts up to
        // HUBER_SIGMA, so a fault's onset moves θ by little, and a large
        // mismatch is still learned, over several blocks.
        let bound = HUBER_SIGMA * sigma;
        let fit = &mut self.evidence.inductance_fit;
        let explained = *fit * x;
        let q = explained + (innovation - explained).clamp(-bound, bound);
        let [sxq, sxx] = &mut self.inductance_sums;
        *sxq = FORGET * *sxq + x * q;
        *sxx = FORGET * *sxx + x * x;
        let plausible = self.design.electrical_time_s;
        *fit = if *sxx > 0.0 {
            let estimate = *sxq / *sxx;
            let error = sigma / sxx.sqrt();
            if estimate.abs() > SIGNIFICANT_ERRORS * error {
                estimate.clamp(-plausible, plausible)
            } else {
                0.0
            }
        } else {
            0.0
        };
    }

    /// Whether the block just closed may teach the inductance fit: a quiet
    /// one, outside commissioning. Unlike λ's
    /// ([`Self::block_teaches`]), a block that surprises a residual counts
    /// ([`Self::learn_inductance`] bounds what it adds): a mismatch large
    /// against the noise surprises the blocks it must be learned from.
    fn block_may_teach_inductance(&self) -> bool {
        // A warm-up teaches (the tests run from its first block on the
        // carried noise, and need θ), except where commissioning saw a
        // fault: its level would leak into θ before a test can flag it.
        let fault_seen = self
            .baseline
            .as_ref()
            .is_some_and(|b| b.ended_by_change || b.parameters.iter().any(|p| p.beyond_tolerance));
        self.block_may_teach(fault_seen)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BankConfig;
    use crate::model::ThrusterParams;

    /// What each interval's prediction e^{−x}·I(t) misses of a current
    /// relaxing with τ(1 + ε), integrated by classical Runge–Kutta on a
    /// fine grid (independent of the closed form), summed over the
    /// transient, per unit of its departure; and the departure after 3
    /// intervals.
    fn missed(h: f64, tau: f64, epsilon: f64) -> (f64, f64) {
        const SUBSTEPS: usize = 2_000;
        let rate = -1.0 / (tau * (1.0 + epsilon));
        let dt = h / SUBSTEPS as f64;
        let model = (-h / tau).exp();
        let (mut current, mut sum, mut after_three) = (1.0_f64, 0.0, 0.0);
        // Until the departure is below 1e-15 of its start.
        let intervals = (35.0 * tau * (1.0 + epsilon) / h).ceil().max(3.0) as usize;
        for interval in 1..=intervals {
            let start = current;
            for _ in 0..SUBSTEPS {
                let k1 = rate * current;
                let k2 = rate * (current + 0.5 * dt * k1);
                let k3 = rate * (current + 0.5 * dt * k2);
                let k4 = rate * (current + dt * k3);
                current += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
            sum += (current - model * start).abs();
            if interval == 3 {
                after_three = current;
            }
        }
        (sum, after_three)
    }

    #[test]
    fn the_allowance_covers_an_inductance_within_the_tolerance() {
        let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
        let tau = design.electrical_time_s;
        let tolerance = design.inductance_tolerance;
        // 100 kHz to 100 Hz: x = h/τ from 0.025 to 25.
        for h in [1e-5, 1e-4, 4e-4, 1e-3, 1e-2] {
            let (decay, allowance) = step_transient_allowance(h, &design);
            let mut largest = 0.0_f64;
            for epsilon in [tolerance, -tolerance, 0.5 * tolerance, -0.5 * tolerance] {
                let (sum, after_three) = missed(h, tau, epsilon);
                assert!(
                    sum <= allowance * (1.0 + 1e-6),
                    "h = {h}, ε = {epsilon}: {sum} > {allowance}"
                );
                assert!(
                    after_three <= decay.powi(3) * (1.0 + 1e-6),
                    "h = {h}, ε = {epsilon}: the bound decays faster than the current"
                );
                largest = largest.max(sum);
            }
            // The allowance is the worst case, not a loose bound.
            assert!(
                largest >= allowance * (1.0 - 1e-6),
                "h = {h}: {largest} < {allowance}"
            );
        }
        // At 100 Hz the transient is over within the interval.
        let (_, allowance) = step_transient_allowance(1e-2, &design);
        assert!(allowance < 1e-7, "{allowance}");
    }
}
