//! The evidence of one bank: block means of the models' innovations and of
//! the sliding mode observers' scaled injections, the residuals' noise and
//! sequential tests (`sequential.rs`), the size trackers
//! (`tracking.rs`), and from them the flags, the credibility of each
//! fault kind and the detectable sizes.
//!
//! # Credibility of a kind
//!
//! The syndrome pattern says which kinds are possible; the identified sizes
//! say which one the data support. A speed-sensor error ω̃ acts on both
//! models: on model (18) it looks like a torque M̃ = g·ω̃ with
//! g = −(kv + ∂M/∂ω) at the operating point (the signature of D_s on (18)
//! scaled as (23)). So, with T̂, R̂, ω̂ the tracked sizes and s their
//! standard errors,
//!
//! ```text
//! sensor explains  ⇔  |T̂ − g ω̂| ≤ 4 √(s_T² + g² s_ω²) + 0.2 |g ω̂|
//! credible(kind)   ⇔  |size| ≥ max(3 s, min/2)  and
//!                     (sensor explains) for the sensor, (not) for the others,
//!                     and the size rests on more than one block,
//! ```
//!
//! where `min` is the kind's smallest fault (`detection.min_*`). A pattern
//! is isolated as a kind only when that kind is credible
//! ([`crate::isolation`]): a small sensor error that has so far flagged only
//! r₁ is not called a resistance fault of 10⁻⁵ Ω, and a flag on r₁ from
//! noise on top of a torque fault does not make it a sensor error. A size
//! whose tracker restarted at the last block (a step) is one block's mean:
//! a speed-sensor error that ends is a step of the measured speed, and its
//! impulse through the mechanical model is a one-block torque several
//! times the fault's, which the sensor's slower tracker does not explain.

use crate::isolation::{DiagnosisState, FaultKind, FaultSet, RESIDUALS, SizeEvidence};
use crate::model::ThrusterParams;
use crate::sequential::{Cusum, NoiseEstimate};
use crate::tracking::{Tracker, TrackerTuning};

/// Reference drift of the second CUSUM of each residual, in standard
/// deviations of a block mean: a shift of twice this is caught in a block
/// or two however small the smallest fault's drift is.
const FAST_DRIFT_SIGMA: f64 = 3.0;

/// A residual also runs a middle CUSUM, with the geometric mean of the slow
/// and fast drifts, where the fast drift is at least this many times the
/// slow one: under noise far above the smallest fault, a fault between the
/// two tests' reach would otherwise wait for the slow test's threshold
/// (σ/k standard deviations, minutes).
const MIDDLE_TEST_GAP: f64 = 9.0;

/// A residual's block σ is never taken below this fraction of its
/// reference (half the smallest fault's innovation): noise-free data.
const NOISE_FREE_FLOOR: f64 = 1e-3;

/// Models of the bank (lanes of the innovation).
pub(crate) const MODELS: usize = 3;

/// What the evidence needs of one reduced model: z = R* y and the
/// sensitivity of its innovation to a speed-sensor error, −J*D_s − C*∂Ψ/∂ω.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ModelSignature {
    pub r_star: [f64; 2],
    pub j_ds: f64,
    pub c_star: f64,
    /// The innovation of 1 N·m of shaft torque, −r*₁/J (read every block).
    pub per_torque: f64,
}

/// Everything about the evidence that follows from the design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EvidenceDesign {
    pub params: ThrusterParams,
    pub block_ns: i64,
    /// The model of each residual: r₁ (17), r₂ (18).
    pub residual_model: [usize; RESIDUALS],
    /// The model of each sliding mode observer, in [`FaultKind`] order.
    pub kind_model: [usize; 3],
    pub signatures: [ModelSignature; MODELS],
    /// Half the innovation of the smallest fault on each residual.
    pub reference: [f64; RESIDUALS],
    /// The smallest fault of each kind, in its unit.
    pub min_size: [f64; 3],
    /// From v_eq − Ke to the size of each kind (resistance: before ÷ I).
    pub estimate_scale: [f64; 3],
    pub tuning: [TrackerTuning; 3],
    pub false_alarms_per_hour: f64,
    /// K_D of (19), 1/s: a steady innovation q gives the residual q/K_D.
    pub diagnostic_gain_per_s: f64,
    pub warmup_ns: i64,
    pub memory_s: f64,
    pub detectable_within_s: f64,
}

/// Sizes of the three fault kinds, in [`FaultKind`] order (N·m, Ω, rad/s).
pub type PerKind = [f64; 3];

/// Sums of one block.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Block {
    duration_ns: i64,
    innovation: [f64; MODELS],
    /// Time each model's innovation was counted over the block, s.
    innovation_s: [f64; MODELS],
    size: PerKind,
    /// Time each size was defined over the block (only R̃ can be undefined).
    size_s: PerKind,
    speed: f64,
    current: f64,
    eta: f64,
    /// The input path's regressor a·Δu of each residual's model times h,
    /// over the intervals its innovation was counted (the commissioning
    /// learner fits λ with it).
    input_path: [f64; RESIDUALS],
    /// r₁'s model's innovation weight of the current times the steady
    /// current's change, over the intervals its innovation was counted: h
    /// times the regressor of an inductance error (the bank's fit).
    current_path: f64,
}

/// The innovations of the two residuals' models as the sizes of the kinds
/// on them say (q₁ from R̃ on (17), q₂ from M̃ on (18)), at one block.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Snapshot {
    t_ns: i64,
    /// The isolated kind when it was taken (None: no snapshot).
    kind: Option<FaultKind>,
    q: [f64; RESIDUALS],
    slope: [f64; RESIDUALS],
    variance: [f64; RESIDUALS],
}

/// The evidence state of one bank.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Evidence {
    block: Block,
    /// Block means of the last closed block, per model: what a hole's
    /// interval is given instead of its own innovation.
    pub last_innovation: [f64; MODELS],
    noise: [NoiseEstimate; MODELS],
    /// Per residual: the CUSUM of the smallest fault, a middle one (only
    /// where the noise opens a gap, [`MIDDLE_TEST_GAP`]), and one of a large
    /// shift ([`FAST_DRIFT_SIGMA`]) that sees a large fault in a block.
    cusum: [[Cusum; 3]; RESIDUALS],
    /// Whether any test of each residual is flagged (they change only at a
    /// block's close or a restart; the step reads them at every sample).
    flags: [bool; RESIDUALS],
    /// The one-sided tests the false-alarm budget was last shared by (8,
    /// 10 or 12): a change re-solves every threshold. Otherwise thresholds
    /// follow the noise only, not each block's length (jittered blocks).
    budget_tests: u8,
    trackers: [Tracker; 3],
    /// Tracked (level, slope) per kind at `tracked_at_ns`, and variance.
    level: PerKind,
    slope: PerKind,
    variance: PerKind,
    tracked_at_ns: i64,
    /// Sample time of the first block of the noise warm-up.
    warmup_from_ns: Option<i64>,
    established: bool,
    /// What the sizes say for the isolation logic: each kind's credibility
    /// alone (module docs) and the two-fault evidence.
    sizes: SizeEvidence,
    /// The isolated single kind (set by the bank), whose snapshots the
    /// two-fault logic compares against.
    pub isolated: Option<FaultKind>,
    /// Recent and older snapshot of the residual models' innovations taken
    /// while the isolated kind fitted the data alone (every 8 blocks).
    snapshots: [Snapshot; 2],
    /// Each residual model's innovation per unit of each kind at the last
    /// tracked block (tangent for the sensor).
    residual_signature: [PerKind; RESIDUALS],
    /// g of the module docs at the last block: the torque SO2 sees of a
    /// speed-sensor error of 1 rad/s, N·m.
    sensor_gain: f64,
    /// Each model's innovation per rad/s of speed-sensor error, refreshed
    /// every block while tracking, every 16 blocks otherwise.
    sensor_signature: [f64; MODELS],
    blocks: u32,
    /// A fault episode is in progress (set by the bank): the sizes are
    /// tracked while it lasts or a residual is flagged, and the trackers
    /// rest (restarted, sizes 0) while the thruster is quiet.
    pub in_episode: bool,
    /// Resistance is the isolated kind (before isolation: a credible one)
    /// and its tracker runs: its tracked rate drifts the current's forcing
    /// in (18)'s path (module docs of `discrete`).
    resistance_moves: bool,
    /// The bank is learning its baseline (set by the bank): the noise is
    /// measured whatever the flags say.
    pub commissioning: bool,
    /// Per-sample outputs, computed at the block's close.
    standard_error: PerKind,
    /// ω̃ fused with SO2's g ω̃ (level, slope, standard error).
    fused_speed: [f64; 3],
    /// Whether each model's innovation was counted over most of the last block.
    fresh: [bool; MODELS],
    /// The largest |block mean| of the residuals in the last block, in σ.
    surprise: f64,
    detectable: PerKind,
    thresholds: [f64; RESIDUALS],
    /// The last closed block's means of ω, I, η, its duration (s) and end
    /// time (ns), for commissioning.
    last_means: [f64; 3],
    /// The last closed block's means of the residuals' models' input path
    /// regressors.
    last_input_path: [f64; RESIDUALS],
    /// The last closed block's mean of r₁'s inductance regressor, in the
    /// innovation's unit.
    last_current_path: f64,
    /// r₁'s model's innovation per unit of that regressor (set by the
    /// bank's fit): what an inductance off its model adds to the innovation,
    /// removed from every interval's before the observers and the tests.
    pub inductance_fit: f64,
    last_duration_s: f64,
    last_close_ns: i64,
    /// Changes at every close and restart: what [`Self::sizes_at`] reads.
    revision: u64,
}

impl Evidence {
    /// The resistance's tracked rate, Ω/s, while it is the isolated kind
    /// (before isolation: a credible one) with its tracker running, else
    /// 0: the drift of the current's forcing in (18)'s path (module docs
    /// of `discrete`).
    #[inline]
    pub fn resistance_rate(&self) -> f64 {
        if !self.resistance_moves {
            return 0.0;
        }
        self.slope[FaultKind::Resistance.column()]
    }

    /// The last closed block's means for the commissioning learner.
    pub fn block_means(&self, d: &EvidenceDesign) -> crate::commissioning::BlockMeans {
        let [r1, r2] = d.residual_model;
        let [speed, current, eta] = self.last_means;
        crate::commissioning::BlockMeans {
            center_ns: self.last_close_ns - (0.5e9 * self.last_duration_s) as i64,
            innovation: [self.last_innovation[r1], self.last_innovation[r2]],
            fresh: [self.fresh[r1], self.fresh[r2]],
            speed,
            current,
            eta,
            input_path: self.last_input_path,
            duration_s: self.last_duration_s,
        }
    }

    /// The last closed block's means of r₁'s model's innovation before the
    /// inductance correction, and of its inductance regressor.
    pub fn inductance_evidence(&self, d: &EvidenceDesign) -> (f64, f64) {
        let x = self.last_current_path;
        let m = d.residual_model[0];
        (self.last_innovation[m] + self.inductance_fit * x, x)
    }

    /// The residual flags.
    #[inline]
    pub fn flags(&self) -> [bool; RESIDUALS] {
        self.flags
    }

    /// What the identified sizes say for the isolation logic: which kinds
    /// are credible alone (module docs), and the two-fault evidence.
    #[inline]
    pub fn sizes(&self) -> &SizeEvidence {
        &self.sizes
    }

    /// The largest |block mean| of the residuals in the last block, in
    /// standard deviations (0 before the noise is known).
    pub fn surprise(&self) -> f64 {
        self.surprise
    }

    /// Whether the noise is known and the tests decide.
    #[inline]
    pub fn established(&self) -> bool {
        self.established
    }

    /// Whether the noise is being measured afresh: before it is
    /// established, or while a carried estimate stands in ([`Self::renewed`]).
    pub fn warming(&self) -> bool {
        !self.established || self.noise.iter().any(NoiseEstimate::has_prior)
    }

    /// The evidence of a newly adopted baseline: everything starts afresh,
    /// the noise with a new warm-up, but once this state's noise was
    /// established its upper bound stands in until the fresh one is
    /// ([`NoiseEstimate::carried`]), and the tests decide from the first
    /// block. A fault that ends commissioning is then not left untested
    /// through the warm-up; σ measured on the datasheet's model is larger
    /// where its mismatch moved the innovations, so the stand-in errs on
    /// the side of fewer alarms.
    pub fn renewed(&self, d: &EvidenceDesign) -> Self {
        let mut renewed = Self::default();
        if self.established && self.last_duration_s > 0.0 {
            let memory_blocks = d.memory_s / self.last_duration_s;
            renewed.noise = self.noise.map(|n| n.carried(memory_blocks));
            renewed.established = true;
            // What they were until the first block's close re-solves them.
            renewed.thresholds = self.thresholds;
            renewed.detectable = self.detectable(d);
        }
        renewed.restart();
        renewed
    }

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
    fn noise_known(&self, m: usize) -> bool {
        self.noise[m].has_terms(crate::sequential::MIN_WARMUP_BLOCKS / 3)
    }

    /// The last closed block's duration, s.
    pub fn last_duration_s(&self) -> f64 {
        self.last_duration_s
    }

    /// Changes whenever what [`Self::sizes_at`] reads changes.
    #[inline]
    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Whether [`Self::sizes_at`] moves with time (a slope is tracked):
    /// otherwise it gives the same sizes until the next revision.
    #[inline]
    pub fn extrapolates(&self) -> bool {
        self.slope != [0.0; 3] || self.fused_speed[1] != 0.0
    }

    /// Sizes and standard errors at `t_ns` (extrapolated along the slope).
    ///
    /// With `sensor_isolated`, the speed-sensor error is the one fault, and
    /// SO2's injection measures it too (as g ω̃, module docs): the two
    /// estimates of ω̃, from SO3 and from SO2, are combined by their inverse
    /// variances. Otherwise SO2's injection is a torque and ω̃ is SO3's alone.
    ///
    /// With two kinds isolated, those two are solved jointly from both
    /// residuals' innovations ([`Self::pair_solution`]).
    #[inline]
    pub fn sizes_at(
        &self,
        d: &EvidenceDesign,
        t_ns: i64,
        state: DiagnosisState,
    ) -> (PerKind, PerKind) {
        let dt = (t_ns - self.tracked_at_ns) as f64 * 1e-9;
        let mut size = self.level;
        for (s, slope) in size.iter_mut().zip(&self.slope) {
            *s += slope * dt;
        }
        let mut error = self.standard_error;
        match state {
            DiagnosisState::Isolated(FaultKind::SpeedSensor) => {
                let [level, slope, se] = self.fused_speed;
                size[2] = level + slope * dt;
                error[2] = se;
            }
            DiagnosisState::Multiple(set) => {
                if let Some(excluded) = FaultKind::ALL.into_iter().find(|&k| !set.contains(k)) {
                    let from_sensor = !set.contains(FaultKind::Resistance);
                    let (q, variance) = self.residual_innovations(d, &size, from_sensor);
                    if let Some((members, value, se)) = self.pair_solution(excluded, q, variance) {
                        for ((k, v), e) in members.into_iter().zip(value).zip(se) {
                            size[k.column()] = v;
                            error[k.column()] = e;
                        }
                    }
                }
            }
            _ => {}
        }
        (size, error)
    }

    /// q₁ and q₂, the innovations of the residuals' models (17), (18), as
    /// the sizes of the kinds on them say (q₂ from M̃ on (18); q₁ from R̃ on
    /// (17), or from ω̃ when `q1_from_sensor` and SO3 runs on (17) too),
    /// with their variances.
    fn residual_innovations(
        &self,
        d: &EvidenceDesign,
        size: &PerKind,
        q1_from_sensor: bool,
    ) -> ([f64; RESIDUALS], [f64; RESIDUALS]) {
        let sig = &self.residual_signature;
        let speed = FaultKind::SpeedSensor.column();
        let first = if q1_from_sensor && d.kind_model[speed] == d.residual_model[0] {
            speed
        } else {
            FaultKind::Resistance.column()
        };
        let t = FaultKind::Torque.column();
        (
            [size[first] * sig[0][first], size[t] * sig[1][t]],
            [
                self.variance[first] * sig[0][first] * sig[0][first],
                self.variance[t] * sig[1][t] * sig[1][t],
            ],
        )
    }

    /// The pair of kinds without `excluded` solved from q₁, q₂:
    /// Σ_k σ_ik θ_k = q_i for the two members k, with σ_ik the innovation of
    /// one unit of kind k on residual i's model. Returns the members, their
    /// sizes and standard errors; None when the two signatures are
    /// (nearly) parallel and the pair is not determined.
    fn pair_solution(
        &self,
        excluded: FaultKind,
        q: [f64; RESIDUALS],
        variance: [f64; RESIDUALS],
    ) -> Option<([FaultKind; 2], [f64; 2], [f64; 2])> {
        let mut members = FaultKind::ALL.into_iter().filter(|&k| k != excluded);
        let (a, b) = (members.next()?, members.next()?);
        let sig = &self.residual_signature;
        let m = [
            [sig[0][a.column()], sig[0][b.column()]],
            [sig[1][a.column()], sig[1][b.column()]],
        ];
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let scale = (m[0][0] * m[1][1]).abs() + (m[0][1] * m[1][0]).abs();
        if det.is_nan() || det.abs() <= 1e-9 * scale {
            return None;
        }
        // M⁻¹ = [[m11, −m01], [−m10, m00]] / det.
        let inv = [
            [m[1][1] / det, -m[0][1] / det],
            [-m[1][0] / det, m[0][0] / det],
        ];
        let value = inv.map(|row| row[0] * q[0] + row[1] * q[1]);
        let se =
            inv.map(|row| (row[0] * row[0] * variance[0] + row[1] * row[1] * variance[1]).sqrt());
        Some(([a, b], value, se))
    }

    /// The per-sample outputs of the block just closed.
    fn publish(&mut self) {
        self.standard_error = self.variance.map(f64::sqrt);
        let speed = FaultKind::SpeedSensor.column();
        let torque = FaultKind::Torque.column();
        self.fused_speed = [
            self.level[speed],
            self.slope[speed],
            self.standard_error[speed],
        ];
        let g = self.sensor_gain;
        let variance = self.variance;
        if g.abs() > 0.0 && variance[torque].is_finite() && variance[speed].is_finite() {
            let from_torque = self.level[torque] / g;
            let var_torque = variance[torque] / (g * g);
            // Only two estimates that agree are one measurement (a step of
            // ω̃ is an impulse in SO2's injection for a block).
            if (from_torque - self.level[speed]).powi(2) <= 16.0 * (var_torque + variance[speed]) {
                let w = var_torque / (var_torque + variance[speed]);
                self.fused_speed = [
                    w * self.level[speed] + (1.0 - w) * from_torque,
                    w * self.slope[speed] + (1.0 - w) * self.slope[torque] / g,
                    (w * variance[speed]).sqrt(),
                ];
            }
        }
    }

    /// Stops the trackers while the thruster is quiet.
    fn rest_trackers(&mut self) {
        for t in &mut self.trackers {
            t.restart();
        }
        self.level = [0.0; 3];
        self.slope = [0.0; 3];
        self.variance = [f64::INFINITY; 3];
        self.sizes = SizeEvidence::default();
        self.snapshots = [Snapshot::default(); 2];
    }

    /// Forgets the block in progress and restarts the tests and trackers
    /// (a re-initialisation); the noise estimate is kept.
    pub fn restart(&mut self) {
        self.revision = self.revision.wrapping_add(1);
        self.block = Block::default();
        self.last_innovation = [0.0; MODELS];
        for n in &mut self.noise {
            n.break_sequence();
        }
        for c in self.cusum.iter_mut().flatten() {
            c.reset();
        }
        self.flags = [false; RESIDUALS];
        self.rest_trackers();
        self.publish();
    }

    /// Adds one interval of `h_ns`; `size` holds each kind's scaled
    /// injection (NaN where undefined: R̃ at |I| below the floor), and
    /// `input_path` the residuals' models' input path regressors a·Δu.
    /// Returns whether a block closed.
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub fn add(
        &mut self,
        d: &EvidenceDesign,
        t_ns: i64,
        h_ns: i64,
        innovation: &[f64; MODELS],
        size: &PerKind,
        y: [f64; 2],
        eta: f64,
        typical_h_ns: i64,
        counted: [bool; MODELS],
        input_path: [f64; RESIDUALS],
        current_path: f64,
    ) -> bool {
        let h = h_ns as f64 * 1e-9;
        let b = &mut self.block;
        b.duration_ns += h_ns;
        for (((sum, span), q), &c) in b
            .innovation
            .iter_mut()
            .zip(&mut b.innovation_s)
            .zip(innovation)
            .zip(&counted)
        {
            if c {
                *sum += q * h;
                *span += h;
            }
        }
        if counted[d.residual_model[0]] {
            b.current_path += current_path;
        }
        // Only R̃ can be undefined (|I| below the floor).
        for k in [0, 2] {
            b.size[k] += size[k] * h;
        }
        if size[1].is_finite() {
            b.size[1] += size[1] * h;
            b.size_s[1] += h;
        }
        b.speed += y[0] * h;
        b.current += y[1] * h;
        b.eta += eta * h;
        for ((sum, x), &m) in b
            .input_path
            .iter_mut()
            .zip(input_path)
            .zip(&d.residual_model)
        {
            if counted[m] {
                *sum += x * h;
            }
        }
        if b.duration_ns + typical_h_ns / 2 < d.block_ns {
            return false;
        }
        self.close(d, t_ns);
        true
    }

    fn close(&mut self, d: &EvidenceDesign, t_ns: i64) {
        self.revision = self.revision.wrapping_add(1);
        let block = std::mem::take(&mut self.block);
        let t = block.duration_ns as f64 * 1e-9;
        let inv = 1.0 / t;
        let r1 = d.residual_model[0];
        self.last_current_path = if block.innovation_s[r1] > 0.0 {
            block.current_path / block.innovation_s[r1]
        } else {
            0.0
        };
        let mean = [0, 1, 2].map(|m| {
            if block.innovation_s[m] > 0.0 {
                block.innovation[m] / block.innovation_s[m]
            } else {
                // No evidence this block: the last block's mean stands in.
                self.last_innovation[m]
            }
        });
        let fresh = block.innovation_s.map(|s| s > 0.5 * t);
        self.last_innovation = mean;
        let warmup_from = *self.warmup_from_ns.get_or_insert(t_ns);
        let warming = self.warming();
        let memory = d.memory_s / t;
        // One division for the three estimates (only read once established).
        let memory_weight = if warming { 0.0 } else { 1.0 / memory.max(1.0) };
        // The noise is kept current while the thruster is quiet only: a
        // fault's own movement would otherwise be learned as noise.
        // While commissioning the flags only say that the datasheet is off.
        let quiet = self.commissioning || !self.in_episode && !self.flags().iter().any(|&f| f);
        for ((n, &x), &f) in self.noise.iter_mut().zip(&mean).zip(&fresh) {
            if f && (quiet || warming) {
                n.push(x, t, memory_weight, warming);
            } else {
                n.break_sequence();
            }
        }
        self.fresh = fresh;
        if warming
            && t_ns.saturating_sub(warmup_from) >= d.warmup_ns
            && d.residual_model
                .iter()
                .chain(&d.kind_model)
                .all(|&m| self.noise[m].established())
        {
            self.established = true;
            for n in &mut self.noise {
                n.drop_prior();
            }
        }
        let speed = block.speed * inv;
        let current = block.current * inv;
        let eta = block.eta * inv;
        self.last_means = [speed, current, eta];
        self.last_input_path = [0, 1].map(|i| {
            let counted_s = block.innovation_s[d.residual_model[i]];
            if counted_s > 0.0 {
                block.input_path[i] / counted_s
            } else {
                0.0
            }
        });
        self.last_duration_s = t;
        self.last_close_ns = t_ns;
        let tracking = self.in_episode || self.flags().iter().any(|&f| f);
        if tracking || self.blocks % 16 == 0 {
            self.sensor_signature = self.sensor_signatures(d, speed, eta);
        }
        self.blocks = self.blocks.wrapping_add(1);
        let signature = self.sensor_signature;
        self.test(d, t, &mean, current, &signature);
        // The flags after this block decide whether the sizes matter.
        if self.in_episode || self.flags().iter().any(|&f| f) {
            let explains = self.track(d, t, &block, current, &signature);
            self.assess(d, t_ns, speed, current, eta, explains);
        } else if self.trackers.iter().any(Tracker::started) {
            self.rest_trackers();
        }
        self.tracked_at_ns = t_ns;
        let resistance = FaultKind::Resistance.column();
        let candidate = match self.isolated {
            Some(kind) => kind == FaultKind::Resistance,
            None => self.sizes.credible[resistance],
        };
        self.resistance_moves = candidate && self.trackers[resistance].started();
        self.publish();
    }

    /// −J*D_s − C*(Ψ(y₁) − Ψ(y₁ − ω̃))/ω̃ of every model at the block's
    /// operating point: the innovation per rad/s of a speed-sensor error
    /// ω̃, by the secant at the tracked ω̃ (the tangent while it is small).
    fn sensor_signatures(&self, d: &EvidenceDesign, speed: f64, eta: f64) -> [f64; MODELS] {
        let tracked = self.level[FaultKind::SpeedSensor.column()];
        let small = 1e-3 * (1.0 + speed.abs());
        let slope = if tracked.is_finite() && tracked.abs() > small {
            (d.params.load_torque(speed, eta) - d.params.load_torque(speed - tracked, eta))
                / tracked
        } else {
            d.params.load_slope(speed, eta)
        };
        d.signatures.map(|s| -s.j_ds - s.c_star * slope)
    }

    /// The innovation of one unit of each kind on model `m`.
    fn kind_signatures(d: &EvidenceDesign, m: usize, current: f64, sensor: f64) -> PerKind {
        let s = &d.signatures[m];
        let p = &d.params;
        [s.per_torque, -s.r_star[1] * current / p.lm, sensor]
    }

    /// The residuals' sequential tests and the detectable sizes.
    fn test(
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
    fn isolable_sizes(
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
    fn size_block_variance(&self, d: &EvidenceDesign, k: usize, span: f64, current: f64) -> f64 {
        let mut scale = d.estimate_scale[k].abs();
        if k == FaultKind::Resistance.column() {
            scale /= current.abs().max(1e-9);
        }
        (scale * self.noise[d.kind_model[k]].sigma(span)).powi(2)
    }

    /// g of the module docs: the torque SO2 sees of a speed-sensor error
    /// of 1 rad/s, N·m, for the models' sensor signatures `sensor`.
    fn torque_per_sensor_error(d: &EvidenceDesign, sensor: &[f64; MODELS]) -> f64 {
        let torque = FaultKind::Torque.column();
        d.estimate_scale[torque] * sensor[d.kind_model[torque]]
    }

    /// The size trackers and the kinds' credibility; returns whether the
    /// sensor alone explains SO2's torque (module docs).
    fn track(
        &mut self,
        d: &EvidenceDesign,
        t: f64,
        block: &Block,
        current: f64,
        sensor: &[f64; MODELS],
    ) -> bool {
        for k in 0..3 {
            let span = if k == FaultKind::Resistance.column() {
                block.size_s[k]
            } else {
                t
            };
            if span <= 0.0 {
                continue;
            }
            let r = self.size_block_variance(d, k, span, current).max(1e-300);
            let mean = block.size[k] / span;
            self.trackers[k].update(mean, r, t, &d.tuning[k]);
            let (level, slope, variance) = self.trackers[k].estimate();
            self.level[k] = level;
            self.slope[k] = slope;
            self.variance[k] = variance;
        }
        let torque = FaultKind::Torque.column();
        let speed = FaultKind::SpeedSensor.column();
        let g = Self::torque_per_sensor_error(d, sensor);
        self.sensor_gain = g;
        let se = self.variance.map(f64::sqrt);
        let predicted = g * self.level[speed];
        let explains = (self.level[torque] - predicted).abs()
            <= 4.0 * (se[torque].powi(2) + (g * se[speed]).powi(2)).sqrt() + 0.2 * predicted.abs();
        self.sizes.credible = [0, 1, 2].map(|k| {
            let size = self.level[k].abs();
            let large = size.is_finite()
                && se[k].is_finite()
                && size >= (3.0 * se[k]).max(0.5 * d.min_size[k]);
            let consistent = if k == speed { explains } else { !explains };
            large && consistent && !self.trackers[k].rests_on_one_block()
        });
        explains
    }

    /// The two-fault evidence of the block just tracked (module docs of
    /// [`crate::isolation`]): the misfit of each kind alone, what a change
    /// since the snapshot adds, the pairs' significant members.
    fn assess(
        &mut self,
        d: &EvidenceDesign,
        t_ns: i64,
        speed: f64,
        current: f64,
        eta: f64,
        explains: bool,
    ) {
        let slope = d.params.load_slope(speed, eta);
        for (i, sig) in self.residual_signature.iter_mut().enumerate() {
            let m = d.residual_model[i];
            let s = &d.signatures[m];
            *sig = Self::kind_signatures(d, m, current, -s.j_ds - s.c_star * slope);
        }
        let (q, variance) = self.residual_innovations(d, &self.level, false);
        let sig = self.residual_signature;
        // A residual's innovation is significant when it is 3 standard
        // errors and half the smallest fault of a kind it could come from.
        let significant = |i: usize, q: f64, variance: f64, except: usize| {
            let smallest = (0..3)
                .filter(|&k| k != except && sig[i][k] != 0.0)
                .map(|k| (sig[i][k] * d.min_size[k]).abs())
                .fold(f64::INFINITY, f64::min);
            q.is_finite() && q.abs() >= (3.0 * variance.sqrt()).max(0.5 * smallest)
        };
        let (torque, resistance, sensor) = (0, 1, 2);
        let flags = self.flags();
        let extra_torque = {
            let g = self.sensor_gain;
            (self.level[torque] - g * self.level[sensor]).abs() >= 0.5 * d.min_size[torque]
        };
        let q_large = [
            significant(0, q[0], variance[0], torque),
            significant(1, q[1], variance[1], resistance),
        ];
        let misfit = [
            flags[0] && q_large[0],
            flags[1] && q_large[1],
            !explains && extra_torque,
        ];
        let mut added = [FaultSet::EMPTY; 3];
        if let Some(kind) = self.isolated {
            let k = kind.column();
            if misfit[k] {
                added[k] = self.added_since_snapshot(d, kind, t_ns, q, variance);
            } else {
                let now = Snapshot {
                    t_ns,
                    kind: Some(kind),
                    q,
                    slope: self.residual_innovations(d, &self.slope, false).0,
                    variance,
                };
                if self.snapshots[0].kind != Some(kind) {
                    self.snapshots = [now; 2];
                } else if self.blocks % 8 == 0 {
                    self.snapshots = [now, self.snapshots[0]];
                }
            }
        }
        let pair_significant = FaultKind::ALL.map(|excluded| {
            let mut set = FaultSet::EMPTY;
            let from_sensor = excluded == FaultKind::Resistance;
            let (q, variance) = self.residual_innovations(d, &self.level, from_sensor);
            if let Some((members, value, se)) = self.pair_solution(excluded, q, variance) {
                for ((kind, v), e) in members.into_iter().zip(value).zip(se) {
                    let min = d.min_size[kind.column()];
                    if v.is_finite() && v.abs() >= (3.0 * e).max(0.5 * min) {
                        set = set.with(kind);
                    }
                }
            }
            set
        });
        self.sizes = SizeEvidence {
            credible: self.sizes.credible,
            misfit,
            added,
            pair_significant,
            several: !explains && extra_torque && q_large[0] && q_large[1],
        };
    }

    /// The kinds other than the isolated `kind` whose signature explains the
    /// change of q₁, q₂ since the older snapshot, `kind`'s own size held
    /// (extrapolated along its slope): Δq = q − σ_k θ_k,before must be
    /// σ_j φ for one φ, component by component within 4 standard errors
    /// (θ_k taken to 2 %) and 20 % of Δq (the sensor's signature is a
    /// tangent).
    fn added_since_snapshot(
        &self,
        d: &EvidenceDesign,
        kind: FaultKind,
        t_ns: i64,
        q: [f64; RESIDUALS],
        variance: [f64; RESIDUALS],
    ) -> FaultSet {
        let Some(before) = self.snapshots.iter().rev().find(|s| s.kind == Some(kind)) else {
            return FaultSet::EMPTY;
        };
        let sig = &self.residual_signature;
        let k = kind.column();
        let dt = (t_ns - before.t_ns) as f64 * 1e-9;
        let q_before = [0, 1].map(|i| before.q[i] + before.slope[i] * dt);
        // θ_k before: weighted least squares of q_before on σ_k.
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..RESIDUALS {
            let w = 1.0 / before.variance[i].max(1e-300);
            num += w * sig[i][k] * q_before[i];
            den += w * sig[i][k] * sig[i][k];
        }
        let theta = if den > 0.0 { num / den } else { 0.0 };
        let change = [0, 1].map(|i| q[i] - sig[i][k] * theta);
        // The held size is known to its errors and to 2 % of itself (it
        // moves a little with the operating point).
        let change_var =
            [0, 1].map(|i| variance[i] + before.variance[i] + (0.02 * sig[i][k] * theta).powi(2));
        let mut added = FaultSet::EMPTY;
        for other in FaultKind::ALL.into_iter().filter(|&j| j != kind) {
            let j = other.column();
            let (mut num, mut den) = (0.0, 0.0);
            for i in 0..RESIDUALS {
                let w = 1.0 / (change_var[i] + (0.2 * change[i]).powi(2)).max(1e-300);
                num += w * sig[i][j] * change[i];
                den += w * sig[i][j] * sig[i][j];
            }
            if den <= 0.0 {
                continue;
            }
            let phi = num / den;
            let fits = (0..RESIDUALS).all(|i| {
                let residual = change[i] - sig[i][j] * phi;
                residual.abs() <= 4.0 * change_var[i].sqrt() + 0.2 * change[i].abs()
            });
            let large = phi.abs() >= 0.5 * d.min_size[j];
            if fits && large {
                added = added.with(other);
            }
        }
        added
    }

    /// A residual's flag rose: the sizes it is sensitive to have changed,
    /// so their trackers start afresh.
    pub fn residual_raised(&mut self, d: &EvidenceDesign, residual: usize) {
        let m = d.residual_model[residual];
        for k in 0..3 {
            let sensitive = match k {
                0 => d.signatures[m].r_star[0] != 0.0,
                1 => d.signatures[m].r_star[1] != 0.0,
                _ => true,
            };
            if sensitive {
                self.trackers[k].restart();
                self.variance[k] = f64::INFINITY;
                self.sizes.credible[k] = false;
            }
        }
    }
}
