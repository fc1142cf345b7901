//! Scoring the service's fault events and estimates against the simulator's
//! ground truth: per injected fault and overall, detected or missed,
//! detection delay, isolated kind, false alarms, identification error after
//! settling.
//!
//! An event belongs to the fault of its thruster whose window
//! [start, end + grace) contains it (the latest such fault); an event in no
//! window, or on a thruster with no injected fault, is a false alarm.
//! Commissioning's own events (into it, and from it to healthy) are no
//! fault's and no alarm.

use std::collections::BTreeMap;

use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::convert::{estimate_of, is_active_state, kind_from_wire};
use fleetdiag_proto::v1::{self, DiagnosisState};
use serde::Serialize;

use crate::scenario::{FaultShape, FaultSpec};
use crate::truth::faults_from_truth;

/// How the scorer judges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoringRules {
    /// Settling time after an onset or a discontinuity before errors count, s.
    pub settling_s: f64,
    /// Time after a fault's end during which its events (clearing) still belong to it, s.
    pub grace_s: f64,
}

impl Default for ScoringRules {
    fn default() -> Self {
        Self {
            settling_s: 0.5,
            grace_s: 3.0,
        }
    }
}

/// The score of one injected fault.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultResult {
    /// `vehicle/thruster`.
    pub thruster: String,
    /// Injected kind.
    pub kind: FaultKind,
    /// Onset, s from the run start.
    pub start_s: f64,
    /// End, s from the run start (None: until the run's end).
    pub end_s: Option<f64>,
    /// Amplitude in the kind's unit.
    pub amplitude: f64,
    /// Onset to the first detection, s (None: missed).
    pub detection_delay_s: Option<f64>,
    /// The first isolated kind in the window.
    pub isolated_as: Option<FaultKind>,
    /// Every isolation in the window was the injected kind, and there was one.
    pub isolated_correctly: bool,
    /// Largest |estimate − truth| after settling, % of amplitude.
    pub max_error_pct: Option<f64>,
    /// RMS of the same, %.
    pub rms_error_pct: Option<f64>,
    /// Estimates scored.
    pub estimates_scored: usize,
}

/// An event that belongs to no injected fault.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FalseAlarm {
    /// `vehicle/thruster`.
    pub thruster: String,
    /// Event time, s from the run start.
    pub t_s: f64,
    /// State entered.
    pub to_state: String,
}

/// The whole score.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ScoreReport {
    /// Thrusters with a ground truth.
    pub thrusters: usize,
    /// Per injected fault.
    pub faults: Vec<FaultResult>,
    /// Events attributable to no fault.
    pub false_alarms: Vec<FalseAlarm>,
    /// Fraction of faults detected.
    pub detection_rate: f64,
    /// Fraction of faults isolated correctly.
    pub isolation_rate: f64,
    /// Largest identification error over all faults, %.
    pub worst_error_pct: Option<f64>,
    /// Events seen from thrusters without a ground truth (not scored).
    pub unknown_thruster_events: usize,
}

/// Thresholds a run must meet.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Gate {
    /// Minimum detection rate.
    pub min_detection: Option<f64>,
    /// Minimum correct-isolation rate.
    pub min_isolation: Option<f64>,
    /// Maximum false alarms.
    pub max_false_alarms: Option<usize>,
    /// Maximum identification error, %.
    pub max_error_pct: Option<f64>,
    /// Maximum detection delay, s.
    pub max_delay_s: Option<f64>,
}

impl Gate {
    /// The thresholds the report misses, as sentences.
    pub fn violations(&self, r: &ScoreReport) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(min) = self.min_detection
            && r.detection_rate < min
        {
            v.push(format!("detection rate {:.3} < {min}", r.detection_rate));
        }
        if let Some(min) = self.min_isolation
            && r.isolation_rate < min
        {
            v.push(format!("isolation rate {:.3} < {min}", r.isolation_rate));
        }
        if let Some(max) = self.max_false_alarms
            && r.false_alarms.len() > max
        {
            v.push(format!("{} false alarms > {max}", r.false_alarms.len()));
        }
        if let Some(max) = self.max_error_pct {
            for f in &r.faults {
                if f.max_error_pct.is_none_or(|e| e > max) {
                    v.push(format!(
                        "{} {}: identification error {} > {max}%",
                        f.thruster,
                        f.kind.as_str(),
                        f.max_error_pct
                            .map_or("unmeasured".into(), |e| format!("{e:.2}%"))
                    ));
                }
            }
        }
        if let Some(max) = self.max_delay_s {
            for f in &r.faults {
                if f.detection_delay_s.is_none_or(|d| d > max) {
                    v.push(format!(
                        "{} {}: detection delay over {max} s",
                        f.thruster,
                        f.kind.as_str()
                    ));
                }
            }
        }
        v
    }
}

/// The time of the last discontinuity of the fault at or before t (its
/// onset, or an intermittent switch).
/// Times this close before a fault's edge count as at the edge, s.
const EDGE_TOLERANCE_S: f64 = 1e-6;

fn last_edge(f: &FaultSpec, t_s: f64) -> f64 {
    match f.shape {
        FaultShape::Intermittent { on_s, off_s } => {
            let period = on_s + off_s;
            let x = (t_s - f.start_s).max(0.0);
            let base = f.start_s + (x / period).floor() * period;
            if t_s >= base + on_s {
                base + on_s
            } else {
                base
            }
        }
        _ => f.start_s,
    }
}

/// Whether an event only starts or ends commissioning.
fn commissioning(e: &v1::FaultEvent) -> bool {
    let c = DiagnosisState::Commissioning as i32;
    e.to_state == c || (e.from_state == c && e.to_state == DiagnosisState::Healthy as i32)
}

/// Identification errors of one fault's estimates, % of its amplitude: the
/// one error measure of both scorers (this one on the wire's estimates,
/// [`crate::paper`] on every output of a bank in process).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorStats {
    sum_sq_pct: f64,
    max_pct: Option<f64>,
    count: usize,
}

impl ErrorStats {
    /// Adds one estimate of a fault whose true value was `truth`.
    pub fn add(&mut self, estimate: f64, truth: f64, amplitude: f64) {
        let pct = 100.0 * (estimate - truth).abs() / amplitude.max(f64::MIN_POSITIVE);
        self.sum_sq_pct += pct * pct;
        self.max_pct = Some(self.max_pct.map_or(pct, |m| m.max(pct)));
        self.count += 1;
    }

    /// The largest error, % (None: nothing scored).
    pub fn max_pct(&self) -> Option<f64> {
        self.max_pct
    }

    /// The RMS error, % (None: nothing scored).
    pub fn rms_pct(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_sq_pct / self.count as f64).sqrt())
    }

    /// Estimates scored.
    pub fn count(&self) -> usize {
        self.count
    }
}

/// Scores events and estimates against the ground truths.
pub fn score(
    truths: &[v1::GroundTruth],
    events: &[v1::FaultEvent],
    estimates: &[v1::EstimateUpdate],
    rules: ScoringRules,
) -> ScoreReport {
    // The latest truth per thruster (they are republished).
    let mut by_thruster: BTreeMap<(String, String), &v1::GroundTruth> = BTreeMap::new();
    for t in truths {
        by_thruster.insert((t.vehicle_id.clone(), t.thruster_id.clone()), t);
    }
    let mut report = ScoreReport {
        thrusters: by_thruster.len(),
        ..ScoreReport::default()
    };
    for ((vehicle, thruster), truth) in &by_thruster {
        let mine = |v: &str, t: &str| v == vehicle && t == thruster;
        let mut evs: Vec<&v1::FaultEvent> = events
            .iter()
            .filter(|e| mine(&e.vehicle_id, &e.thruster_id) && !commissioning(e))
            .collect();
        evs.sort_by_key(|e| (e.detection_ns, e.event_sequence));
        let ests: Vec<&v1::EstimateUpdate> = estimates
            .iter()
            .filter(|e| mine(&e.vehicle_id, &e.thruster_id))
            .collect();
        let name = format!("{vehicle}/{thruster}");
        score_thruster(&mut report, &name, truth, &evs, &ests, rules);
    }
    report.unknown_thruster_events = events
        .iter()
        .filter(|e| !by_thruster.contains_key(&(e.vehicle_id.clone(), e.thruster_id.clone())))
        .count();
    report.summarise();
    report
}

/// One thruster's faults (from its truth) against its events, in time
/// order, and its estimates: a result per fault, and the events within no
/// fault's window as false alarms.
fn score_thruster(
    report: &mut ScoreReport,
    name: &str,
    truth: &v1::GroundTruth,
    events: &[&v1::FaultEvent],
    estimates: &[&v1::EstimateUpdate],
    rules: ScoringRules,
) {
    let to_s = |ns: i64| (ns - truth.run_start_ns) as f64 * 1e-9;
    let run_end_s = to_s(truth.run_end_ns);
    let faults = faults_from_truth(truth);
    let window_of = |t: f64| {
        faults
            .iter()
            .enumerate()
            .filter(|(_, f)| t >= f.start_s && t < f.end_s.unwrap_or(f64::INFINITY) + rules.grace_s)
            .max_by(|a, b| a.1.start_s.total_cmp(&b.1.start_s))
            .map(|(i, _)| i)
    };
    let mut per_fault: Vec<Vec<&v1::FaultEvent>> = vec![Vec::new(); faults.len()];
    for e in events {
        let t = to_s(e.detection_ns);
        match window_of(t) {
            Some(i) => per_fault[i].push(e),
            None => report.false_alarms.push(FalseAlarm {
                thruster: name.to_string(),
                t_s: t,
                to_state: DiagnosisState::try_from(e.to_state)
                    .map_or("unknown", |s| s.as_str_name())
                    .to_string(),
            }),
        }
    }
    for (f, evs) in faults.iter().zip(&per_fault) {
        let detection_delay_s = evs
            .iter()
            .find(|e| is_active_state(e.to_state))
            .map(|e| to_s(e.detection_ns) - f.start_s);
        let isolated: Vec<FaultKind> = evs
            .iter()
            .filter(|e| e.to_state == DiagnosisState::Isolated as i32)
            .filter_map(|e| kind_from_wire(v1::FaultKind::try_from(e.kind).ok()?))
            .collect();
        let end = f.end_s.unwrap_or(run_end_s);
        let mut errors = ErrorStats::default();
        for e in estimates {
            let t = to_s(e.t_ns);
            // A sample at an edge, within the rounding of the truth's
            // times through ns, belongs to the new phase.
            if t >= f.start_s
                && t < end
                && t - last_edge(f, t + EDGE_TOLERANCE_S) >= rules.settling_s
            {
                errors.add(estimate_of(e, f.kind), f.value(t), f.amplitude());
            }
        }
        report.faults.push(FaultResult {
            thruster: name.to_string(),
            kind: f.kind,
            start_s: f.start_s,
            end_s: f.end_s,
            amplitude: f.amplitude(),
            detection_delay_s,
            isolated_as: isolated.first().copied(),
            isolated_correctly: !isolated.is_empty() && isolated.iter().all(|&k| k == f.kind),
            max_error_pct: errors.max_pct(),
            rms_error_pct: errors.rms_pct(),
            estimates_scored: errors.count(),
        });
    }
}

impl ScoreReport {
    /// The rates over the faults scored (1 with none) and the worst error.
    fn summarise(&mut self) {
        let rate = |pass: fn(&FaultResult) -> bool| {
            if self.faults.is_empty() {
                1.0
            } else {
                self.faults.iter().filter(|f| pass(f)).count() as f64 / self.faults.len() as f64
            }
        };
        self.detection_rate = rate(|f| f.detection_delay_s.is_some());
        self.isolation_rate = rate(|f| f.isolated_correctly);
        self.worst_error_pct = self
            .faults
            .iter()
            .filter_map(|f| f.max_error_pct)
            .reduce(f64::max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::Scenario;
    use crate::truth::ground_truth;

    fn event(
        v: &str,
        t: &str,
        at_ns: i64,
        to: DiagnosisState,
        kind: v1::FaultKind,
    ) -> v1::FaultEvent {
        v1::FaultEvent {
            vehicle_id: v.into(),
            thruster_id: t.into(),
            detection_ns: at_ns,
            to_state: to as i32,
            kind: kind as i32,
            ..Default::default()
        }
    }

    #[test]
    fn attribution_false_alarms_and_gate() {
        let s = Scenario::paper(2, 3);
        let fleet = s.thrusters().expect("ids");
        let truths: Vec<v1::GroundTruth> = fleet.iter().map(ground_truth).collect();
        let e0 = s.epoch_ns;
        let ns = |t: f64| e0 + (t * 1e9) as i64;
        // auv-1/t1 torque 3–7 s: detected 3.1, isolated 3.15, cleared 7.5.
        let mut events = vec![
            event(
                "auv-1",
                "t1",
                ns(3.1),
                DiagnosisState::Detected,
                v1::FaultKind::None,
            ),
            event(
                "auv-1",
                "t1",
                ns(3.15),
                DiagnosisState::Isolated,
                v1::FaultKind::Torque,
            ),
            event(
                "auv-1",
                "t1",
                ns(7.5),
                DiagnosisState::Cleared,
                v1::FaultKind::None,
            ),
            // auv-2/t2 resistance from 5 s, isolated wrongly.
            event(
                "auv-2",
                "t2",
                ns(5.2),
                DiagnosisState::Isolated,
                v1::FaultKind::SpeedSensor,
            ),
            // A healthy thruster's event and one before an onset.
            event(
                "auv-1",
                "t0",
                ns(1.0),
                DiagnosisState::Detected,
                v1::FaultKind::None,
            ),
            event(
                "auv-1",
                "t1",
                ns(2.0),
                DiagnosisState::Detected,
                v1::FaultKind::None,
            ),
        ];
        let estimates: Vec<v1::EstimateUpdate> = (0..40)
            .map(|k| {
                let t = 3.0 + k as f64 * 0.1;
                v1::EstimateUpdate {
                    vehicle_id: "auv-1".into(),
                    thruster_id: "t1".into(),
                    t_ns: ns(t),
                    torque_nm: crate::scenario::paper_fault(FaultKind::Torque).value(t) * 1.01,
                    ..Default::default()
                }
            })
            .collect();
        let r = score(&truths, &events, &estimates, ScoringRules::default());
        assert_eq!(r.thrusters, 6);
        assert_eq!(r.faults.len(), 2);
        let torque = &r.faults[0];
        assert_eq!(torque.kind, FaultKind::Torque);
        assert!((torque.detection_delay_s.expect("detected") - 0.1).abs() < 1e-6);
        assert!(torque.isolated_correctly);
        let err = torque.max_error_pct.expect("scored");
        assert!((err - 1.0).abs() < 0.01, "{err}");
        assert!(!r.faults[1].isolated_correctly);
        assert_eq!(r.false_alarms.len(), 2);
        assert_eq!(r.isolation_rate, 0.5);
        let gate = Gate {
            min_isolation: Some(1.0),
            max_false_alarms: Some(0),
            ..Gate::default()
        };
        assert_eq!(gate.violations(&r).len(), 2);
        events.retain(|e| e.thruster_id == "t1" && e.detection_ns >= ns(3.0));
        let r = score(&truths, &events, &estimates, ScoringRules::default());
        assert_eq!(r.false_alarms.len(), 0);
        assert!(
            !r.faults[1].isolated_correctly,
            "the resistance fault is now missed"
        );
        assert!(r.faults[1].detection_delay_s.is_none());
    }

    #[test]
    fn intermittent_edges_restart_the_settling() {
        let f = FaultSpec {
            kind: FaultKind::SpeedSensor,
            shape: FaultShape::Intermittent {
                on_s: 1.0,
                off_s: 2.0,
            },
            magnitude: 0.3,
            start_s: 10.0,
            end_s: None,
        };
        assert_eq!(last_edge(&f, 10.5), 10.0);
        assert_eq!(last_edge(&f, 11.5), 11.0);
        assert_eq!(last_edge(&f, 13.2), 13.0);
        assert_eq!(last_edge(&f, 14.1), 14.0);
    }
}
