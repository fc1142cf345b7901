//! The last events restored from the store of a previous run: every
//! stored thruster is shown in the status (its last state and event
//! sequence) until this run's bank takes over; an active fault until the
//! bank confirms or clears it.

use std::collections::HashMap;

use fleetdiag_fdi::Output;
use fleetdiag_proto::convert::is_active_state;
use fleetdiag_proto::v1;

use super::entry::Entry;
use crate::wire;

/// A thruster's last event carried over from the store of a previous run
/// (or, in a group, from the member it moved from), not yet superseded by
/// this run's bank: an active fault until confirmed or cleared.
#[derive(Debug)]
pub(super) struct Restored {
    /// The last stored event.
    pub(super) event: v1::FaultEvent,
    /// Sample time of the new bank's first sample after its noise warm-up, ns.
    pub(super) first_sample_ns: Option<i64>,
}

impl Restored {
    /// A status showing the restored fault instead of the (healthy) new bank.
    pub(super) fn overlay(&self, mut s: v1::ThrusterStatus) -> v1::ThrusterStatus {
        let e = &self.event;
        s.state = e.to_state;
        s.kind = e.kind;
        s.torque_nm = 0.0;
        s.resistance_ohm = 0.0;
        s.speed_bias_rad_s = 0.0;
        match v1::FaultKind::try_from(e.kind) {
            Ok(v1::FaultKind::Torque) => s.torque_nm = e.magnitude,
            Ok(v1::FaultKind::Resistance) => s.resistance_ohm = e.magnitude,
            Ok(v1::FaultKind::SpeedSensor) => s.speed_bias_rad_s = e.magnitude,
            _ => {}
        }
        s.restored = true;
        s.last_event_sequence = s.last_event_sequence.max(e.event_sequence);
        s
    }

    /// The status of a restored thruster no sample has reached yet.
    pub(super) fn status(&self, instance: &str) -> v1::ThrusterStatus {
        self.overlay(v1::ThrusterStatus {
            vehicle_id: self.event.vehicle_id.clone(),
            thruster_id: self.event.thruster_id.clone(),
            last_sample_ns: self.event.detection_ns,
            instance_id: instance.to_string(),
            ..Default::default()
        })
    }
}

/// Resolves a restored fault against the new bank: the bank's own events
/// supersede it; a bank healthy for `confirm_ns` of sample time after its
/// noise warm-up clears it with an event (restored state → CLEARED).
pub(super) fn settle_restored(
    restored: &mut HashMap<Box<str>, Restored>,
    stream: &str,
    entry: &mut Entry,
    out: &Output,
    events: &mut Vec<v1::FaultEvent>,
    confirm_ns: i64,
    instance: &str,
) {
    let Some(r) = restored.get_mut(stream) else {
        return;
    };
    // The bank's own events supersede it; a thruster whose last stored
    // event was not an active fault has nothing to confirm.
    if !events.is_empty() || !is_active_state(r.event.to_state) {
        restored.remove(stream);
        return;
    }
    // A bank still measuring its noise declares nothing: its healthy
    // state says nothing about the fault yet.
    if entry.bank.detectable().is_none() {
        return;
    }
    let first = *r.first_sample_ns.get_or_insert(out.t_ns);
    if out.state == fleetdiag_fdi::DiagnosisState::Healthy
        && out.t_ns.saturating_sub(first) >= confirm_ns
    {
        entry.event_sequence += 1;
        events.push(wire::restored_cleared_event(
            &entry.id,
            entry.event_sequence,
            &r.event,
            out,
            instance,
        ));
        tracing::info!(thruster = %entry.id, "restored fault cleared by the new bank");
        restored.remove(stream);
    }
}
