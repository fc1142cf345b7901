//! Fault isolation by the matrix of syndromes (Section 4) with debounce and
//! hysteresis.
//!
//! Each residual raises its flag above its threshold and releases it below
//! `hysteresis × threshold`. The flags form a pattern over the residuals; a
//! pattern that has held for the debounce time is matched against the
//! columns of S. The states are
//!
//! ```text
//! Healthy ──flag──▶ Detected ──stable pattern = column j──▶ Isolated(j)
//!                      │     └─stable pattern, no column──▶ Unisolable
//!                      └──quiet──▶ Cleared ◀──quiet── Isolated / Unisolable
//! ```
//!
//! and an isolated fault whose pattern gains a flag and settles on another
//! column is re-isolated (a pattern that only loses flags is the fault's
//! signature fading as it ends: the residuals decay at different speeds). Cleared behaves like Healthy until the next detection.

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
    /// Release level as a fraction of the threshold.
    pub hysteresis: f64,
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

    fn outcome(&self) -> DiagnosisState {
        let pattern = self.pattern();
        let mut found = None;
        for (j, col) in self.columns.iter().enumerate() {
            if *col == pattern {
                if found.is_some() {
                    return DiagnosisState::Unisolable;
                }
                found = Some(FaultKind::ALL[j]);
            }
        }
        found.map_or(DiagnosisState::Unisolable, DiagnosisState::Isolated)
    }

    /// Whether the pattern is a strict subset of the isolated fault's
    /// column: its signature fading as the fault ends (the residuals decay
    /// at different speeds), not a different fault.
    fn fading(&self, kind: FaultKind) -> bool {
        let column = self.columns[kind.column()];
        let pattern = self.pattern();
        pattern != column && pattern.iter().zip(&column).all(|(&p, &c)| p <= c)
    }

    /// Feeds the residuals of one sample. With `frozen` (warm-up after a
    /// (re-)initialisation, or threshold learning) the flags are tracked but
    /// no transition happens and the debounce restarts.
    #[inline]
    pub fn update(
        &mut self,
        t_ns: i64,
        residuals: [f64; RESIDUALS],
        thresholds: [f64; RESIDUALS],
        frozen: bool,
    ) -> Option<Transition> {
        let mut changed = false;
        for i in 0..RESIDUALS {
            let level = residuals[i].abs();
            let flag = if self.flags[i] {
                level >= self.timing.hysteresis * thresholds[i]
            } else {
                level > thresholds[i]
            };
            changed |= flag != self.flags[i];
            self.flags[i] = flag;
        }
        if changed || frozen {
            self.pattern_since_ns = t_ns;
        }
        let any = self.flags.iter().any(|&f| f);
        if any {
            self.quiet_since_ns = None;
        } else if self.quiet_since_ns.is_none() || frozen {
            self.quiet_since_ns = Some(t_ns);
        }
        if frozen {
            return None;
        }
        let stable = t_ns.saturating_sub(self.pattern_since_ns) >= self.timing.debounce_ns;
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
            _ if any && stable => self.outcome(),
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

    fn isolator() -> Isolator {
        let s = SyndromeMatrix {
            rows: vec![vec![0, 1, 1], vec![1, 0, 1]],
        };
        Isolator::new(
            &s,
            IsolationTiming {
                debounce_ns: 50,
                clear_after_ns: 100,
                hysteresis: 0.5,
            },
        )
    }

    #[test]
    fn debounce_then_isolate_then_clear() {
        let mut iso = isolator();
        let th = [1.0, 1.0];
        assert!(iso.update(0, [0.0, 0.0], th, false).is_none());
        let t = iso.update(10, [0.0, 2.0], th, false).expect("detected");
        assert_eq!(t.to, DiagnosisState::Detected);
        assert!(
            iso.update(40, [0.0, 2.0], th, false).is_none(),
            "not yet stable"
        );
        let t = iso.update(60, [0.0, 2.0], th, false).expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Torque));
        assert_eq!(t.onset_ns, 10);
        // Hysteresis: 0.6 is below the threshold but above the release level.
        assert!(iso.update(100, [0.0, 0.6], th, false).is_none());
        assert!(iso.update(300, [0.0, 0.6], th, false).is_none());
        assert!(iso.update(310, [0.0, 0.4], th, false).is_none());
        let t = iso.update(420, [0.0, 0.1], th, false).expect("cleared");
        assert_eq!(t.to, DiagnosisState::Cleared);
    }

    #[test]
    fn unstable_pattern_waits_and_reisolates() {
        let mut iso = isolator();
        let th = [1.0, 1.0];
        iso.update(0, [2.0, 0.0], th, false);
        iso.update(30, [2.0, 2.0], th, false);
        assert_eq!(iso.state(), DiagnosisState::Detected);
        let t = iso.update(80, [2.0, 2.0], th, false).expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
        // (1,0) is a subset of the speed sensor's (1,1): a fading signature.
        iso.update(90, [2.0, 0.0], th, false);
        assert!(
            iso.update(140, [2.0, 0.0], th, false).is_none(),
            "fading, kept"
        );
        // A new flag on top of an isolated fault's column re-isolates.
        let mut iso = isolator();
        iso.update(0, [2.0, 0.0], th, false);
        let t = iso.update(60, [2.0, 0.0], th, false).expect("isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::Resistance));
        iso.update(70, [2.0, 2.0], th, false);
        let t = iso.update(130, [2.0, 2.0], th, false).expect("re-isolated");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
    }

    #[test]
    fn frozen_never_transitions() {
        let mut iso = isolator();
        assert!(iso.update(0, [5.0, 5.0], [1.0, 1.0], true).is_none());
        assert!(iso.update(1000, [5.0, 5.0], [1.0, 1.0], true).is_none());
        assert_eq!(iso.state(), DiagnosisState::Healthy);
    }

    #[test]
    fn a_pattern_matching_no_column_is_unisolable() {
        let s = SyndromeMatrix {
            rows: vec![vec![1, 1, 0], vec![0, 0, 1]],
        };
        let mut iso = Isolator::new(
            &s,
            IsolationTiming {
                debounce_ns: 1,
                clear_after_ns: 100,
                hysteresis: 0.5,
            },
        );
        iso.update(0, [2.0, 0.0], [1.0, 1.0], false);
        let t = iso
            .update(1, [2.0, 0.0], [1.0, 1.0], false)
            .expect("outcome");
        // Columns 0 and 1 share the pattern (1,0): not isolable.
        assert_eq!(t.to, DiagnosisState::Unisolable);
        iso.update(2, [0.0, 2.0], [1.0, 1.0], false);
        let t = iso
            .update(3, [0.0, 2.0], [1.0, 1.0], false)
            .expect("outcome");
        assert_eq!(t.to, DiagnosisState::Isolated(FaultKind::SpeedSensor));
        iso.update(4, [2.0, 2.0], [1.0, 1.0], false);
        let t = iso
            .update(5, [2.0, 2.0], [1.0, 1.0], false)
            .expect("outcome");
        assert_eq!(t.to, DiagnosisState::Unisolable, "(1,1) is no column");
    }
}
