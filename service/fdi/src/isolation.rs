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
        // The common case, a quiet thruster that stays quiet: the full
        // logic below would change nothing (no flag, no timer, no proposal).
        if !frozen
            && flags == [false; RESIDUALS]
            && self.flags == flags
            && self.quiet_since_ns.is_some()
            && self.disagree.is_none()
            && matches!(
                self.state,
                DiagnosisState::Healthy | DiagnosisState::Cleared
            )
        {
            return None;
        }
        let credible = sizes.credible;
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
        let stable = held >= self.timing.debounce_ns;
        let quiet = self
            .quiet_since_ns
            .is_some_and(|since| t_ns.saturating_sub(since) >= self.timing.clear_after_ns);
        let proposal = if any { self.composition(sizes) } else { None };
        let composition = match (proposal, self.disagree) {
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
        };
        let disagreeing = composition.is_some();
        let next = match self.state {
            DiagnosisState::Healthy | DiagnosisState::Cleared if any => {
                self.onset_ns = t_ns;
                DiagnosisState::Detected
            }
            DiagnosisState::Healthy | DiagnosisState::Cleared => self.state,
            _ if quiet => DiagnosisState::Cleared,
            DiagnosisState::Isolated(kind) if any && stable && self.fading(kind) => self.state,
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_)
                if any && held >= self.timing.relabel_ns =>
            {
                match (self.outcome(credible), composition) {
                    // A single credible column wins: the fault changed kind.
                    (Some(DiagnosisState::Isolated(other)), _)
                        if DiagnosisState::Isolated(other) != self.state =>
                    {
                        DiagnosisState::Isolated(other)
                    }
                    (_, Some(next)) if disagreeing => next,
                    _ => self.state,
                }
            }
            DiagnosisState::Isolated(_) | DiagnosisState::Multiple(_) => match composition {
                Some(next) if disagreeing => next,
                _ => self.state,
            },
            DiagnosisState::Detected if disagreeing => composition.unwrap_or(self.state),
            DiagnosisState::Unisolable(_) if self.base.is_some() => {
                match (self.outcome(credible), composition) {
                    (Some(DiagnosisState::Isolated(other)), _)
                        if any && held >= self.timing.relabel_ns =>
                    {
                        DiagnosisState::Isolated(other)
                    }
                    (_, Some(next)) => next,
                    _ => self.state,
                }
            }
            _ if any && stable => self.outcome(credible).unwrap_or(self.state),
            _ => self.state,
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
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [bool; 3] = [true; 3];

    fn isolator() -> Isolator {
        let s = SyndromeMatrix {
            rows: vec![vec![0, 1, 1], vec![1, 0, 1]],
        };
        Isolator::new(
            &s,
            IsolationTiming {
                debounce_ns: 50,
                clear_after_ns: 100,
                relabel_ns: 200,
            },
        )
    }

    fn flags(r1: bool, r2: bool) -> [bool; RESIDUALS] {
        [r1, r2]
    }

    #[test]
    fn debounce_then_isolate_then_clear() {
        let mut iso = isolator();
        let r = [0.0; 2];
        assert!(
            iso.update(
                0,
                r,
                flags(false, false),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
        let t = iso
            .update(
                10,
                r,
                flags(false, true),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("detected");
        assert_eq!(t.to, DiagnosisState::Detected);
        assert!(
            iso.update(
                40,
                r,
                flags(false, true),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
        let t = iso
            .update(
                60,
                r,
                flags(false, true),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Torque));
        assert_eq!(t.onset_ns, 10);
        assert!(
            iso.update(
                300,
                r,
                flags(false, true),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
        assert!(
            iso.update(
                310,
                r,
                flags(false, false),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
        let t = iso
            .update(
                420,
                r,
                flags(false, false),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("cleared");
        assert_eq!(t.to, DiagnosisState::Cleared);
    }

    #[test]
    fn a_kind_the_sizes_do_not_support_waits_in_detected() {
        let mut iso = isolator();
        let r = [0.0; 2];
        iso.update(
            0,
            r,
            flags(true, false),
            &SizeEvidence::credible([true, false, true]),
            false,
        );
        assert!(
            iso.update(
                100,
                r,
                flags(true, false),
                &SizeEvidence::credible([true, false, true]),
                false
            )
            .is_none(),
            "resistance not credible: stays detected"
        );
        assert_eq!(iso.state(), DiagnosisState::Detected);
        iso.update(
            110,
            r,
            flags(true, true),
            &SizeEvidence::credible([true, false, true]),
            false,
        );
        let t = iso
            .update(
                170,
                r,
                flags(true, true),
                &SizeEvidence::credible([true, false, true]),
                false,
            )
            .expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }

    #[test]
    fn relabelling_needs_the_longer_hold_and_credibility() {
        let mut iso = isolator();
        let r = [0.0; 2];
        iso.update(
            0,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        );
        iso.update(
            60,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        );
        assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Torque));
        // A flag on r1 (noise) on top: the sensor is not credible, no relabel.
        let no_sensor = [true, true, false];
        iso.update(
            100,
            r,
            flags(true, true),
            &SizeEvidence::credible(no_sensor),
            false,
        );
        assert!(
            iso.update(
                400,
                r,
                flags(true, true),
                &SizeEvidence::credible(no_sensor),
                false
            )
            .is_none()
        );
        // Credible, but not held for the relabel time yet.
        iso.update(
            410,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        );
        iso.update(
            420,
            r,
            flags(true, true),
            &SizeEvidence::credible(ALL),
            false,
        );
        assert!(
            iso.update(
                500,
                r,
                flags(true, true),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
        let t = iso
            .update(
                620,
                r,
                flags(true, true),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("relabel");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
        // (1,0) is a subset of the speed sensor's (1,1): a fading signature.
        iso.update(
            630,
            r,
            flags(true, false),
            &SizeEvidence::credible(ALL),
            false,
        );
        assert!(
            iso.update(
                1000,
                r,
                flags(true, false),
                &SizeEvidence::credible(ALL),
                false
            )
            .is_none()
        );
    }

    #[test]
    fn frozen_never_transitions() {
        let mut iso = isolator();
        assert!(
            iso.update(
                0,
                [0.0; 2],
                flags(true, true),
                &SizeEvidence::credible(ALL),
                true
            )
            .is_none()
        );
        assert!(
            iso.update(
                1000,
                [0.0; 2],
                flags(true, true),
                &SizeEvidence::credible(ALL),
                true
            )
            .is_none()
        );
        assert_eq!(iso.state(), DiagnosisState::Healthy);
    }

    #[test]
    fn a_pattern_matching_no_single_column_is_unisolable() {
        let s = SyndromeMatrix {
            rows: vec![vec![1, 1, 0], vec![0, 0, 1]],
        };
        let mut iso = Isolator::new(
            &s,
            IsolationTiming {
                debounce_ns: 1,
                clear_after_ns: 100,
                relabel_ns: 1,
            },
        );
        let r = [0.0; 2];
        iso.update(
            0,
            r,
            flags(true, false),
            &SizeEvidence::credible(ALL),
            false,
        );
        let t = iso
            .update(
                1,
                r,
                flags(true, false),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("outcome");
        // Columns 0 and 1 share the pattern (1,0): not isolable.
        assert_eq!(
            t.to,
            DiagnosisState::Unisolable(FaultSet::pair(FaultKind::Torque, FaultKind::Resistance))
        );
        iso.update(
            2,
            r,
            flags(false, true),
            &SizeEvidence::credible(ALL),
            false,
        );
        let t = iso
            .update(
                3,
                r,
                flags(false, true),
                &SizeEvidence::credible(ALL),
                false,
            )
            .expect("outcome");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }

    #[test]
    fn a_second_fault_joins_through_unisolable_and_leaves_by_its_joint_size() {
        let mut iso = isolator();
        let r = [0.0; 2];
        let torque_only = SizeEvidence::credible([true, false, false]);
        iso.update(0, r, flags(false, true), &torque_only, false);
        iso.update(60, r, flags(false, true), &torque_only, false);
        assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Torque));
        // r1 rises and the torque alone no longer fits; the change is a
        // sensor error's.
        let sensor_added = SizeEvidence {
            misfit: [true, false, false],
            added: [
                FaultSet::of(FaultKind::SpeedSensor),
                FaultSet::EMPTY,
                FaultSet::EMPTY,
            ],
            ..torque_only
        };
        iso.update(100, r, flags(true, true), &sensor_added, false);
        assert!(
            iso.update(140, r, flags(true, true), &sensor_added, false)
                .is_none()
        );
        let t = iso
            .update(150, r, flags(true, true), &sensor_added, false)
            .expect("a second fault: unisolable first");
        assert_eq!(
            t.to,
            DiagnosisState::Unisolable(FaultSet::pair(FaultKind::Torque, FaultKind::SpeedSensor))
        );
        assert_eq!(iso.base_kind(), Some(FaultKind::Torque));
        // The pair is proposed from 160 on and must hold 200 − 50.
        for t in (160..310).step_by(10) {
            assert!(
                iso.update(t, r, flags(true, true), &sensor_added, false)
                    .is_none()
            );
        }
        let t = iso
            .update(310, r, flags(true, true), &sensor_added, false)
            .expect("both identified after the relabel time");
        let both = FaultSet::pair(FaultKind::Torque, FaultKind::SpeedSensor);
        assert_eq!(t.to, DiagnosisState::Multiple(both));
        assert_eq!(t.to.faults(), both);
        // The torque's joint size fades: the sensor alone remains.
        let sensor_left = SizeEvidence {
            pair_significant: [
                FaultSet::EMPTY,
                FaultSet::of(FaultKind::SpeedSensor),
                FaultSet::EMPTY,
            ],
            ..SizeEvidence::default()
        };
        iso.update(400, r, flags(true, true), &sensor_left, false);
        assert!(
            iso.update(550, r, flags(true, true), &sensor_left, false)
                .is_none()
        );
        let t = iso
            .update(600, r, flags(true, true), &sensor_left, false)
            .expect("the remaining kind");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }

    #[test]
    fn a_change_no_single_kind_explains_is_unisolable_among_all_and_a_passing_misfit_returns() {
        let mut iso = isolator();
        let r = [0.0; 2];
        let resistance_only = SizeEvidence::credible([false, true, false]);
        iso.update(0, r, flags(true, false), &resistance_only, false);
        iso.update(60, r, flags(true, false), &resistance_only, false);
        assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Resistance));
        let ambiguous = SizeEvidence {
            misfit: [false, true, false],
            ..resistance_only
        };
        iso.update(100, r, flags(true, true), &ambiguous, false);
        let t = iso
            .update(150, r, flags(true, true), &ambiguous, false)
            .expect("unisolable");
        assert_eq!(t.to, DiagnosisState::Unisolable(FaultSet::ALL));
        // Never joined by a guess: the misfit persists, nothing explains it.
        assert!(
            iso.update(900, r, flags(true, true), &ambiguous, false)
                .is_none()
        );
        // The misfit passes (noise): back to the kind it came from.
        iso.update(910, r, flags(true, false), &resistance_only, false);
        let t = iso
            .update(960, r, flags(true, false), &resistance_only, false)
            .expect("back");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Resistance));
    }

    #[test]
    fn several_faults_from_the_start_are_unisolable_among_all() {
        let mut iso = isolator();
        let r = [0.0; 2];
        let several = SizeEvidence {
            several: true,
            ..SizeEvidence::default()
        };
        iso.update(0, r, flags(true, true), &several, false);
        for t in (10..210).step_by(10) {
            assert!(
                iso.update(t, r, flags(true, true), &several, false)
                    .is_none()
            );
        }
        let t = iso
            .update(210, r, flags(true, true), &several, false)
            .expect("unisolable");
        assert_eq!(t.to, DiagnosisState::Unisolable(FaultSet::ALL));
        assert_eq!(t.to.candidates(), FaultSet::ALL);
        assert!(t.to.faults().is_empty());
    }

    #[test]
    fn fault_sets_hold_what_is_put_in() {
        let set = FaultSet::of(FaultKind::Torque).with(FaultKind::SpeedSensor);
        assert_eq!(set.len(), 2);
        assert!(set.contains(FaultKind::Torque) && !set.contains(FaultKind::Resistance));
        assert_eq!(set.single(), None);
        assert_eq!(
            set.without(FaultKind::Torque).single(),
            Some(FaultKind::SpeedSensor)
        );
        assert_eq!(
            set.iter().collect::<Vec<_>>(),
            vec![FaultKind::Torque, FaultKind::SpeedSensor]
        );
        assert_eq!(
            set.union(FaultSet::of(FaultKind::Resistance)),
            FaultSet::ALL
        );
    }
}
