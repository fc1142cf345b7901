//! Commissioning's change tests: whether a block's observations still fit
//! what the learner has fitted so far (module docs of
//! [`crate::commissioning`]).
//!
//! Each group's (electrical, mechanical) standardised prediction error z
//! is tested twice:
//!
//! * **per block**, by a two-sided CUSUM with reference 1 and threshold 25
//!   (a shift of 3σ is found in ~12 blocks; with white errors a false
//!   alarm is rarer than e^(−2kh) ≈ 10⁻²¹ per block);
//! * **per window** of [`WINDOW_BLOCKS`] blocks, on the sum of the window's
//!   errors against its own measured variance, by the same CUSUM. The
//!   mechanical errors carry the speed's differenced noise (the block
//!   mean of model (18)'s innovation telescopes the speed samples at its
//!   ends): consecutive blocks correlate by about −½, so a window's sum
//!   varies far less than [`WINDOW_BLOCKS`] independent blocks would, and
//!   a shift far below the per-block test's 1σ reference is many of the
//!   sum's σ. Measured on the other thruster at ten times the light noise,
//!   a 0.1 N·m torque shifted z by −0.76 (σ 0.95, lag-one correlation
//!   −0.52): the per-block test never flagged it, and the fit learned it
//!   as load.
//!
//! A window's variance is measured from the windows before it in which
//! no test was under way, raised to the upper confidence bound of
//! [`crate::sequential::NoiseEstimate::sigma_bound`], and tested only
//! after [`WINDOWS_BEFORE_TEST`] of them.

use crate::sequential::upper_bound_factor;

/// Reference and threshold of the change CUSUMs, in standard deviations of
/// what they test.
const CHANGE_DRIFT: f64 = 1.0;
const CHANGE_THRESHOLD: f64 = 25.0;
/// Blocks per window of the sum test: 100 ms at the default block.
const WINDOW_BLOCKS: u32 = 10;
/// Windows whose variance is measured before the sum test decides.
const WINDOWS_BEFORE_TEST: u32 = 20;
/// A window's square joins the variance at most this many times the
/// variance (a spike the noise does not explain is not learned as noise).
const WINSOR_VARIANCE: f64 = 16.0;

/// The smallest mean shift of a block's z the sum test is drawn to, in
/// z's own units (its reference is half of it per block): the fits'
/// own systematic misfit (a held parameter, an operating point moving
/// away from the data) stays below it.
const WINDOW_SHIFT: f64 = 0.5;

/// One side pair of a CUSUM with reference `k`: returns whether either
/// side crossed.
#[inline]
fn cusum(sides: &mut [f64; 2], z: f64, k: f64) -> bool {
    let [up, down] = sides;
    *up = (*up + z - k).max(0.0);
    *down = (*down - z - k).max(0.0);
    *up > CHANGE_THRESHOLD || *down > CHANGE_THRESHOLD
}

/// The sum test of one group.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct WindowSum {
    /// The open window's sum of z, and how many blocks were tested in it.
    sum: f64,
    tested: u32,
    /// Mean of sum²/tested over the quiet windows so far, and their count.
    variance: f64,
    windows: u32,
    cusum: [f64; 2],
}

impl WindowSum {
    /// Closes the window; returns whether the group changed.
    fn close(&mut self) -> bool {
        let (sum, tested) = (
            std::mem::take(&mut self.sum),
            std::mem::take(&mut self.tested),
        );
        // A window mostly left out (input steps, gaps) is not tested.
        if tested < WINDOW_BLOCKS / 2 {
            return false;
        }
        let n = f64::from(tested);
        let square = sum * sum / n;
        let mut changed = false;
        if self.windows >= WINDOWS_BEFORE_TEST {
            let sigma = (n * self.variance).sqrt() * upper_bound_factor(f64::from(self.windows));
            if sigma > 0.0 {
                let k = (0.5 * WINDOW_SHIFT * n / sigma).max(CHANGE_DRIFT);
                changed = cusum(&mut self.cusum, sum / sigma, k);
            }
        }
        if self.cusum == [0.0; 2] {
            let square = if self.windows >= WINDOWS_BEFORE_TEST {
                square.min(WINSOR_VARIANCE * self.variance)
            } else {
                square
            };
            self.windows += 1;
            self.variance += (square - self.variance) / f64::from(self.windows);
        }
        changed
    }
}

/// Both groups' change tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct ChangeTests {
    block: [[f64; 2]; 2],
    window: [WindowSum; 2],
    /// Blocks into the open window (both groups' windows close together).
    blocks: u32,
}

impl ChangeTests {
    /// Tests one block's standardised prediction errors (None: the group
    /// was not tested); returns whether either group changed.
    pub fn test(&mut self, z: [Option<f64>; 2]) -> bool {
        let mut changed = false;
        for ((block, window), z) in self.block.iter_mut().zip(&mut self.window).zip(z) {
            if let Some(z) = z.filter(|z| z.is_finite()) {
                changed |= cusum(block, z, CHANGE_DRIFT);
                window.sum += z;
                window.tested += 1;
            }
        }
        self.blocks += 1;
        if self.blocks >= WINDOW_BLOCKS {
            self.blocks = 0;
            for window in &mut self.window {
                changed |= window.close();
            }
        }
        changed
    }

    /// Whether no test is under way: at a window's end (a change starting
    /// in the open window has not reached its sum yet), every CUSUM at zero.
    pub fn quiet(&self) -> bool {
        self.blocks == 0
            && self.block.iter().flatten().all(|&c| c == 0.0)
            && self.window.iter().all(|w| w.cusum == [0.0; 2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_noise::normals;

    /// Errors with the mechanical group's structure, e_k + ε_k − ε_{k−1}
    /// (lag-one correlation near −½): no change in a long healthy run, a
    /// shift of half their σ found within a few windows by the sums where
    /// the per-block test misses it.
    #[test]
    fn the_sum_test_finds_a_small_shift_in_differenced_errors() {
        let mut noise = normals(3);
        let mut next = || noise.next().unwrap_or(0.0);
        let mut errors = |shift: f64, previous: &mut f64| {
            let e = next();
            let z = 0.3 * next() + e - *previous + shift;
            *previous = e;
            z
        };
        let mut tests = ChangeTests::default();
        let mut previous = 0.0;
        for _ in 0..200_000 {
            let z = errors(0.0, &mut previous);
            assert!(!tests.test([Some(z), Some(z)]), "a healthy run changed");
        }
        let mut block_alone = [0.0; 2];
        let mut found = None;
        for k in 0..400 {
            let z = errors(-0.7, &mut previous);
            assert!(
                !cusum(&mut block_alone, z, CHANGE_DRIFT),
                "the block test flagged"
            );
            if tests.test([None, Some(z)]) {
                found = Some(k);
                break;
            }
        }
        let found = found.expect("the shift was not found");
        assert!(
            found < 10 * WINDOW_BLOCKS as usize,
            "found after {found} blocks"
        );
    }

    /// A clean point is taken only at a window's end.
    #[test]
    fn quiet_only_at_a_window_end() {
        let mut tests = ChangeTests::default();
        for k in 1..=3 * WINDOW_BLOCKS {
            tests.test([Some(0.0), None]);
            assert_eq!(tests.quiet(), k % WINDOW_BLOCKS == 0, "block {k}");
        }
    }
}
