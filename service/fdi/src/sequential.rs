//! Noise-aware detection: each residual's noise measured on the data, and a
//! two-sided CUSUM on its block means with a false-alarm rate as parameter.
//!
//! # Evidence blocks
//!
//! The innovation q of a reduced model (module docs of [`crate::discrete`])
//! is averaged over blocks of about `detection.block_s`. Its noise has two
//! shapes: white (model (17): the measured current enters divided by the
//! interval's Γ ≈ Lm/Rm) and differenced (model (18): z(h) − z(0) of the
//! measured speed divided by h), whose sum over many samples telescopes.
//! Both are handled by testing block means with their *measured* standard
//! deviation: a block mean of differenced noise is as noisy as its end
//! points, a block mean of white noise shrinks with √n.
//!
//! # Noise
//!
//! The variance of a block mean x_b is measured from successive
//! differences, σ² ≈ ½ E[(x_b − x_{b−1})²] (von Neumann), which a steady or
//! slowly moving fault does not inflate; it is kept as a density σ²·T so
//! that blocks of unequal length T compare. Over the warm-up it is a plain
//! mean; afterwards an exponential mean with memory `noise_memory_s`; from
//! the fifth term on each term is winsorised at 4σ so that a step does not
//! inflate it, and it is kept current only while the thruster is quiet.
//!
//! # The test
//!
//! The test's σ_b is the estimate raised by three of its standard errors
//! ([`NoiseEstimate::sigma_bound`]). With s = x_b/σ_b and the reference drift k = ν/(2σ_b) for ν the
//! signature of the smallest fault on this residual (the `min_*` sizes at
//! the nominal operating point),
//!
//! ```text
//! g⁺ ← max(0, g⁺ + s − k),   g⁻ ← max(0, g⁻ − s − k),
//! ```
//!
//! with s clipped to ±(k + 0.6h), so that one block (a glitch) never flags
//! alone, and the residual is flagged when max(g⁺, g⁻) reaches h; a mirror CUSUM
//! ([`Cusum`]) releases it when the shift is gone. The threshold h solves Siegmund's approximation of the
//! mean run length to a false alarm,
//!
//! ```text
//! ARL₀ = (e^{2k(h+1.166)} − 1 − 2k(h+1.166)) / (2k²),
//! ```
//!
//! with ARL₀ = n × (blocks per hour) / `false_alarms_per_hour` per one-sided
//! test, n the number of one-sided tests: two residuals, two signs, and
//! per residual a second CUSUM with a drift of 3σ, which catches a large
//! fault in a block or two where the first, tuned to the smallest fault,
//! would take longer. Where the noise is so far above the smallest fault
//! that the two drifts are more than 9 times apart, a residual runs a third
//! CUSUM with their geometric mean as its drift (n = 12 with both): the
//! first test's threshold grows as σ/k, and a fault between the other two's
//! reach would wait minutes for it. The mean delay to detect a shift μ (in
//! σ_b) is (h + 1.166)/(μ − k) blocks, which inverted at
//! `detectable_within_s` gives the smallest fault that is detectable at the
//! current noise.

/// Siegmund's correction of the CUSUM threshold for the overshoot.
const OVERSHOOT: f64 = 1.166;

/// Winsorising bound of one noise term, in standard deviations.
const WINSOR_SIGMA: f64 = 4.0;

/// Blocks the warm-up needs at least, besides its duration.
pub const MIN_WARMUP_BLOCKS: u32 = 30;

/// The threshold h (in standard deviations) of a one-sided CUSUM with
/// reference drift `k` whose mean run length to a false alarm is `arl`
/// blocks (Siegmund's approximation, module docs).
pub fn cusum_threshold(k: f64, arl: f64) -> f64 {
    threshold_solution(k, arl, 0.0).0
}

/// [`cusum_threshold`] and the y = 2k(h + 1.166) it solved for, by Newton
/// from `near` (a previous solution) when that is at or above the root, or
/// one Newton step from it lands there (f is convex), else from the usual
/// start above the root.
fn threshold_solution(k: f64, arl: f64, near: f64) -> (f64, f64) {
    let k = k.max(1e-9);
    let c = 2.0 * k * k * arl.max(1.0);
    let f = |y: f64| y.exp() - 1.0 - y - c;
    // Solve e^y − 1 − y = c for y = 2k(h + 1.166) > 0 by Newton from above.
    let above = if c > 1.0 {
        (c + 1.0).ln() + (1.0 + (c + 1.0).ln()).ln()
    } else {
        (2.0 * c).sqrt().max(1e-12) * 1.5
    };
    let mut y = above;
    if near > 0.1 && near.is_finite() {
        let value = f(near);
        let start = if value >= 0.0 {
            near
        } else {
            near - value / (near.exp() - 1.0)
        };
        // Both are above the root; the nearer one converges sooner.
        y = y.min(start);
    }
    for _ in 0..30 {
        let e = y.exp();
        let f = e - 1.0 - y - c;
        let step = f / (e - 1.0).max(1e-300);
        y -= step;
        if step.abs() <= 1e-12 * y.abs() {
            break;
        }
    }
    ((y / (2.0 * k) - OVERSHOOT).max(0.5), y)
}

/// 1 + 3 standard errors relative of a σ estimated from `n` squared
/// terms (3/√(2n)): the factor that raises it to an upper confidence bound.
#[inline]
pub(crate) fn upper_bound_factor(n: f64) -> f64 {
    1.0 + 3.0 / (2.0 * n).sqrt()
}

/// The noise of one residual's block means, as a density σ²·T.
///
/// After a baseline is adopted the noise is measured afresh (a new warm-up)
/// while the last estimate stands in, raised to its upper bound: the
/// [`Self::carried`] prior. Until the fresh estimate is established, σ is
/// the larger of the two, so that the tests can decide from the first block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseEstimate {
    density: f64,
    /// The last block mean (NaN: none, the next difference would span a gap).
    previous: f64,
    /// The carried density's upper bound while the fresh one warms up (0: none).
    prior_density: f64,
    terms: u32,
}

impl Default for NoiseEstimate {
    fn default() -> Self {
        Self {
            density: 0.0,
            previous: f64::NAN,
            prior_density: 0.0,
            terms: 0,
        }
    }
}

impl NoiseEstimate {
    /// Whether the warm-up has enough terms (the caller checks its duration).
    pub fn established(&self) -> bool {
        self.terms >= MIN_WARMUP_BLOCKS
    }

    /// A fresh warm-up that `self`'s estimate, at its upper confidence
    /// bound ([`Self::sigma_bound`]), stands in for until it is established.
    pub fn carried(&self, memory_blocks: f64) -> Self {
        let bound = self.bound_factor(memory_blocks);
        Self {
            prior_density: self.density.max(self.prior_density) * bound * bound,
            ..Self::default()
        }
    }

    /// Whether a carried estimate still stands in for this one.
    pub fn has_prior(&self) -> bool {
        self.prior_density > 0.0
    }

    /// Ends the carried estimate's stand-in (the fresh one is established).
    pub fn drop_prior(&mut self) {
        self.prior_density = 0.0;
    }

    /// [`upper_bound_factor`] of the terms (capped at the memory).
    #[inline]
    fn bound_factor(&self, memory_blocks: f64) -> f64 {
        upper_bound_factor(f64::from(self.terms.max(1)).min(memory_blocks.max(1.0)))
    }

    /// σ of a block mean of `block_s` s raised to an upper confidence
    /// bound: by 3 standard errors of the estimate, 3/√(2n) relative for n
    /// terms (n capped at the memory). A threshold set in units of an
    /// estimated σ would otherwise false-alarm far more often than its run
    /// length promises whenever the estimate is low. A carried prior
    /// (already at its bound) is the floor until the estimate has a third
    /// of its warm-up, then the larger of the two.
    #[inline]
    pub fn sigma_bound(&self, block_s: f64, memory_blocks: f64) -> f64 {
        let own = (self.density / block_s).sqrt() * self.bound_factor(memory_blocks);
        self.with_prior(own, block_s)
    }

    /// `own` σ of a block mean of `block_s` s, or with a carried prior as
    /// [`Self::sigma_bound`] says.
    #[inline]
    fn with_prior(&self, own: f64, block_s: f64) -> f64 {
        if !self.has_prior() {
            return own;
        }
        let prior = (self.prior_density / block_s).sqrt();
        if self.terms >= MIN_WARMUP_BLOCKS / 3 {
            own.max(prior)
        } else {
            prior
        }
    }

    /// Whether at least `n` terms have been measured, or a carried
    /// estimate stands in.
    pub fn has_terms(&self, n: u32) -> bool {
        self.terms >= n || self.has_prior()
    }

    /// σ of a block mean of `block_s` s, in the residual's unit (with a
    /// carried prior as [`Self::sigma_bound`] says).
    #[inline]
    pub fn sigma(&self, block_s: f64) -> f64 {
        self.with_prior((self.density / block_s).sqrt(), block_s)
    }

    /// Adds block mean `x` of a block `block_s` long; `memory_weight` is
    /// 1/max(1, memory in blocks), the exponential memory's weight once
    /// established (unused while `warming`: the mean of the terms so far).
    /// Returns whether the term was winsorised (a jump the noise does not
    /// explain).
    pub fn push(&mut self, x: f64, block_s: f64, memory_weight: f64, warming: bool) -> bool {
        let previous = std::mem::replace(&mut self.previous, x);
        if previous.is_nan() {
            return false;
        }
        let d = x - previous;
        let mut term = 0.5 * d * d * block_s;
        let bound = WINSOR_SIGMA * WINSOR_SIGMA * self.density;
        // From the fifth term on (the warm-up too: a fault starting in it
        // must not be learned as noise), a term is winsorised at 4σ.
        let clipped = self.terms >= 5 && term > bound;
        if clipped {
            term = bound;
        }
        self.terms = self.terms.saturating_add(1);
        let weight = if warming {
            1.0 / f64::from(self.terms)
        } else {
            memory_weight
        };
        self.density += weight * (term - self.density);
        clipped
    }

    /// Forgets the previous block (the next difference would span a gap).
    pub fn break_sequence(&mut self) {
        self.previous = f64::NAN;
    }
}

/// Longest memory of the flagged shift's running mean, blocks.
const SHIFT_MEMORY_BLOCKS: f64 = 500.0;

/// The two-sided CUSUM of one residual with its flag, and the mirror test
/// that releases it.
///
/// While flagged, the shift x = ±s on the flagged side is tracked by its
/// running mean μ̂ since the flag (at most 500 blocks of memory, so that a
/// fault's end does not pull it down before the test sees the end), and a
/// CUSUM with reference
/// k_r = max(μ̂/2, k) tests that it is gone:
///
/// ```text
/// g_r ← max(0, g_r + k_r − x),   released when g_r ≥ h(k_r)
/// ```
///
/// with h(k_r) the threshold of the same run length: a large fault is
/// released soon after it ends, a small one as slowly as it was detected.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Cusum {
    /// Threshold h in standard deviations, for the noise it was solved at.
    threshold: f64,
    /// The σ_b-density the threshold was solved at (0: not yet).
    solved_density: f64,
    /// y of [`threshold_solution`] for the last release threshold solved:
    /// the next one's start (0: none yet).
    release_y: f64,
    state: CusumState,
}

/// The statistics of a test waiting for a shift, or of a flagged one
/// waiting for its end.
#[derive(Debug, Clone, Copy, PartialEq)]
enum CusumState {
    /// g⁺ and g⁻.
    Watching { up: f64, down: f64 },
    /// Flagged on the upper side (`up`) or the lower; the small fields sit
    /// beside the tag.
    Flagged {
        flag: Flag,
        /// Blocks in μ̂ (at most [`SHIFT_MEMORY_BLOCKS`], exact in f32).
        shift_blocks: f32,
        up: bool,
    },
}

impl Default for CusumState {
    fn default() -> Self {
        Self::Watching { up: 0.0, down: 0.0 }
    }
}

/// A flagged test's mirror statistic.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Flag {
    /// Running mean μ̂ of the shift on the flagged side, σ.
    shift: f64,
    /// g_r.
    release: f64,
    /// The release threshold of the last flagged block, in σ (0: none yet).
    release_at: f64,
}

impl Flag {
    /// The mirror test of a flagged block, `x` the block mean on the
    /// flagged side, `blocks` the blocks in μ̂ and `h` the test's threshold;
    /// `release_y` is the last release threshold's solution, the next one's
    /// Newton start (the reference moves little from block to block).
    /// Returns whether the shift is gone.
    fn watch_release(
        &mut self,
        x: f64,
        blocks: f64,
        k: f64,
        h: f64,
        arl: f64,
        release_y: &mut f64,
    ) -> bool {
        self.shift += (x - self.shift) / blocks;
        let reference = (0.5 * self.shift).max(k);
        self.release = (self.release + reference - x).max(0.0);
        self.release_at = if reference > k {
            let (threshold, y) = threshold_solution(reference, arl, *release_y);
            *release_y = y;
            threshold
        } else {
            h
        };
        self.release >= self.release_at
    }
}

impl Cusum {
    /// Whether the residual is flagged.
    #[inline]
    pub fn flagged(&self) -> bool {
        matches!(self.state, CusumState::Flagged { .. })
    }

    /// The statistic max(g⁺, g⁻) relative to the threshold (1 = flagged).
    pub fn level(&self) -> f64 {
        match self.state {
            CusumState::Flagged { .. } => 1.0,
            CusumState::Watching { up, down } if self.threshold > 0.0 => {
                up.max(down) / self.threshold
            }
            CusumState::Watching { .. } => 0.0,
        }
    }

    /// How far a flagged test is towards its release: the mirror statistic
    /// relative to its threshold (0 when just flagged or not flagged; the
    /// flag drops when it reaches 1).
    pub fn release_level(&self) -> f64 {
        match self.state {
            CusumState::Flagged { flag: f, .. } if f.release_at > 0.0 => {
                (f.release / f.release_at).min(1.0)
            }
            _ => 0.0,
        }
    }

    /// Restarts the statistics and lowers the flag.
    pub fn reset(&mut self) {
        self.state = CusumState::default();
    }

    /// One block: `s` is the block mean in standard deviations, `k` the
    /// reference drift in standard deviations; `density` is the noise the
    /// threshold is for, `arl` the run length it must give.
    pub fn update(&mut self, s: f64, k: f64, density: f64, arl: f64) -> bool {
        // Re-solve only when the noise moved by more than 1 % (in σ).
        if self.solved_density <= 0.0
            || (density - self.solved_density).abs() > 0.02 * self.solved_density
        {
            self.threshold = cusum_threshold(k, arl);
            self.solved_density = density;
        }
        let h = self.threshold;
        match &mut self.state {
            CusumState::Flagged {
                flag,
                shift_blocks,
                up,
            } => {
                *shift_blocks = (*shift_blocks + 1.0).min(SHIFT_MEMORY_BLOCKS as f32);
                let x = if *up { s } else { -s };
                let blocks = f64::from(*shift_blocks);
                let gone = flag.watch_release(x, blocks, k, h, arl, &mut self.release_y);
                if gone {
                    self.reset();
                }
                !gone
            }
            CusumState::Watching { up, down } => {
                // One block moves a statistic by at most 0.6 h: a single
                // glitch (a spike in one sample) never flags; two blocks of
                // evidence do.
                let s = s.clamp(-(k + 0.6 * h), k + 0.6 * h);
                *up = (*up + s - k).max(0.0);
                *down = (*down - s - k).max(0.0);
                if *up < h && *down < h {
                    return false;
                }
                let side = if *up >= *down { 1.0 } else { -1.0 };
                self.state = CusumState::Flagged {
                    flag: Flag {
                        shift: side * s,
                        release: 0.0,
                        release_at: 0.0,
                    },
                    shift_blocks: 1.0,
                    up: side > 0.0,
                };
                true
            }
        }
    }

    /// The next update solves its threshold afresh (the run length it must
    /// give changed).
    pub fn invalidate(&mut self) {
        self.solved_density = 0.0;
    }

    /// Whether a threshold has been solved (the test has seen a block);
    /// an invalidated one is kept until the next update re-solves it.
    pub fn solved(&self) -> bool {
        self.threshold > 0.0
    }

    /// The shift (in standard deviations) this test detects within
    /// `blocks` blocks on average, for the reference drift `k`.
    pub fn detectable_shift(&self, k: f64, blocks: f64) -> f64 {
        k + (self.threshold + OVERSHOOT) / blocks.max(1.0)
    }
}

#[cfg(test)]
mod tests;
