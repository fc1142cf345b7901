//! Conversions between the core's types and the fleetdiag.v1 messages.

use fleetdiag_fdi::{DiagnosisState, Estimates, FaultKind, Output, Sample, Transition};
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1;

use fleetdiag_proto::convert::finite;
pub use fleetdiag_proto::convert::{
    ModelError, kind_from_wire, kind_to_wire, model_from_wire, model_to_wire, state_to_wire,
};

/// The samples of a decoded batch (columns of equal length, checked by the
/// decoder), written into `out` (cleared first, capacity reused).
///
/// The whole batch is converted before the first step on purpose: a
/// `Sample` assembled from five columns just before `Bank::step` reads it
/// is still in the store buffer, and the step's wider loads of adjacent
/// fields then miss store-to-load forwarding and stall
/// (docs/performance.md, "The service path").
pub fn samples_into(b: &v1::MeasurementBatch, out: &mut Vec<Sample>) {
    out.clear();
    out.extend(
        b.t_ns
            .iter()
            .zip(&b.input_v)
            .zip(&b.omega_rad_s)
            .zip(&b.current_a)
            .zip(&b.eta_m_s)
            .map(
                |((((&t_ns, &input_v), &omega_rad_s), &current_a), &eta_m_s)| Sample {
                    t_ns,
                    input_v,
                    omega_rad_s,
                    current_a,
                    eta_m_s,
                },
            ),
    );
}

/// The identified faults of a state: one when isolated, two when multiple.
pub fn fault_estimates(state: DiagnosisState, estimates: &Estimates) -> Vec<v1::FaultEstimate> {
    state
        .faults()
        .iter()
        .map(|k| {
            let (magnitude, unit) = estimates.of(k);
            v1::FaultEstimate {
                kind: kind_to_wire(Some(k)) as i32,
                magnitude: finite(magnitude),
                magnitude_unit: unit.to_string(),
                magnitude_std_error: finite(estimates.std_error_of(k)),
            }
        })
        .collect()
}

/// The candidate kinds of an unisolable state (empty otherwise).
pub fn candidates(state: DiagnosisState) -> Vec<i32> {
    state
        .candidates()
        .iter()
        .map(|k| kind_to_wire(Some(k)) as i32)
        .collect()
}

/// A fault event from a transition.
pub fn fault_event(
    id: &ThrusterId,
    sequence: u64,
    tr: &Transition,
    out: &Output,
    instance: &str,
) -> v1::FaultEvent {
    let kind = tr.to.fault();
    let (magnitude, unit) = kind.map_or((0.0, ""), |k| out.estimates.of(k));
    let std_error = kind.map_or(0.0, |k| out.estimates.std_error_of(k));
    v1::FaultEvent {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        event_sequence: sequence,
        from_state: state_to_wire(tr.from) as i32,
        to_state: state_to_wire(tr.to) as i32,
        kind: kind_to_wire(kind) as i32,
        onset_ns: tr.onset_ns,
        detection_ns: tr.at_ns,
        r1_a: finite(tr.residuals[0]),
        r2_rad_s: finite(tr.residuals[1]),
        r1_threshold_a: finite(out.thresholds[0]),
        r2_threshold_rad_s: finite(out.thresholds[1]),
        syndrome: tr.pattern.iter().map(|&b| u32::from(b)).collect(),
        magnitude: finite(magnitude),
        magnitude_unit: unit.to_string(),
        instance_id: instance.to_string(),
        magnitude_std_error: finite(std_error),
        faults: fault_estimates(tr.to, &out.estimates),
        candidates: candidates(tr.to),
        model_changed: false,
    }
}

/// The event that ends a thruster's episode when its model changed: the
/// old bank's state → HEALTHY (the new bank's), at its last sample time.
pub fn model_changed_event(
    id: &ThrusterId,
    sequence: u64,
    old_state: DiagnosisState,
    last_sample_ns: i64,
    instance: &str,
) -> v1::FaultEvent {
    v1::FaultEvent {
        model_changed: true,
        ..state_event(
            id,
            sequence,
            state_to_wire(old_state) as i32,
            v1::DiagnosisState::Healthy,
            last_sample_ns,
            instance,
        )
    }
}

/// An event of a change of state without a fault kind or size, the
/// fields every event carries set.
fn state_event(
    id: &ThrusterId,
    sequence: u64,
    from_state: i32,
    to_state: v1::DiagnosisState,
    detection_ns: i64,
    instance: &str,
) -> v1::FaultEvent {
    v1::FaultEvent {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        event_sequence: sequence,
        from_state,
        to_state: to_state as i32,
        kind: v1::FaultKind::None as i32,
        detection_ns,
        instance_id: instance.to_string(),
        ..Default::default()
    }
}

/// A model's content hash: FNV-1a over the JSON of its parameters and bank
/// configuration (serde's field order is the declaration order: stable for
/// one build and across builds of the same fields), 16 hex digits.
pub fn model_hash(
    params: &fleetdiag_fdi::ThrusterParams,
    config: &fleetdiag_fdi::BankConfig,
) -> String {
    let text = serde_json::to_string(&(params, config)).unwrap_or_default();
    format!("{:016x}", crate::stable_hash::fnv1a(text.bytes()))
}

/// `value` if the state identifies `kind` (or names it a candidate), else
/// 0: the other observers' outputs are not sizes (a quiet thruster's are
/// noise; under a resistance fault SO3's reads hundreds of rad/s).
pub fn shown(state: DiagnosisState, kind: FaultKind, value: f64) -> f64 {
    if state.faults().contains(kind) || state.candidates().contains(kind) {
        value
    } else {
        0.0
    }
}

/// An estimate update from an output: the sizes of the identified or
/// candidate kinds ([`shown`]).
pub fn estimate_update(id: &ThrusterId, out: &Output, instance: &str) -> v1::EstimateUpdate {
    let (state, est) = (out.state, &out.estimates);
    let sized = |kind, value: f64| shown(state, kind, finite(value));
    v1::EstimateUpdate {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        t_ns: out.t_ns,
        state: state_to_wire(state) as i32,
        kind: kind_to_wire(state.fault()) as i32,
        torque_nm: sized(FaultKind::Torque, est.torque_nm),
        resistance_ohm: sized(FaultKind::Resistance, est.resistance_ohm),
        speed_bias_rad_s: sized(FaultKind::SpeedSensor, est.speed_bias_rad_s),
        r1_a: finite(out.residuals[0]),
        r2_rad_s: finite(out.residuals[1]),
        instance_id: instance.to_string(),
        torque_std_error_nm: sized(FaultKind::Torque, est.torque_std_nm),
        resistance_std_error_ohm: sized(FaultKind::Resistance, est.resistance_std_ohm),
        speed_bias_std_error_rad_s: sized(FaultKind::SpeedSensor, est.speed_bias_std_rad_s),
        converged: false,
    }
}

/// The event that clears a fault restored from the store once the new bank
/// has confirmed the thruster healthy (restored state → CLEARED).
pub fn restored_cleared_event(
    id: &ThrusterId,
    sequence: u64,
    restored: &v1::FaultEvent,
    out: &Output,
    instance: &str,
) -> v1::FaultEvent {
    v1::FaultEvent {
        onset_ns: restored.onset_ns,
        r1_a: finite(out.residuals[0]),
        r2_rad_s: finite(out.residuals[1]),
        r1_threshold_a: finite(out.thresholds[0]),
        r2_threshold_rad_s: finite(out.thresholds[1]),
        syndrome: vec![0; out.residuals.len()],
        ..state_event(
            id,
            sequence,
            restored.to_state,
            v1::DiagnosisState::Cleared,
            out.t_ns,
            instance,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_take_each_field_from_its_own_column() {
        let batch = v1::MeasurementBatch {
            t_ns: vec![10, 20, 30],
            input_v: vec![1.0, 2.0, 3.0],
            omega_rad_s: vec![11.0, 12.0, 13.0],
            current_a: vec![21.0, 22.0, 23.0],
            eta_m_s: vec![31.0, 32.0, 33.0],
            ..Default::default()
        };
        // A reused buffer: what it held before is gone.
        let mut out = vec![Sample {
            t_ns: -1,
            input_v: 0.0,
            omega_rad_s: 0.0,
            current_a: 0.0,
            eta_m_s: 0.0,
        }];
        samples_into(&batch, &mut out);
        let expected: Vec<Sample> = (0..3)
            .map(|i| Sample {
                t_ns: batch.t_ns[i],
                input_v: batch.input_v[i],
                omega_rad_s: batch.omega_rad_s[i],
                current_a: batch.current_a[i],
                eta_m_s: batch.eta_m_s[i],
            })
            .collect();
        assert_eq!(out, expected);
    }

    /// Under an isolated resistance fault SO3's output is far from a size:
    /// the estimate update carries the resistance and 0 for the others.
    #[test]
    fn an_estimate_update_carries_only_the_identified_kinds_sizes() {
        use fleetdiag_fdi::{Bank, BankConfig, ThrusterParams};
        use fleetdiag_sim::scenario::{FaultSpec, ThrusterRun};
        let fault = FaultSpec::step(FaultKind::Resistance, 0.1, 2.0, None);
        let run = ThrusterRun::paper(vec![fault], 1000.0);
        let config = BankConfig::default().datasheet();
        let mut bank = Bank::new(ThrusterParams::PAPER, config).expect("bank");
        let id = ThrusterId::new("auv-1", "t0").expect("id");
        let mut checked = 0;
        run.simulate(|rec| {
            let Ok(out) = bank.step(&rec.sample) else {
                return;
            };
            let update = estimate_update(&id, &out, "test");
            if out.state == DiagnosisState::Isolated(FaultKind::Resistance) {
                checked += 1;
                assert_eq!(update.resistance_ohm, out.estimates.resistance_ohm);
                assert!(update.resistance_std_error_ohm > 0.0);
                assert_eq!(
                    [update.torque_nm, update.speed_bias_rad_s],
                    [0.0, 0.0],
                    "{out:?}"
                );
                assert_eq!(update.speed_bias_std_error_rad_s, 0.0);
            } else if out.state == DiagnosisState::Healthy {
                assert_eq!(update.resistance_ohm, 0.0);
            }
        });
        assert!(checked > 1000, "isolated for {checked} samples");
    }
}
