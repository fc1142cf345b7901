//! Fault isolation by the matrix of syndromes (Section 4), with debounce
//! and evidence.
//!
//! The residual flags come from the sequential tests of
//! `sequential.rs` (a flag is itself evidence of a change, never a
//! single crossing) and form a pattern over the residuals. The states are
//!
//! ```text
//! Healthy ──flag──▶ Detected ──stable pattern = column j, j credible──▶ Isolated(j)
//!                      │     └─stable pattern, no single column──────▶ Unisolable
//!                      └──quiet──▶ Cleared ◀──quiet── Isolated / Unisolable
//! ```
//!
//! where *stable* is `debounce` and *credible* is the identified size's
//! support for the kind ([`crate::evidence`]): a pattern whose kind the
//! sizes do not support waits in Detected. Within an episode the kind
//! changes only on strong evidence:
//!
//! * a pattern that only loses flags is the fault's signature fading (the
//!   residuals decay at different speeds): the kind is kept;
//! * another kind is taken only when its column's pattern has held for
//!   `relabel` (longer than `debounce`) *and* that kind is credible, so a
//!   flag raised by noise on the other residual does not relabel a running
//!   fault.
//!
//! Cleared behaves like Healthy until the next detection.
//!
//! # Two faults at once
//!
//! Two simultaneous faults give a column pattern of a third kind (the
//! paper's S cannot isolate them): torque + resistance and torque + sensor
//! both flag (1,1), the sensor's column. The identified sizes tell them
//! apart ([`crate::evidence`]):
//!
//! * an isolated kind k whose sizes stop fitting k alone (a *misfit*: the
//!   residual k leaves quiet carries a significant innovation, or, for the
//!   sensor, SO2 stops seeing g·ω̃) for `relabel` is joined by the one kind
//!   j whose signature explains the change of the innovations since before
//!   the misfit, k's own size held: Isolated(k) → Multiple({k, j}). When
//!   no single kind or more than one explains it: Unisolable(candidates);
//! * in Multiple, a member whose joint size (the two kinds solved from
//!   both residuals' innovations) is no longer significant for `relabel`
//!   is dropped: Multiple({k, j}) → Isolated(j);
//! * a (1,1) that starts as one episode and that the sensor alone does not
//!   explain is Unisolable with all three candidates, until one fault ends
//!   and the remaining single column is credible.
//!
//! Never a wrong single kind: a single kind is reported only while its
//! column matches and its size is credible. Three faults at once are not
//! resolved (two residuals carry two equations).

use serde::{Deserialize, Serialize};

use crate::design::SyndromeMatrix;

/// Number of residuals of the thruster bank: r₁ from model (17), r₂ from (18).
pub const RESIDUALS: usize = 2;

/// The three thruster faults, in the column order of S.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// d₁ = −M̃/J: an external torque on the shaft.
    Torque,
    /// d₂ = −R̃ I/Lm: an armature-resistance deviation.
    Resistance,
    /// d_s = ω̃: a speed-sensor error.
    SpeedSensor,
}

impl FaultKind {
    /// All kinds in syndrome column order.
    pub const ALL: [FaultKind; 3] = [
        FaultKind::Torque,
        FaultKind::Resistance,
        FaultKind::SpeedSensor,
    ];

    /// The syndrome column of this fault.
    pub fn column(self) -> usize {
        self as usize
    }

    /// Stable lower-case name, as used on the wire and in CSV.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::Torque => "torque",
            FaultKind::Resistance => "resistance",
            FaultKind::SpeedSensor => "speed_sensor",
        }
    }
}

/// A set of fault kinds (bit j = [`FaultKind::column`] j).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct FaultSet(u8);

impl FaultSet {
    /// No kind.
    pub const EMPTY: FaultSet = FaultSet(0);
    /// All three kinds.
    pub const ALL: FaultSet = FaultSet(0b111);

    /// The set of one kind.
    pub fn of(kind: FaultKind) -> Self {
        FaultSet(1 << kind.column())
    }

    /// The set of two kinds.
    pub fn pair(a: FaultKind, b: FaultKind) -> Self {
        Self::of(a).with(b)
    }

    /// This set and `kind`.
    #[must_use]
    pub fn with(self, kind: FaultKind) -> Self {
        FaultSet(self.0 | 1 << kind.column())
    }

    /// This set without `kind`.
    #[must_use]
    pub fn without(self, kind: FaultKind) -> Self {
        FaultSet(self.0 & !(1 << kind.column()))
    }

    /// The union of two sets.
    #[must_use]
    pub fn union(self, other: FaultSet) -> Self {
        FaultSet(self.0 | other.0)
    }

    /// Whether `kind` is in the set.
    pub fn contains(self, kind: FaultKind) -> bool {
        self.0 & 1 << kind.column() != 0
    }

    /// Number of kinds.
    pub fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    /// Whether the set is empty.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The kinds in column order.
    pub fn iter(self) -> impl Iterator<Item = FaultKind> {
        FaultKind::ALL
            .into_iter()
            .filter(move |&k| self.contains(k))
    }

    /// The one kind of a set of one.
    pub fn single(self) -> Option<FaultKind> {
        (self.len() == 1).then(|| self.iter().next()).flatten()
    }
}

/// The diagnosis state of one thruster.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DiagnosisState {
    /// No residual above its threshold.
    Healthy,
    /// Learning the thruster's baseline (`commissioning.rs`): no
    /// decision yet.
    Commissioning,
    /// A residual is above its threshold; the pattern is not yet stable.
    Detected,
    /// A stable pattern equal to the fault's syndrome column.
    Isolated(FaultKind),
    /// Two faults at once, each identified (module docs).
    Multiple(FaultSet),
    /// A fault whose kind the data cannot decide: one of the candidates, or
    /// several of them at once.
    Unisolable(FaultSet),
    /// A fault was active and every residual has been quiet since.
    Cleared,
}

impl DiagnosisState {
    /// Stable lower-case name: healthy/detected/isolated/unisolable/cleared.
    pub fn as_str(self) -> &'static str {
        match self {
            DiagnosisState::Healthy => "healthy",
            DiagnosisState::Commissioning => "commissioning",
            DiagnosisState::Detected => "detected",
            DiagnosisState::Isolated(_) => "isolated",
            DiagnosisState::Multiple(_) => "multiple",
            DiagnosisState::Unisolable(_) => "unisolable",
            DiagnosisState::Cleared => "cleared",
        }
    }

    /// The isolated fault, if any.
    pub fn fault(self) -> Option<FaultKind> {
        match self {
            DiagnosisState::Isolated(k) => Some(k),
            _ => None,
        }
    }

    /// The identified faults: one when isolated, two when multiple.
    pub fn faults(self) -> FaultSet {
        match self {
            DiagnosisState::Isolated(k) => FaultSet::of(k),
            DiagnosisState::Multiple(set) => set,
            _ => FaultSet::EMPTY,
        }
    }

    /// The candidate kinds of an unisolable fault (empty otherwise).
    pub fn candidates(self) -> FaultSet {
        match self {
            DiagnosisState::Unisolable(set) => set,
            _ => FaultSet::EMPTY,
        }
    }

    /// Whether a fault is being reported (detected, isolated, multiple or
    /// unisolable).
    pub fn is_active(self) -> bool {
        matches!(
            self,
            DiagnosisState::Detected
                | DiagnosisState::Isolated(_)
                | DiagnosisState::Multiple(_)
                | DiagnosisState::Unisolable(_)
        )
    }
}

/// A change of diagnosis state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    /// State before.
    pub from: DiagnosisState,
    /// State after.
    pub to: DiagnosisState,
    /// Sample time of the change, ns since the Unix epoch.
    pub at_ns: i64,
    /// Estimated fault onset: when the first residual flag of this episode rose, ns.
    pub onset_ns: i64,
    /// Residuals at the change (r₁ in A, r₂ in rad/s).
    pub residuals: [f64; RESIDUALS],
    /// The residual flag pattern at the change.
    pub pattern: [u8; RESIDUALS],
}

/// Timing of the isolation logic, in ns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsolationTiming {
    /// Pattern stability needed to isolate.
    pub debounce_ns: i64,
    /// Quiet time needed to clear.
    pub clear_after_ns: i64,
    /// Pattern and evidence stability needed to relabel an isolated fault.
    pub relabel_ns: i64,
}

/// What the identified sizes say after the last block ([`crate::evidence`]),
/// for the isolation logic (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SizeEvidence {
    /// Each kind is credible as the single fault.
    pub credible: [bool; 3],
    /// For an isolated kind k: the sizes no longer fit k alone.
    pub misfit: [bool; 3],
    /// For an isolated kind k with a misfit: the other kinds whose signature
    /// explains the change (one: it joins; none or two: unisolable).
    pub added: [FaultSet; 3],
    /// For the pair without kind x: its members whose joint size is
    /// significant.
    pub pair_significant: [FaultSet; 3],
    /// Both residuals carry large sizes that the sensor alone does not
    /// explain: at least two faults.
    pub several: bool,
}

impl SizeEvidence {
    /// Evidence that says only which kinds are credible.
    #[cfg(test)]
    pub fn credible(credible: [bool; 3]) -> Self {
        Self {
            credible,
            ..Self::default()
        }
    }
}

/// The isolation state machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Isolator {
    state: DiagnosisState,
    flags: [bool; RESIDUALS],
    pattern_since_ns: i64,
    /// The state the sizes call for and since when, ns ([`Self::composition`]).
    disagree: Option<(DiagnosisState, i64)>,
    /// The isolated kind an unisolable state came from by a misfit.
    base: Option<FaultKind>,
    quiet_since_ns: Option<i64>,
    onset_ns: i64,
    timing: IsolationTiming,
    /// S as column bit-patterns, index = fault column.
    columns: [[u8; RESIDUALS]; 3],
}

impl Isolator {
    /// A healthy isolator for the given syndrome matrix (2 residuals × 3 faults).
    pub fn new(syndrome: &SyndromeMatrix, timing: IsolationTiming) -> Self {
        let mut columns = [[0u8; RESIDUALS]; 3];
        for (j, col) in columns.iter_mut().enumerate() {
            for (i, bit) in col.iter_mut().enumerate() {
                *bit = syndrome.rows[i][j];
            }
        }
        Self {
            state: DiagnosisState::Healthy,
            flags: [false; RESIDUALS],
            pattern_since_ns: 0,
            disagree: None,
            base: None,
            quiet_since_ns: None,
            onset_ns: 0,
            timing,
            columns,
        }
    }

    /// Current state.
    pub fn state(&self) -> DiagnosisState {
        self.state
    }

    /// Current flag pattern.
    pub fn pattern(&self) -> [u8; RESIDUALS] {
        self.flags.map(u8::from)
    }

    /// What the pattern says, given which kinds the sizes support: the
    /// single matching column's kind if credible, Unisolable if no single
    /// column matches, None (wait) if the kind is not credible yet.
    fn outcome(&self, credible: [bool; 3]) -> Option<DiagnosisState> {
        let pattern = self.pattern();
        let mut matching = FaultSet::EMPTY;
        for (j, col) in self.columns.iter().enumerate() {
            if *col == pattern {
                matching = matching.with(FaultKind::ALL[j]);
            }
        }
        match matching.single() {
            None if matching.is_empty() => Some(DiagnosisState::Unisolable(FaultSet::ALL)),
            None => Some(DiagnosisState::Unisolable(matching)),
            Some(kind) if credible[kind.column()] => Some(DiagnosisState::Isolated(kind)),
            Some(_) => None,
        }
    }

    /// What the sizes say the state should become, if they disagree with
    /// it (module docs), and for how long they must say so: a second kind
    /// joining an isolated one (unisolable at once, both kinds once the
    /// change is explained), a member of a pair ending, several faults from
    /// the start.
    fn composition(&self, sizes: &SizeEvidence) -> Option<(DiagnosisState, i64)> {
        let t = &self.timing;
        match self.state {
            DiagnosisState::Isolated(kind) if sizes.misfit[kind.column()] => {
                let added = sizes.added[kind.column()];
                let candidates = if added.is_empty() {
                    FaultSet::ALL
                } else {
                    added.with(kind)
                };
                Some((DiagnosisState::Unisolable(candidates), t.debounce_ns))
            }
            DiagnosisState::Unisolable(_) => {
                let kind = self.base?;
                if !sizes.misfit[kind.column()] {
                    return Some((DiagnosisState::Isolated(kind), t.debounce_ns));
                }
                let other = sizes.added[kind.column()].single()?;
                Some((
                    DiagnosisState::Multiple(FaultSet::pair(kind, other)),
                    t.relabel_ns.saturating_sub(t.debounce_ns),
                ))
            }
            DiagnosisState::Multiple(set) => {
                let excluded = FaultKind::ALL.into_iter().find(|&k| !set.contains(k))?;
                let remaining = sizes.pair_significant[excluded.column()].single()?;
                Some((DiagnosisState::Isolated(remaining), t.relabel_ns))
            }
            DiagnosisState::Detected if sizes.several => {
                Some((DiagnosisState::Unisolable(FaultSet::ALL), t.relabel_ns))
            }
            _ => None,
        }
    }

    /// The kind whose isolation the two-fault logic builds on: the isolated
    /// one, or the one an unisolable state came from (module docs).
    pub fn base_kind(&self) -> Option<FaultKind> {
        match self.state {
            DiagnosisState::Isolated(kind) => Some(kind),
            DiagnosisState::Unisolable(_) => self.base,
            _ => None,
        }
    }

    /// Whether the pattern is a strict subset of the isolated fault's
    /// column: its signature fading as the fault ends (the residuals decay
    /// at different speeds), not a different fault.
    fn fading(&self, kind: FaultKind) -> bool {
        let column = self.columns[kind.column()];
        let pattern = self.pattern();
        pattern != column && pattern.iter().zip(&column).all(|(&p, &c)| p <= c)
    }

    /// Feeds the flags of one sample (`residuals` are recorded in a
    /// transition) and what the identified sizes say. With
    /// `frozen` (warm-up after a (re-)initialisation, or the noise still
    /// being measured) the flags are tracked but no transition happens and
    /// the debounce restarts.
    #[inline]
    pub fn update(
        &mut self,
        t_ns: i64,
        residuals: [f64; RESIDUALS],
        flags: [bool; RESIDUALS],
        sizes: &SizeEvidence,
        frozen: bool,
    ) -> Option<Transition> {
        if !frozen && self.stays_quiet(flags) {
            return None;
        }
        if flags != self.flags || frozen {
            self.pattern_since_ns = t_ns;
        }
        self.flags = flags;
        let any = self.flags.iter().any(|&f| f);
        if any {
            self.quiet_since_ns = None;
        } else if self.quiet_since_ns.is_none() || frozen {
            self.quiet_since_ns = Some(t_ns);
        }
        if frozen {
            return None;
        }
        let held = t_ns.saturating_sub(self.pattern_since_ns);
        let quiet = self
            .quiet_since_ns
            .is_some_and(|since| t_ns.saturating_sub(since) >= self.timing.clear_after_ns);
        let proposal = if any { self.composition(sizes) } else { None };
        let composition = self.held_composition(t_ns, proposal);
        let next = if any
            && matches!(
                self.state,
                DiagnosisState::Healthy | DiagnosisState::Cleared
            ) {
            self.onset_ns = t_ns;
            DiagnosisState::Detected
        } else {
            self.next_state(any, quiet, held, sizes.credible, composition)
        };
        if next == self.state {
            return None;
        }
        self.disagree = None;
        self.base = match (self.state, next) {
            (DiagnosisState::Isolated(kind), DiagnosisState::Unisolable(_)) => Some(kind),
            (DiagnosisState::Unisolable(_), DiagnosisState::Unisolable(_)) => self.base,
            _ => None,
        };
        let from = self.state;
        self.state = next;
        Some(Transition {
            from,
            to: next,
            at_ns: t_ns,
            onset_ns: self.onset_ns,
            residuals,
            pattern: self.pattern(),
        })
    }

    /// The common case, a quiet thruster that stays quiet: the full logic
    /// of [`Self::update`] would change nothing (no flag, no timer, no
    /// proposal).
    #[inline]
    fn stays_quiet(&self, flags: [bool; RESIDUALS]) -> bool {
        flags == [false; RESIDUALS]
            && self.flags == flags
            && self.quiet_since_ns.is_some()
            && self.disagree.is_none()
            && matches!(
                self.state,
                DiagnosisState::Healthy | DiagnosisState::Cleared
            )
    }

    /// A composition the sizes propose, once it has held for its time: a
    /// new proposal starts its clock, none forgets it.
    fn held_composition(
        &mut self,
        t_ns: i64,
        proposal: Option<(DiagnosisState, i64)>,
    ) -> Option<DiagnosisState> {
        match (proposal, self.disagree) {
            (None, _) => {
                self.disagree = None;
                None
            }
            (Some((next, hold)), Some((same, since))) if same == next => {
                (t_ns.saturating_sub(since) >= hold).then_some(next)
            }
            (Some((next, hold)), _) => {
                self.disagree = Some((next, t_ns));
                (hold <= 0).then_some(next)
            }
        }
    }

    /// The state after this update of an episode in progress (or of a
    /// quiet thruster that stays quiet): `held` is how long the flag
    /// pattern has held, ns; `quiet` whether no flag has been up for the
    /// clearing time; `composition` a held proposal of the sizes.
    fn next_state(
        &self,
        any: bool,
        quiet: bool,
        held: i64,
        credible: [bool; 3],
        composition: Option<DiagnosisState>,
    ) -> DiagnosisState {
        let stable = held >= self.timing.debounce_ns;
        let relabel = any && held >= self.timing.relabel_ns;
        match self.state {
            DiagnosisState::Healthy | DiagnosisState::Cleared => self.state,
            _ if quiet => DiagnosisState::Cleared,
            DiagnosisState::Isolated(kind) if any && stable && self.fading(kind) => self.state,
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) if relabel => {
                match (self.outcome(credible), composition) {
                    // A single credible column wins: the fault changed kind.
                    (Some(DiagnosisState::Isolated(other)), _)
                        if DiagnosisState::Isolated(other) != self.state =>
                    {
                        DiagnosisState::Isolated(other)
                    }
                    (_, Some(next)) => next,
                    _ => self.state,
                }
            }
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) => {
                composition.unwrap_or(self.state)
            }
            DiagnosisState::Detected if composition.is_some() => composition.unwrap_or(self.state),
            DiagnosisState::Unisolable(_) if self.base.is_some() => {
                match (self.outcome(credible), composition) {
                    (Some(DiagnosisState::Isolated(other)), _) if relabel => {
                        DiagnosisState::Isolated(other)
                    }
                    (_, Some(next)) => next,
                    _ => self.state,
                }
            }
            _ if any && stable => self.outcome(credible).unwrap_or(self.state),
            _ => self.state,
        }
    }
}

#[cfg(test)]
mod tests;
