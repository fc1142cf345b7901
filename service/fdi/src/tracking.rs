//! Identification of a fault's size from the equivalent output injection:
//! an interacting-multiple-model (IMM, Blom & Bar-Shalom) Kalman filter of
//! two fault models, run on block means.
//!
//! At the sliding equilibrium the equivalent injection v_eq − K e equals the
//! fault's effect D*d (Section 3), so each block mean m of the scaled
//! injection (M̃ of (23), R̃ of (21), ω̃ of (24)) measures the fault's size
//! with the block-mean noise that the detection measured. The state is
//! x = (level, slope) at the block's end; the block mean is the level at
//! the block's middle, less the sliding mode observer's own lag τ = 1/bandwidth:
//!
//! ```text
//! m = (1, −(T/2 + τ)) x + v,   E v² = R.
//! ```
//!
//! The two models:
//!
//! * *level*: x₁' = w, slope held at 0, E w² = q_L (a steady fault: the
//!   estimate averages over as long as the level has held);
//! * *trend*: x₁' = x₂, x₂' = a, E a² = q_T (ramps and sines followed
//!   without lag).
//!
//! The IMM mixes them by their likelihoods under a Markov switch that
//! leaves the level model after `steady_time_s` and the trend model after
//! `moving_time_s` on average, so a steady fault gets the level model's low
//! noise and a moving one the trend model's low lag. A block whose
//! innovation exceeds `restart_sigma` standard errors (a step) restarts both
//! at the new level. The estimate's standard error is the mixed covariance's.
//!
//! The level model has no slope. Mixed into the trend model as a slope of 0
//! known exactly, it would reset the trend model's slope at every block
//! while the level model leads: under noise far above a ramp's change per
//! block the trend model then never wins, and the estimate lags the ramp by
//! seconds behind a standard error that does not cover it. So the level
//! model enters the trend model's mixing with the trend model's own slope
//! and its variance (the augmentation of unequal-dimension IMM mixing).

/// A two-state Gaussian: mean (level, slope) and covariance (p₁₁, p₁₂, p₂₂).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Gaussian {
    x: [f64; 2],
    p: [f64; 3],
}

impl Gaussian {
    /// This level model's level with `trend`'s slope, uncorrelated: what it
    /// contributes to the trend model's mixing, having no slope of its own.
    fn with_slope_of(&self, trend: &Gaussian) -> Gaussian {
        Gaussian {
            x: [self.x[0], trend.x[1]],
            p: [self.p[0], 0.0, trend.p[2]],
        }
    }

    /// Kalman update with measurement row (1, c); returns the innovation and
    /// its variance.
    #[inline]
    fn update(&mut self, m: f64, c: f64, r: f64) -> (f64, f64) {
        let [p11, p12, p22] = self.p;
        // P Hᵀ with H = (1, c).
        let ph1 = p11 + c * p12;
        let ph2 = p12 + c * p22;
        let s = ph1 + c * ph2 + r;
        let nu = m - (self.x[0] + c * self.x[1]);
        let (k1, k2) = (ph1 / s, ph2 / s);
        self.x[0] += k1 * nu;
        self.x[1] += k2 * nu;
        self.p = [p11 - k1 * ph1, p12 - k1 * ph2, p22 - k2 * ph2];
        (nu, s)
    }
}

/// Process noises and switch probability of one kind's filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerTuning {
    /// Level model: variance rate of the level, unit²/s.
    pub level_rate: f64,
    /// Trend model: variance rate of the slope, unit²/s³.
    pub acceleration_rate: f64,
    /// Probability rate of a switch from the level to the trend model, 1/s.
    pub to_trend_per_s: f64,
    /// Probability rate of a switch from the trend to the level model, 1/s.
    pub to_level_per_s: f64,
    /// Restart threshold, in standard errors.
    pub restart_sigma: f64,
    /// Lag of the sliding mode observer feeding the filter, s.
    pub lag_s: f64,
}

/// The IMM filter of one fault size.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Tracker {
    modes: [Gaussian; 2],
    /// Probability of the level model (the trend model has 1 − it).
    level_probability: f64,
    started: bool,
    /// The filter started at the last block: its estimate is that block's
    /// mean alone.
    one_block: bool,
}

impl Tracker {
    /// A tracker that has seen no block (what [`Self::restart`] leaves, as
    /// far as it can be observed: nothing is read of a filter that has not
    /// started).
    pub const RESTED: Self = Self {
        modes: [Gaussian {
            x: [0.0; 2],
            p: [0.0; 3],
        }; 2],
        level_probability: 0.0,
        started: false,
        one_block: false,
    };

    /// Whether a first block has been seen since the last restart.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Whether the estimate is the one block's mean the filter (re)started
    /// at: a step seen in one block only (a sensor step's impulse through
    /// the mechanical model is one) is not yet a size.
    pub fn rests_on_one_block(&self) -> bool {
        self.started && self.one_block
    }

    /// Forgets everything: the next block starts the filter.
    pub fn restart(&mut self) {
        self.started = false;
    }

    /// Starts both models at the block mean `m`, which is the level at
    /// `lead_s` before the block's end: the unknown slope (a prior a
    /// hundred times the trend model's typical change over a second) makes
    /// the level at the end uncertain by `lead_s` times it.
    fn start_at(&mut self, m: f64, r: f64, lead_s: f64, tuning: &TrackerTuning) {
        let level = Gaussian {
            x: [m, 0.0],
            p: [r, 0.0, 0.0],
        };
        let p22 = 1e4 * tuning.acceleration_rate;
        let trend = Gaussian {
            x: [m, 0.0],
            p: [r + lead_s * lead_s * p22, lead_s * p22, p22],
        };
        self.modes = [level, trend];
        self.level_probability = 0.5;
        self.started = true;
        self.one_block = true;
    }

    /// The mixed estimate (level, slope) and the level's variance, at the
    /// last block's end.
    pub fn estimate(&self) -> (f64, f64, f64) {
        if !self.started {
            return (0.0, 0.0, f64::INFINITY);
        }
        let mu = [self.level_probability, 1.0 - self.level_probability];
        let level = mu[0] * self.modes[0].x[0] + mu[1] * self.modes[1].x[0];
        let slope = mu[0] * self.modes[0].x[1] + mu[1] * self.modes[1].x[1];
        let var = mu
            .iter()
            .zip(&self.modes)
            .map(|(m, g)| m * (g.p[0] + (g.x[0] - level).powi(2)))
            .sum();
        (level, slope, var)
    }

    /// The models mixed for the next block (IMM step 1), and the predicted
    /// probability of each.
    fn mixed(&self, t: f64, tuning: &TrackerTuning) -> ([Gaussian; 2], [f64; 2]) {
        // Π[i][j]: probability of model i at the last block and j now.
        let to_trend = (tuning.to_trend_per_s * t).min(0.5);
        let to_level = (tuning.to_level_per_s * t).min(0.5);
        let pi = [[1.0 - to_trend, to_trend], [to_level, 1.0 - to_level]];
        let mu = [self.level_probability, 1.0 - self.level_probability];
        let mut mixed = [Gaussian::default(); 2];
        let mut predicted_mu = [0.0; 2];
        for (j, out) in mixed.iter_mut().enumerate() {
            let weights = [mu[0] * pi[0][j], mu[1] * pi[1][j]];
            let cj = weights[0] + weights[1];
            predicted_mu[j] = cj;
            let w = [weights[0] / cj, weights[1] / cj];
            // The trend model mixes the level model in with its own slope
            // (module docs); the level model has none to take.
            let sources = if j == 1 {
                let [level, trend] = self.modes;
                [level.with_slope_of(&trend), trend]
            } else {
                self.modes
            };
            let x = [
                w[0] * sources[0].x[0] + w[1] * sources[1].x[0],
                w[0] * sources[0].x[1] + w[1] * sources[1].x[1],
            ];
            let mut p = [0.0; 3];
            for (wi, g) in w.iter().zip(&sources) {
                let d = [g.x[0] - x[0], g.x[1] - x[1]];
                p[0] += wi * (g.p[0] + d[0] * d[0]);
                p[1] += wi * (g.p[1] + d[0] * d[1]);
                p[2] += wi * (g.p[2] + d[1] * d[1]);
            }
            *out = Gaussian { x, p };
        }
        (mixed, predicted_mu)
    }

    /// One block: mean `m` over `block_s` s, measurement variance `r`.
    pub fn update(&mut self, m: f64, r: f64, block_s: f64, tuning: &TrackerTuning) {
        if !(m.is_finite() && r.is_finite() && r > 0.0) {
            return;
        }
        let t = block_s;
        let c = -(0.5 * t + tuning.lag_s);
        if !self.started {
            self.start_at(m, r, -c, tuning);
            return;
        }
        let (mut mixed, predicted_mu) = self.mixed(t, tuning);
        predict(&mut mixed, t, tuning);
        // Update and likelihoods (IMM steps 3–4).
        let mut likelihood = [0.0; 2];
        let mut surprise = f64::INFINITY;
        for (g, lk) in mixed.iter_mut().zip(&mut likelihood) {
            let (nu, s) = g.update(m, c, r);
            let normalised = nu * nu / s;
            surprise = surprise.min(normalised);
            *lk = (-0.5 * normalised).exp() / s.sqrt();
        }
        // A step: neither model predicted this block.
        if surprise > tuning.restart_sigma * tuning.restart_sigma {
            self.start_at(m, r, -c, tuning);
            return;
        }
        let a = predicted_mu[0] * likelihood[0];
        let b = predicted_mu[1] * likelihood[1];
        let total = a + b;
        // Both likelihoods underflowing means both models are far off:
        // keep the predicted probabilities.
        self.level_probability = if total > 0.0 && total.is_finite() {
            (a / total).clamp(1e-6, 1.0 - 1e-6)
        } else {
            predicted_mu[0]
        };
        self.modes = mixed;
        self.one_block = false;
    }
}

/// Each model's prediction over a block of `t` s (IMM step 2): the level
/// held with its random walk, the trend carried with its acceleration.
fn predict(mixed: &mut [Gaussian; 2], t: f64, tuning: &TrackerTuning) {
    let [l, tr] = mixed;
    l.x = [l.x[0], 0.0];
    l.p = [l.p[0] + tuning.level_rate * t, 0.0, 0.0];
    let q = tuning.acceleration_rate;
    let [p11, p12, p22] = tr.p;
    tr.x = [tr.x[0] + t * tr.x[1], tr.x[1]];
    tr.p = [
        p11 + 2.0 * t * p12 + t * t * p22 + q * t * t * t / 3.0,
        p12 + t * p22 + q * t * t / 2.0,
        p22 + q * t,
    ];
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_noise::normals;

    fn tuning() -> TrackerTuning {
        TrackerTuning {
            level_rate: 1e-6,
            acceleration_rate: 1e-4 * 27.0,
            to_trend_per_s: 0.2,
            to_level_per_s: 2.0,
            restart_sigma: 5.0,
            lag_s: 0.0,
        }
    }

    /// A steady level under noise: the error shrinks like an average and
    /// the reported standard error covers it.
    #[test]
    fn a_steady_level_is_averaged() {
        let mut t = Tracker::default();
        let mut noise = normals(1);
        let (sigma, truth) = (0.05, 0.2);
        let mut sq = 0.0;
        let mut covered = 0;
        for i in 0..1000 {
            t.update(
                truth + sigma * noise.next().unwrap_or(0.0),
                sigma * sigma,
                0.01,
                &tuning(),
            );
            if i >= 500 {
                let (level, _, var) = t.estimate();
                sq += (level - truth).powi(2);
                covered += usize::from((level - truth).abs() <= 3.0 * var.sqrt());
            }
        }
        let rms = (sq / 500.0).sqrt();
        assert!(rms < 0.2 * sigma, "RMS {rms}");
        assert!(covered >= 450, "3σ covered {covered} of 500");
    }

    /// A sine without noise is followed without lag.
    #[test]
    fn a_sine_is_followed_without_lag() {
        let mut t = Tracker::default();
        let f = |s: f64| 0.2 * (s * std::f64::consts::FRAC_PI_4).sin();
        let mut worst: f64 = 0.0;
        for i in 0..800 {
            let end = (i + 1) as f64 * 0.01;
            // Block mean of the sine over the block.
            let m = (0..10)
                .map(|j| f(end - 0.01 + (j as f64 + 0.5) * 0.001))
                .sum::<f64>()
                / 10.0;
            t.update(m, 1e-12, 0.01, &tuning());
            if i > 100 {
                worst = worst.max((t.estimate().0 - f(end)).abs());
            }
        }
        assert!(worst < 2e-4, "worst {worst}");
    }

    #[test]
    fn a_step_restarts_at_the_new_level() {
        let mut t = Tracker::default();
        for _ in 0..100 {
            t.update(0.0, 1e-4, 0.01, &tuning());
        }
        assert!(!t.rests_on_one_block());
        t.update(1.0, 1e-4, 0.01, &tuning());
        assert!((t.estimate().0 - 1.0).abs() < 1e-9);
        // The restart's estimate is that block alone, until the next.
        assert!(t.rests_on_one_block());
        t.update(1.0, 1e-4, 0.01, &tuning());
        assert!(!t.rests_on_one_block());
        t.restart();
        assert!(!t.rests_on_one_block());
    }

    /// A ramp under noise far above its change per block (a sensor drifting
    /// at 50 Hz under heavy noise): the trend model follows it, and the
    /// reported standard error covers the error. Mixing the level model's
    /// absent slope in as a certain 0 reset the trend model's slope at
    /// every block while the level model led, so the estimate lagged by
    /// seconds and jumped at each restart.
    #[test]
    fn a_ramp_under_heavy_noise_is_followed() {
        let mut t = Tracker::default();
        let mut noise = normals(3);
        let (sigma, slope, block) = (1.5, 0.15, 0.02);
        let (mut sq, mut n, mut covered) = (0.0, 0u32, 0u32);
        for i in 0..3000 {
            let end = (i + 1) as f64 * block;
            let mid = slope * (end - 0.5 * block);
            t.update(
                mid + sigma * noise.next().unwrap_or(0.0),
                sigma * sigma,
                block,
                &tuning(),
            );
            if end > 20.0 {
                let (level, _, var) = t.estimate();
                let error = level - slope * end;
                sq += error * error;
                n += 1;
                covered += u32::from(error.abs() <= 3.0 * var.sqrt());
            }
        }
        let rms = (sq / f64::from(n)).sqrt();
        let share = f64::from(covered) / f64::from(n);
        assert!(rms < 0.2 * sigma, "RMS {rms}");
        assert!(share >= 0.9, "3σ covered {share}");
    }
}
