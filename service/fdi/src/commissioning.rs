//! Commissioning: each thruster's own baseline of model (16), learned from
//! its own data by least squares on the innovations of the bank's models
//! (with instruments for the block means, `instrumental`).
//!
//! # What the data determine
//!
//! The bank runs on the datasheet model. If the plant's parameters differ
//! (Rm + δRm, kw + δkw, J(1 + ε), a load s₀·M₀ + s_λ·M_λ, km + δkm),
//! with M₀ = ρD⁵|ω|ω k₁ and M_λ = ρD⁵|ω|ω (k₂λ + k₃λ² + k₄λ³) the two
//! parts of the load M(ω, η) of (16) at the advance ratio λ, model (17)'s
//! innovation is the weighted mean over the interval of the forcing the
//! model misses, so that over a block (bars: block means, a the shaft's
//! acceleration)
//!
//! ```text
//! q₁₇ = r*₁ · (−δRm Ī − δkw ω̄) / Lm
//! q₁₈ = r*₀ · (−ε a − (s₀ − 1) M̄₀/J − (s_λ − 1) M̄_λ/J + δkm Ī/J)
//! ```
//!
//! with r* the models' R* entries. Of model (16) the data determine ratios
//! only: the electrical equation fixes Rm and kw relative to ku (the
//! amplifier gain, taken from the datasheet), and the mechanical one J, km
//! and the load relative to each other. So the learned parameters are
//!
//! * **Rm** and **kw** (ku anchors the scale; Lm is not learned: the
//!   electrical time constant Lm/Rm ≈ 0.4 ms is below the sample interval,
//!   so Lm İ hardly enters the data);
//! * **J** and the **load scales** s₀ (of k₁) and s_λ (of k₂..k₄: M₀ goes
//!   as ω², M_λ as |ω|η, so a moving vehicle tells them apart, but not
//!   k₂..k₄ from each other at the small advance ratios of normal running;
//!   s_λ is learned only where M_λ matters,
//!   `Learner::advance_load_matters`); km follows kw (both are the motor's flux,
//!   km/kw stays as in the datasheet); kv is not learned (kv ω is ~0.3 % of
//!   the load at speed).
//!
//! # Excitation
//!
//! A parameter is *determined* when its standard error is at most
//! `resolution` smallest faults of the kind it could hide (Rm: R̃; kw: the
//! R̃ with the same effect at the mean operating point, and the torque
//! km/kw·δkw·I its km carries; J: the torque J·a_rms; s₀ and s_λ: the
//! torques M₀,rms and M_λ,rms) and its relative error at most `precision`
//! (of the load at zero advance ratio, for both scales). Commissioning
//! concludes after `min_window_s` once every parameter is determined, or
//! at `max_window_s` with each group from its first fit whose free
//! parameters are all determined (`selection`): electrical, Rm and kw,
//! else Rm with kw held; mechanical, J, s₀ and s_λ, else the two scales
//! with J held, else J and s₀ with s_λ held, else s₀ alone. What no fit
//! determines keeps the datasheet's value: a steady input determines
//! Rm·I + kw·ω only (Rm then carries kw's share at that point), and a
//! steady speed no acceleration (J stays the datasheet's). At that end
//! (`max_window_s`, or a change) a full fit's estimate also counts as
//! determined when it lies at least 4 standard errors from the datasheet's
//! value and its standard error is within a tenth of `datasheet_tolerance`:
//! the data then show the datasheet to be further off than the estimate
//! can be (under ten times the light noise kw's standard error stayed
//! above its target after 60 s, while a 5% flux error was 240 of them).
//! Only a full fit: one that holds a parameter the data do not determine
//! is biased by it beyond its standard errors.
//!
//! # Faults are not learned
//!
//! While commissioning, each block's observations are first predicted by
//! the fit so far: two-sided CUSUMs of the standardised prediction errors
//! (after 1 s of data), per block and over the sums of 10-block windows
//! ([`crate::change`]), detect a change, such as a fault starting, and
//! commissioning then concludes at once on the data before it
//! (`ended_by_change`), so that the diagnosis sees the fault.
//! "Before it" is before the change began, not before it was found: the
//! blocks over which a CUSUM rose from zero to its threshold carry the
//! fault too (a 3σ shift takes ~12 of them), and a fit of a few seconds
//! is tight enough for them to move it by many standard errors. So the fits
//! are kept at the last window's end where every CUSUM was at zero, and a
//! change takes them back to the one before.
//! A learned value further than `datasheet_tolerance` from the datasheet is
//! not used: the commissioned model keeps the datasheet value, so the
//! diagnosis reports the deviation as the fault it is (Rm as a resistance
//! fault, the load as a torque), and the baseline reports it too.
//! A thinned stream's input moves between samples by λ of the next
//! sample's change (`observers.input_path = "auto"`), which enters q₁₇
//! and q₁₈ as (λ_used − λ)·a·Δu: the electrical fit has λ as a third
//! parameter, and the mechanical fit holds it there (one λ, seen best
//! where u enters). The fits are instrumental-variable fits
//! (`instrumental`): a block's own means carry its innovations' noise.
//! After commissioning the same fit, with a memory of `drift_memory_s`,
//! follows the parameters on healthy data relative to the commissioned
//! model: their drift over the thruster's life.

use crate::change::ChangeTests;
use crate::config::{BankConfig, Commissioning as CommissioningConfig, InputPath};
use crate::model::ThrusterParams;
use instrumental::{Moments, solve};

mod instrumental;
mod rows;
mod selection;

use rows::{BlockRows, block_rows};

/// The learned parameters, in this order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Parameter {
    /// Armature resistance Rm, Ω.
    ArmatureResistance,
    /// Back-EMF coefficient kw, V·s/rad (km follows it).
    BackEmf,
    /// Moment of inertia J, kg·m².
    Inertia,
    /// Scale s₀ of the load's k₁ (the load at zero advance ratio),
    /// dimensionless (datasheet 1).
    LoadScale,
    /// Scale s_λ of the load's advance-ratio terms k₂..k₄, dimensionless
    /// (datasheet 1).
    AdvanceLoadScale,
}

impl Parameter {
    /// All parameters in order.
    pub const ALL: [Parameter; PARAMETERS] = [
        Parameter::ArmatureResistance,
        Parameter::BackEmf,
        Parameter::Inertia,
        Parameter::LoadScale,
        Parameter::AdvanceLoadScale,
    ];

    /// Stable name with its unit, as on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            Parameter::ArmatureResistance => "rm_ohm",
            Parameter::BackEmf => "kw_v_s_per_rad",
            Parameter::Inertia => "j_kg_m2",
            Parameter::LoadScale => "load_scale",
            Parameter::AdvanceLoadScale => "advance_load_scale",
        }
    }

    fn datasheet(self, p: &ThrusterParams) -> f64 {
        match self {
            Parameter::ArmatureResistance => p.rm,
            Parameter::BackEmf => p.kw,
            Parameter::Inertia => p.j,
            Parameter::LoadScale | Parameter::AdvanceLoadScale => 1.0,
        }
    }

    /// One unit of the deviation it is learned as, in its own unit: the
    /// datasheet's value for J and the load scales (learned relative),
    /// 1 for Rm and kw (learned in their units).
    fn deviation_unit(self, p: &ThrusterParams) -> f64 {
        if (self as usize) >= Parameter::Inertia as usize {
            self.datasheet(p)
        } else {
            1.0
        }
    }
}

/// How many parameters are learned.
pub const PARAMETERS: usize = 5;

/// One learned parameter of a baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LearnedParameter {
    /// Which parameter.
    pub parameter: Parameter,
    /// Its value in the datasheet model.
    pub datasheet: f64,
    /// The value the data gave (the datasheet's when not determined).
    pub learned: f64,
    /// Standard error of `learned` (infinite when not determined).
    pub std_error: f64,
    /// The data determined it (module docs).
    pub determined: bool,
    /// Further than the tolerance from the datasheet: not used, the
    /// diagnosis reports the deviation as a fault.
    pub beyond_tolerance: bool,
    /// Drift since commissioning on healthy data, same unit.
    pub drift: f64,
    /// Standard error of `drift` (infinite until known).
    pub drift_std_error: f64,
}

impl LearnedParameter {
    /// (learned − datasheet)/datasheet.
    pub fn deviation(&self) -> f64 {
        (self.learned - self.datasheet) / self.datasheet
    }

    /// The value the commissioned model uses.
    pub fn in_use(&self) -> f64 {
        if self.determined && !self.beyond_tolerance {
            self.learned
        } else {
            self.datasheet
        }
    }
}

/// A thruster's commissioned baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// The model the thruster was announced or configured with.
    pub datasheet: ThrusterParams,
    /// The model the diagnosis runs against.
    pub commissioned: ThrusterParams,
    /// The learned parameters, in [`Parameter::ALL`] order.
    pub parameters: [LearnedParameter; PARAMETERS],
    /// Sample time at which commissioning concluded, ns.
    pub commissioned_at_ns: i64,
    /// Data it was learned from, s.
    pub window_s: f64,
    /// Commissioning ended early at a change in the data (a fault
    /// starting): the baseline is what the data before it determined.
    pub ended_by_change: bool,
    /// The input path λ commissioning learned, 0–1 (0: held, or not
    /// learned); a bank on `observers.input_path = "auto"` starts from it.
    pub input_ramp: f64,
}

impl Baseline {
    /// A baseline of learned values (for a stored baseline); the
    /// commissioned model follows from them and the datasheet.
    pub fn from_parameters(
        datasheet: ThrusterParams,
        parameters: [LearnedParameter; PARAMETERS],
        commissioned_at_ns: i64,
        window_s: f64,
    ) -> Self {
        let mut p = datasheet;
        let [rm, kw, j, fixed_load, advance_load] = parameters.map(|l| l.in_use());
        p.rm = rm;
        p.km = datasheet.km * kw / datasheet.kw;
        p.kw = kw;
        p.j = j;
        let [k1, k2, k3, k4] = datasheet.k;
        p.k = [
            k1 * fixed_load,
            k2 * advance_load,
            k3 * advance_load,
            k4 * advance_load,
        ];
        Self {
            datasheet,
            commissioned: p,
            parameters,
            commissioned_at_ns,
            window_s,
            ended_by_change: false,
            input_ramp: 0.0,
        }
    }
}

/// One block's means as the learner needs them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct BlockMeans {
    /// Block centre, ns.
    pub center_ns: i64,
    /// Innovations of models (17) and (18).
    pub innovation: [f64; 2],
    /// Whether each was counted over the block.
    pub fresh: [bool; 2],
    pub speed: f64,
    pub current: f64,
    pub eta: f64,
    /// Means of models (17) and (18)'s input path regressors a·Δu over
    /// the block.
    pub input_path: [f64; 2],
    pub duration_s: f64,
}

/// What the learner needs of the bank's design.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LearnerDesign<'a> {
    pub params: &'a ThrusterParams,
    pub config: &'a CommissioningConfig,
    /// r*₁ of model (17) and r*₀ of model (18).
    pub r17: f64,
    pub r18: f64,
    /// The smallest torque and resistance faults, N·m and Ω.
    pub min_torque_nm: f64,
    pub min_resistance_ohm: f64,
    /// The input path λ is learned ([`InputPath::Auto`]): the electrical
    /// fit has it as a third parameter.
    pub fit_input_path: bool,
}

impl<'a> LearnerDesign<'a> {
    pub fn new(params: &'a ThrusterParams, config: &'a BankConfig, r17: f64, r18: f64) -> Self {
        Self {
            params,
            config: &config.commissioning,
            r17,
            r18,
            min_torque_nm: config.detection.min_torque_nm,
            min_resistance_ohm: config.detection.min_resistance_ohm,
            fit_input_path: config.observers.input_path == InputPath::Auto,
        }
    }
}

/// Regressors of the electrical fit: δRm, δkw, and the input path's
/// shift λ_used − λ (the innovation's input path term is (λ_used − λ)·a Δu
/// when the bank runs with λ_used and the plant's is λ; 0 unless
/// [`LearnerDesign::fit_input_path`]).
const ELECTRICAL: usize = 3;
/// Regressors of the mechanical fit: ε, s₀ − 1, s_λ − 1, δkm, and the
/// input path's shift (held at the electrical fit's: one λ, best seen
/// where u enters).
const MECHANICAL: usize = 5;

/// The least-squares learner of one bank (module docs): during
/// commissioning, and afterwards for the drift.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Learner {
    /// The fits' sums.
    data: Accumulated,
    /// The last three blocks, older first: the newest of them is the one
    /// whose observations join when the next block comes (its acceleration
    /// needs the next; its instruments are the oldest's means).
    recent: [Option<BlockMeans>; 3],
    /// Memory of the fit, s (infinite while commissioning).
    memory_s: f64,
    /// A change was detected: the data since are not the healthy baseline.
    pub changed: bool,
    /// The change tests and clean points, while commissioning only.
    watch: Option<Box<ChangeWatch>>,
    /// Progress at the last check, and blocks added since.
    progress: f64,
    unchecked_blocks: u32,
    /// Concluded on a change that came before every parameter that matters
    /// was determined (`selection`).
    cut_short: bool,
    /// The drift learner's: the commissioning learner a change cut short,
    /// kept to resume once the fault clears.
    interrupted: Option<Box<Learner>>,
}

/// What a [`Learner`]'s fits have accumulated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Accumulated {
    electrical: Moments<ELECTRICAL, { ELECTRICAL * (ELECTRICAL + 1) / 2 }>,
    mechanical: Moments<MECHANICAL, { MECHANICAL * (MECHANICAL + 1) / 2 }>,
    /// Data learned from, s.
    elapsed_s: f64,
    /// Sums of a², I, |ω|, and the squares of the load's two parts
    /// (ThrusterParams::load_torque_parts), for the adequacy scales; and
    /// their count.
    scale_sums: [f64; 5],
    scale_n: f64,
}

/// Blocks between two checks of whether commissioning concludes (each
/// check solves the fits): 100 ms at the default block.
const CHECK_EVERY_BLOCKS: u32 = 10;

/// Blocks of data before the prediction errors are tested (the fit must
/// have settled).
const CHANGE_AFTER_BLOCKS: f64 = 100.0;

impl Learner {
    /// The standardised prediction errors of a block's electrical and
    /// mechanical observations under the fits so far (None: not tested).
    fn prediction_errors(
        &self,
        d: &LearnerDesign<'_>,
        electrical: Option<([f64; ELECTRICAL], f64)>,
        mechanical: Option<([f64; MECHANICAL], f64)>,
    ) -> [Option<f64>; 2] {
        if self.memory_s.is_finite() {
            return [None; 2];
        }
        let z = |(value, variance): (f64, f64), y: f64| {
            (variance > 0.0).then(|| (y - value) / variance.sqrt())
        };
        let electrical = electrical.filter(|_| self.data.electrical.n >= CHANGE_AFTER_BLOCKS);
        let mechanical = mechanical.filter(|_| self.data.mechanical.n >= CHANGE_AFTER_BLOCKS);
        // Both tests read the same electrical fit: solved once, if either runs.
        let fit = (electrical.is_some() || mechanical.is_some())
            .then(|| self.electrical_fit(d))
            .flatten();
        let e = electrical.and_then(|(x, y)| z(fit?.predict(x), y));
        let m = mechanical.and_then(|(x, y)| {
            let held = selection::held_in_mechanical(d, fit, &self.determination(d));
            let sums = &self.data.mechanical;
            // s_λ where it matters and the data have it to within the
            // tolerance, else held at 1 (a weakly instrumented fit's
            // errors are not its standard errors).
            let (value, variance) = self
                .advance_load_matters(d)
                .then(|| solve(sums, [0, 1, 2], &held))
                .flatten()
                .filter(|f| f.se[2] <= d.config.datasheet_tolerance)
                .map(|f| f.predict([x[0], x[1], x[2]]))
                .or_else(|| Some(solve(sums, [0, 1], &held)?.predict([x[0], x[1]])))?;
            z((value + held[0].1 * x[3] + held[1].1 * x[4], variance), y)
        });
        [e, m]
    }
}

/// What a commissioning learner watches for a change (module docs).
#[derive(Debug, Clone, PartialEq, Default)]
struct ChangeWatch {
    /// The change tests of each group's standardised prediction error
    /// (electrical, mechanical), [`crate::change`].
    tests: ChangeTests,
    /// What the fits held at the last two window ends after which no
    /// change test was under way (every CUSUM at zero), older first. A
    /// change found later is undone back to the older one.
    clean: [Accumulated; 2],
}

impl Learner {
    /// A learner that forgets over `memory_s` of data (infinite: never,
    /// and changes are tested).
    pub fn new(memory_s: f64) -> Self {
        Self {
            memory_s,
            watch: memory_s
                .is_infinite()
                .then(|| Box::new(ChangeWatch::default())),
            ..Self::default()
        }
    }

    /// Whether commissioning concluded on a change before every parameter
    /// that matters was determined (and before its longest window).
    pub fn cut_short(&self) -> bool {
        self.cut_short
    }

    /// Keeps `learner`, a commissioning that a change cut short, to resume it
    /// ([`Self::take_interrupted`]).
    pub fn keep_interrupted(&mut self, learner: Box<Learner>) {
        self.interrupted = Some(learner);
    }

    /// The commissioning learner a change cut short, ready to go on from the
    /// data before the change: the change tests start afresh.
    pub fn take_interrupted(&mut self) -> Option<Box<Learner>> {
        let mut learner = self.interrupted.take()?;
        learner.changed = false;
        learner.cut_short = false;
        learner.recent = [None; 3];
        learner.unchecked_blocks = 0;
        learner.watch = Some(Box::new(ChangeWatch {
            clean: [learner.data; 2],
            ..ChangeWatch::default()
        }));
        Some(learner)
    }

    /// Whether a commissioning that a change cut short is kept to resume.
    pub fn has_interrupted(&self) -> bool {
        self.interrupted.is_some()
    }

    /// Keeps the fits as a clean point when no change test is under way.
    fn note_clean_point(&mut self) {
        if let Some(watch) = self.watch.as_deref_mut().filter(|w| w.tests.quiet()) {
            watch.clean = [watch.clean[1], self.data];
        }
    }

    /// A change was found: the fits go back to the older clean point,
    /// before the window in which the change began (and the block before
    /// it, whose acceleration was taken across the change's first block).
    fn undo_since_change_began(&mut self) {
        if let Some(watch) = self.watch.as_deref() {
            self.data = watch.clean[0];
        }
    }

    /// Forgets the last blocks: the next block starts a new sequence (a
    /// block left out).
    pub fn break_sequence(&mut self) {
        self.recent = [None; 3];
    }

    /// Adds one block; blocks must come in time order.
    pub fn add(&mut self, d: &LearnerDesign<'_>, block: BlockMeans) {
        let [oldest, older, middle] = self.recent;
        self.recent = [older, middle, Some(block)];
        let (Some(oldest), Some(older), Some(middle)) = (oldest, older, middle) else {
            return;
        };
        // Four contiguous blocks: the middle one's acceleration from its
        // neighbours (whose noise is independent of its own innovation).
        let span = block.center_ns.saturating_sub(older.center_ns) as f64 * 1e-9;
        let back = older.center_ns.saturating_sub(oldest.center_ns) as f64 * 1e-9;
        let limit = 3.0 * middle.duration_s.max(1e-9);
        if !(span > 0.0 && span <= limit && back > 0.0 && back <= limit) {
            return;
        }
        let keep = if self.memory_s.is_finite() {
            (-middle.duration_s / self.memory_s).exp()
        } else {
            1.0
        };
        let rows = block_rows(d, [&oldest, &older, &middle, &block], span, back);
        let [ze, zm] = self.prediction_errors(
            d,
            rows.electrical.map(|(_, x, y)| (x, y)),
            rows.mechanical.map(|(_, x, y)| (x, y)),
        );
        let changed = self
            .watch
            .as_deref_mut()
            .is_some_and(|w| w.tests.test([ze, zm]));
        if changed {
            // A fault starting is not learned: neither the blocks over which
            // the test rose to it, nor this block, nor what follows.
            self.changed = true;
            self.undo_since_change_began();
            return;
        }
        self.accumulate(&rows, &middle, keep);
        self.note_clean_point();
    }

    /// Adds one block's rows to the fits and the regressors' scales, with
    /// the forgetting `keep`.
    fn accumulate(&mut self, rows: &BlockRows, middle: &BlockMeans, keep: f64) {
        if let Some((z, x, y)) = rows.electrical {
            self.data.electrical.add(z, x, y, keep);
        }
        if let Some((z, x, y)) = rows.mechanical {
            self.data.mechanical.add(z, x, y, keep);
        }
        for (sum, v) in self.data.scale_sums.iter_mut().zip([
            rows.acceleration * rows.acceleration,
            middle.current.abs(),
            middle.speed.abs(),
            rows.load[0] * rows.load[0],
            rows.load[1] * rows.load[1],
        ]) {
            *sum = keep * *sum + v;
        }
        self.data.scale_n = keep * self.data.scale_n + 1.0;
        self.data.elapsed_s += middle.duration_s;
    }
}
