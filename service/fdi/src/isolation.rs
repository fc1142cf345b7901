//! Fault isolation by the matrix of syndromes (Section 4), with debounce
//! and evidence.
//!
//! The residual flags come from the sequential tests of
//! [`crate::sequential`] (a flag is itself evidence of a change, never a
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

/// The diagnosis state of one thruster.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DiagnosisState {
    /// No residual above its threshold.
    Healthy,
    /// A residual is above its threshold; the pattern is not yet stable.
    Detected,
    /// A stable pattern equal to the fault's syndrome column.
    Isolated(FaultKind),
    /// A stable pattern that matches no column of S.
    Unisolable,
    /// A fault was active and every residual has been quiet since.
    Cleared,
}

impl DiagnosisState {
    /// Stable lower-case name: healthy/detected/isolated/unisolable/cleared.
    pub fn as_str(self) -> &'static str {
        match self {
            DiagnosisState::Healthy => "healthy",
            DiagnosisState::Detected => "detected",
            DiagnosisState::Isolated(_) => "isolated",
            DiagnosisState::Unisolable => "unisolable",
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

    /// Whether a fault is being reported (detected, isolated or unisolable).
    pub fn is_active(self) -> bool {
        matches!(
            self,
            DiagnosisState::Detected | DiagnosisState::Isolated(_) | DiagnosisState::Unisolable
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

/// The isolation state machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Isolator {
    state: DiagnosisState,
    flags: [bool; RESIDUALS],
    pattern_since_ns: i64,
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
        let mut found = None;
        for (j, col) in self.columns.iter().enumerate() {
            if *col == pattern {
                if found.is_some() {
                    return Some(DiagnosisState::Unisolable);
                }
                found = Some(FaultKind::ALL[j]);
            }
        }
        match found {
            None => Some(DiagnosisState::Unisolable),
            Some(kind) if credible[kind.column()] => Some(DiagnosisState::Isolated(kind)),
            Some(_) => None,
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
    /// transition) and which kinds the identified sizes support. With
    /// `frozen` (warm-up after a (re-)initialisation, or the noise still
    /// being measured) the flags are tracked but no transition happens and
    /// the debounce restarts.
    #[inline]
    pub fn update(
        &mut self,
        t_ns: i64,
        residuals: [f64; RESIDUALS],
        flags: [bool; RESIDUALS],
        credible: [bool; 3],
        frozen: bool,
    ) -> Option<Transition> {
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
        let next = match self.state {
            DiagnosisState::Healthy | DiagnosisState::Cleared if any => {
                self.onset_ns = t_ns;
                DiagnosisState::Detected
            }
            DiagnosisState::Healthy | DiagnosisState::Cleared => self.state,
            _ if quiet => DiagnosisState::Cleared,
            DiagnosisState::Isolated(kind) if any && stable && self.fading(kind) => self.state,
            DiagnosisState::Isolated(_) if any && held >= self.timing.relabel_ns => {
                match self.outcome(credible) {
                    Some(DiagnosisState::Isolated(other)) => DiagnosisState::Isolated(other),
                    _ => self.state,
                }
            }
            DiagnosisState::Isolated(_) => self.state,
            _ if any && stable => self.outcome(credible).unwrap_or(self.state),
            _ => self.state,
        };
        if next == self.state {
            return None;
        }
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
        assert!(iso.update(0, r, flags(false, false), ALL, false).is_none());
        let t = iso
            .update(10, r, flags(false, true), ALL, false)
            .expect("detected");
        assert_eq!(t.to, DiagnosisState::Detected);
        assert!(iso.update(40, r, flags(false, true), ALL, false).is_none());
        let t = iso
            .update(60, r, flags(false, true), ALL, false)
            .expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Torque));
        assert_eq!(t.onset_ns, 10);
        assert!(iso.update(300, r, flags(false, true), ALL, false).is_none());
        assert!(
            iso.update(310, r, flags(false, false), ALL, false)
                .is_none()
        );
        let t = iso
            .update(420, r, flags(false, false), ALL, false)
            .expect("cleared");
        assert_eq!(t.to, DiagnosisState::Cleared);
    }

    #[test]
    fn a_kind_the_sizes_do_not_support_waits_in_detected() {
        let mut iso = isolator();
        let r = [0.0; 2];
        iso.update(0, r, flags(true, false), [true, false, true], false);
        assert!(
            iso.update(100, r, flags(true, false), [true, false, true], false)
                .is_none(),
            "resistance not credible: stays detected"
        );
        assert_eq!(iso.state(), DiagnosisState::Detected);
        iso.update(110, r, flags(true, true), [true, false, true], false);
        let t = iso
            .update(170, r, flags(true, true), [true, false, true], false)
            .expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }

    #[test]
    fn relabelling_needs_the_longer_hold_and_credibility() {
        let mut iso = isolator();
        let r = [0.0; 2];
        iso.update(0, r, flags(false, true), ALL, false);
        iso.update(60, r, flags(false, true), ALL, false);
        assert_eq!(iso.state(), DiagnosisState::Isolated(FaultKind::Torque));
        // A flag on r1 (noise) on top: the sensor is not credible, no relabel.
        let no_sensor = [true, true, false];
        iso.update(100, r, flags(true, true), no_sensor, false);
        assert!(
            iso.update(400, r, flags(true, true), no_sensor, false)
                .is_none()
        );
        // Credible, but not held for the relabel time yet.
        iso.update(410, r, flags(false, true), ALL, false);
        iso.update(420, r, flags(true, true), ALL, false);
        assert!(iso.update(500, r, flags(true, true), ALL, false).is_none());
        let t = iso
            .update(620, r, flags(true, true), ALL, false)
            .expect("relabel");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
        // (1,0) is a subset of the speed sensor's (1,1): a fading signature.
        iso.update(630, r, flags(true, false), ALL, false);
        assert!(
            iso.update(1000, r, flags(true, false), ALL, false)
                .is_none()
        );
    }

    #[test]
    fn frozen_never_transitions() {
        let mut iso = isolator();
        assert!(
            iso.update(0, [0.0; 2], flags(true, true), ALL, true)
                .is_none()
        );
        assert!(
            iso.update(1000, [0.0; 2], flags(true, true), ALL, true)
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
        iso.update(0, r, flags(true, false), ALL, false);
        let t = iso
            .update(1, r, flags(true, false), ALL, false)
            .expect("outcome");
        // Columns 0 and 1 share the pattern (1,0): not isolable.
        assert_eq!(t.to, DiagnosisState::Unisolable);
        iso.update(2, r, flags(false, true), ALL, false);
        let t = iso
            .update(3, r, flags(false, true), ALL, false)
            .expect("outcome");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }
}
