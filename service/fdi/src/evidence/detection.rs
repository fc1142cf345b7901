//! The residuals' sequential tests (`sequential.rs`) at each block's close,
//! the thresholds and detectable sizes they give, and the noise they are
//! read against.

use super::{
    Evidence, EvidenceDesign, FAST_DRIFT_SIGMA, MIDDLE_TEST_GAP, MODELS, NOISE_FREE_FLOOR, PerKind,
};
use crate::isolation::{FaultKind, RESIDUALS};
use crate::sequential::Cusum;

impl Evidence {
    /// The smallest fault of each kind detected and isolated within
    /// `detection.detectable_within_s` at the measured noise: the tests'
    /// reach (at each block's close) and [`Self::isolable_sizes`] (read
    /// here, from the state that close left: status queries read it, the
    /// step does not).
    pub fn detectable(&self, d: &EvidenceDesign) -> PerKind {
        let t = self.last_duration_s;
        if t <= 0.0 {
            return self.detectable;
        }
        let current = self.last_means[1];
        let isolable = self.isolable_sizes(d, t, d.detectable_within_s / t, current);
        [0, 1, 2].map(|j| self.detectable[j].max(isolable[j]))
    }

    /// Each residual's statistic relative to its threshold (≥ 1: flagged),
    /// of its tests the highest (read by status queries, not per block).
    pub fn levels(&self) -> [f64; RESIDUALS] {
        self.cusum
            .each_ref()
            .map(|tests| tests.iter().map(Cusum::level).fold(0.0, f64::max))
    }

    /// Each flagged residual's progress towards its release (0–1; 0 when
    /// not flagged): of its flagged tests, the one furthest from release.
    pub fn release_levels(&self) -> [f64; RESIDUALS] {
        self.cusum.each_ref().map(|tests| {
            tests
                .iter()
                .filter(|c| c.flagged())
                .map(Cusum::release_level)
                .reduce(f64::min)
                .unwrap_or(0.0)
        })
    }

    /// The steady DO residual |q/K_D| of the smallest detectable shift of
    /// each residual's innovation, for comparison with r₁, r₂ (A, rad/s).
    pub fn thresholds(&self) -> [f64; RESIDUALS] {
        self.thresholds
    }

    /// The variance of one interval's innovation of model `m` for an
    /// interval of `h_ns` (white-noise reading of the measured density;
    /// infinite before a first third of the warm-up).
    pub fn per_sample_variance(&self, m: usize, h_ns: i64) -> f64 {
        if !self.noise_known(m) || h_ns <= 0 {
            return f64::INFINITY;
        }
        let s = self.noise[m].sigma(h_ns as f64 * 1e-9);
        s * s
    }

    /// σ of a block mean of model `m` over `block_s`, floored as the tests
    /// floor a residual's (noise-free data); infinite before a first third
    /// of the warm-up.
    pub fn block_sigma(&self, d: &EvidenceDesign, m: usize, block_s: f64) -> f64 {
        if !self.noise_known(m) || block_s <= 0.0 {
            return f64::INFINITY;
        }
        let floor = d
            .residual_model
            .iter()
            .zip(&d.reference)
            .filter(|&(&model, _)| model == m)
            .map(|(_, &reference)| NOISE_FREE_FLOOR * reference)
            .fold(0.0, f64::max);
        self.noise[m].sigma(block_s).max(floor)
    }

    /// Whether model `m`'s noise has been measured over a first third of
    /// the warm-up.
    pub(super) fn noise_known(&self, m: usize) -> bool {
        self.noise[m].has_terms(crate::sequential::MIN_WARMUP_BLOCKS / 3)
    }

    /// The residuals' sequential tests and the detectable sizes.
    pub(super) fn test(
        &mut self,
        d: &EvidenceDesign,
        t: f64,
        mean: &[f64; MODELS],
        current: f64,
        sensor: &[f64; MODELS],
    ) {
        // Noise-free data has σ = 0: the test is then held to resolving
        // NOISE_FREE_FLOOR of the smallest fault in a block, which keeps its
        // arithmetic finite.
        let mut sigma = [0.0; RESIDUALS];
        let mut drifts = [(0.0, None, 0.0); RESIDUALS];
        // The one-sided tests (two residuals, two signs, two or three
        // drifts) share the hourly false-alarm budget.
        let mut tests = 0u8;
        for i in 0..RESIDUALS {
            sigma[i] = self.noise[d.residual_model[i]]
                .sigma_bound(t, d.memory_s / t)
                .max(NOISE_FREE_FLOOR * d.reference[i])
                .max(1e-300);
            let k = d.reference[i] / sigma[i];
            let fast_k = k.max(FAST_DRIFT_SIGMA);
            // A flagged middle test runs on until it releases.
            let middle = (fast_k >= MIDDLE_TEST_GAP * k || self.cusum[i][1].flagged())
                .then(|| (k * fast_k).sqrt());
            tests += if middle.is_some() { 6 } else { 4 };
            drifts[i] = (k, middle, fast_k);
        }
        if tests != self.budget_tests {
            self.budget_tests = tests;
            for c in self.cusum.iter_mut().flatten() {
                c.invalidate();
            }
        }
        let arl = f64::from(tests) * (3600.0 / t) / d.false_alarms_per_hour;
        let blocks_within = d.detectable_within_s / t;
        let mut detectable = [0.0f64; 3];
        self.surprise = 0.0;
        for (i, &(k, middle_k, fast_k)) in drifts.iter().enumerate() {
            let m = d.residual_model[i];
            let density = sigma[i] * sigma[i] * t;
            let [slow, middle, fast] = &mut self.cusum[i];
            if self.established && self.fresh[m] {
                let s = mean[m] / sigma[i];
                self.surprise = self.surprise.max(s.abs());
                slow.update(s, k, density, arl);
                fast.update(s, fast_k, density, arl);
                match middle_k {
                    Some(middle_k) => _ = middle.update(s, middle_k, density, arl),
                    None => middle.reset(),
                }
            }
            // Any test flags: the smallest of their shifts. Under noise far
            // above the smallest fault the slow test's threshold grows as
            // σ/k, so its shift as σ².
            let mut shift = slow
                .detectable_shift(k, blocks_within)
                .min(fast.detectable_shift(fast_k, blocks_within));
            if let Some(middle_k) = middle_k.filter(|_| middle.solved()) {
                shift = shift.min(middle.detectable_shift(middle_k, blocks_within));
            }
            let shift = shift * sigma[i];
            self.thresholds[i] = shift / d.diagnostic_gain_per_s;
            let signature = Self::kind_signatures(d, m, current, sensor[m]);
            for (j, s) in signature.iter().enumerate() {
                if s.abs() > 1e-12 {
                    // Isolation needs every residual of the kind's column.
                    detectable[j] = detectable[j].max(shift / s.abs());
                }
            }
        }
        self.detectable = [0, 1, 2].map(|j| detectable[j].max(d.min_size[j]));
        for (flag, tests) in self.flags.iter_mut().zip(&self.cusum) {
            *flag = tests.iter().any(Cusum::flagged);
        }
    }

    /// The smallest size of each kind isolated within `blocks_within`
    /// blocks of `t` s, by the credibility rule (module docs): a size
    /// beyond 3 standard errors of its tracker, a torque beyond
    /// 4√(s_T² + g² s_ω²) of g ω̂ = 0 and a resistance whose ω̂ on SO3 puts
    /// g ω̂ beyond 5√(…) of T̂ = 0 (the sensor's explanation ruled out
    /// both ways), with the trackers' errors after the half of the window
    /// that detection leaves. `current` is the block's mean current, A (R̃'s
    /// scale).
    pub(super) fn isolable_sizes(
        &self,
        d: &EvidenceDesign,
        t: f64,
        blocks_within: f64,
        current: f64,
    ) -> PerKind {
        let sensor = &self.sensor_signature;
        let torque = FaultKind::Torque.column();
        let resistance = FaultKind::Resistance.column();
        let speed = FaultKind::SpeedSensor.column();
        let blocks = (0.5 * blocks_within).max(1.0);
        // Each tracker's variance after `blocks` blocks of what `track` feeds it.
        let variance = |k: usize| {
            if !self.noise_known(d.kind_model[k]) {
                return 0.0;
            }
            self.size_block_variance(d, k, t, current) / blocks
        };
        let v = [0, 1, 2].map(variance);
        let g = Self::torque_per_sensor_error(d, sensor);
        let mut sizes = v.map(|v| 3.0 * v.sqrt());
        let apart = (v[torque] + g * g * v[speed]).sqrt();
        sizes[torque] = sizes[torque].max(4.0 * apart);
        // A resistance fault moves SO3's ω̂ by R̃ σ_R/σ_ω on its model; the
        // sensor is ruled out once SO2 does not see g ω̂: |g ω̂| > 5 apart.
        let m = d.kind_model[speed];
        let sig = Self::kind_signatures(d, m, current, sensor[m]);
        if sig[resistance] != 0.0 && g != 0.0 {
            let per_ohm = (g * sig[resistance] / sig[speed]).abs();
            sizes[resistance] = sizes[resistance].max(5.0 * apart / per_ohm);
        }
        sizes
    }

    /// The variance of one block mean of kind `k`'s size over `span` s at
    /// the measured noise (R̃'s scaled by the block's mean `current`, A):
    /// what its tracker is fed.
    pub(super) fn size_block_variance(
        &self,
        d: &EvidenceDesign,
        k: usize,
        span: f64,
        current: f64,
    ) -> f64 {
        let mut scale = d.estimate_scale[k].abs();
        if k == FaultKind::Resistance.column() {
            scale /= current.abs().max(1e-9);
        }
        (scale * self.noise[d.kind_model[k]].sigma(span)).powi(2)
    }
}
