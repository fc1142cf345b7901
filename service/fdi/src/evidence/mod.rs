//! The evidence of one bank: block means of the models' innovations and of
//! the sliding mode observers' scaled injections, the residuals' noise and
//! sequential tests (`sequential.rs`), the size trackers
//! (`tracking.rs`), and from them the flags, the credibility of each
//! fault kind and the detectable sizes.
//!
//! Here: the block sums and their close; the sequential tests and
//! detectable sizes in `detection`, the trackers, credibility and the sizes
//! read at a sample in `sizes`, the two-fault evidence in `two_faults`.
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

mod detection;
mod sizes;
mod two_faults;

use crate::isolation::{FaultKind, RESIDUALS, SizeEvidence};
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
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    t_ns: i64,
    /// The isolated kind when it was taken (None: no snapshot).
    kind: Option<FaultKind>,
    q: [f64; RESIDUALS],
    slope: [f64; RESIDUALS],
    variance: [f64; RESIDUALS],
}

impl Snapshot {
    const NONE: Self = Self {
        t_ns: 0,
        kind: None,
        q: [0.0; RESIDUALS],
        slope: [0.0; RESIDUALS],
        variance: [0.0; RESIDUALS],
    };
}

/// What the sizes' tracking holds while a fault episode or a flag lasts:
/// boxed, so that a quiet bank holds none of it.
#[derive(Debug, Clone, PartialEq)]
struct Episode {
    trackers: [Tracker; 3],
    /// Tracked (level, slope) per kind at `tracked_at_ns`, and variance.
    level: PerKind,
    slope: PerKind,
    variance: PerKind,
    /// Recent and older snapshot of the residual models' innovations taken
    /// while the isolated kind fitted the data alone (every 8 blocks).
    snapshots: [Snapshot; 2],
}

impl Episode {
    /// Trackers at rest, no sizes (0 ± ∞), no snapshot: what an
    /// [`Evidence`] without an episode reads.
    const RESTED: Self = Self {
        trackers: [Tracker::RESTED; 3],
        level: [0.0; 3],
        slope: [0.0; 3],
        variance: [f64::INFINITY; 3],
        snapshots: [Snapshot::NONE; 2],
    };
}

/// The evidence state of one bank.
#[derive(Debug, Clone, PartialEq, Default)]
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
    /// The size trackers and what they say (None: at rest,
    /// [`Episode::RESTED`]).
    episode: Option<Box<Episode>>,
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
    /// The bank is learning its baseline (set by the bank): the noise is
    /// measured whatever the flags say.
    pub commissioning: bool,
    /// Per-sample outputs, computed at the block's close.
    standard_error: PerKind,
    /// ω̃ fused with SO2's g ω̃ (level, slope, standard error).
    fused_speed: [f64; 3],
    /// A tracked slope moves the sizes with time (set with the outputs).
    extrapolating: bool,
    /// [`Self::resistance_rate`], set with the outputs (the step reads it
    /// at every sample).
    resistance_rate_per_s: f64,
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
    /// The trackers and their sizes (at rest without an episode).
    #[inline]
    fn tracked(&self) -> &Episode {
        self.episode.as_deref().unwrap_or(&Episode::RESTED)
    }

    /// The trackers and their sizes, to be written: an episode starts
    /// from rest.
    fn tracked_mut(&mut self) -> &mut Episode {
        self.episode
            .get_or_insert_with(|| Box::new(Episode::RESTED))
    }

    /// The resistance's tracked rate, Ω/s, while it is the isolated kind
    /// (before isolation: a credible one) with its tracker running, else
    /// 0: the drift of the current's forcing in (18)'s path (module docs
    /// of `discrete`).
    #[inline]
    pub fn resistance_rate(&self) -> f64 {
        self.resistance_rate_per_s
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
        self.extrapolating
    }

    /// Stops the trackers while the thruster is quiet.
    fn rest_trackers(&mut self) {
        self.episode = None;
        self.sizes = SizeEvidence::default();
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
        self.learn_noise(d, t, t_ns, &mean, fresh);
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
        } else if self.tracked().trackers.iter().any(Tracker::started) {
            self.rest_trackers();
        }
        self.tracked_at_ns = t_ns;
        self.publish();
    }

    /// A closed block's means into the residuals' noise estimates (while
    /// the thruster is quiet, or warming up), and the end of the warm-up
    /// once every model's noise is established.
    fn learn_noise(
        &mut self,
        d: &EvidenceDesign,
        t: f64,
        t_ns: i64,
        mean: &[f64; MODELS],
        fresh: [bool; MODELS],
    ) {
        let warmup_from = *self.warmup_from_ns.get_or_insert(t_ns);
        let warming = self.warming();
        let memory = d.memory_s / t;
        // One division for the three estimates (only read once established).
        let memory_weight = if warming { 0.0 } else { 1.0 / memory.max(1.0) };
        // The noise is kept current while the thruster is quiet only: a
        // fault's own movement would otherwise be learned as noise.
        // While commissioning the flags only say that the datasheet is off.
        let quiet = self.commissioning || !self.in_episode && !self.flags().iter().any(|&f| f);
        for ((n, &x), &f) in self.noise.iter_mut().zip(mean).zip(&fresh) {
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
                // At rest already without an episode.
                if let Some(episode) = self.episode.as_mut() {
                    episode.trackers[k].restart();
                    episode.variance[k] = f64::INFINITY;
                }
                self.sizes.credible[k] = false;
            }
        }
    }
}
