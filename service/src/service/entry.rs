//! One thruster on a worker: its bank, counters and stream clock, and the
//! status and baseline messages built from them.

use std::time::Instant;

use fleetdiag_fdi::{Bank, FaultKind, Output};
use fleetdiag_proto::convert::{BaselineView, finite};
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1;
use zenoh::key_expr::KeyExpr;

use super::admission::{Admission, BatchStamp, StreamClock};
use super::restore::Restored;
use crate::observe::{self, Reason};
use crate::wire::{self, shown};

/// One thruster on a worker.
#[derive(Debug)]
pub(super) struct Entry {
    pub(super) id: ThrusterId,
    pub(super) bank: Bank,
    /// Sequence and sample-time admission.
    pub(super) clock: StreamClock,
    /// Times the stream restarted (sequence or clock reset) and the bank
    /// re-synchronised onto the new numbering or timeline.
    pub(super) stream_resets: u64,
    pub(super) accepted: u64,
    pub(super) rejected: [u64; Reason::PER_THRUSTER.len()],
    pub(super) events: u64,
    pub(super) event_sequence: u64,
    pub(super) last_seen: Instant,
    pub(super) next_estimate_ns: i64,
    /// The measurement key as declared to this session (see
    /// [`Worker::manage_declarations`]); dropping it undeclares it.
    pub(super) route_key: Option<KeyExpr<'static>>,
    /// The bank's baseline revision and commissioning decile last published.
    pub(super) baseline_published: Option<(u32, u32)>,
    /// The vehicle's presence token vanished.
    pub(super) vehicle_offline: bool,
    /// The bank's model: its content hash and where it came from.
    pub(super) model: (String, v1::ModelSource),
    /// The isolated kind whose converged size was published this episode.
    pub(super) converged: Option<FaultKind>,
    /// The stream's interval was found past the shaft's time constant and
    /// logged (once per bank).
    pub(super) interval_warned: bool,
}

impl Entry {
    /// The stream restarted: the bank re-synchronises (its next sample
    /// re-initialises the observers), counted and logged.
    pub(super) fn stream_reset(&mut self, why: &dyn std::fmt::Display) {
        self.stream_resets += 1;
        self.bank.resynchronise();
        metrics::counter!("fleetdiag_stream_resets_total").increment(1);
        tracing::warn!(thruster = %self.id, "stream reset: {why}");
    }

    pub(super) fn reject(&mut self, reason: Reason, count: u64, detail: &dyn std::fmt::Display) {
        if let Some(slot) = reason.slot() {
            self.rejected[slot] += count;
        }
        observe::dropped(reason, count, Some(&self.id), detail);
    }

    /// A new entry for a stream, continuing its event numbering from `event_sequence`.
    pub(super) fn new(id: ThrusterId, bank: Bank, event_sequence: u64) -> Self {
        Self {
            id,
            bank,
            clock: StreamClock::default(),
            stream_resets: 0,
            accepted: 0,
            rejected: [0; Reason::PER_THRUSTER.len()],
            events: 0,
            event_sequence,
            last_seen: Instant::now(),
            next_estimate_ns: i64::MIN,
            route_key: None,
            baseline_published: None,
            vehicle_offline: false,
            model: (String::new(), v1::ModelSource::Unspecified),
            converged: None,
            interval_warned: false,
        }
    }

    /// Logs once per bank a stream whose interval is past the shaft's time
    /// constant, the range the diagnosis is tested for (README).
    pub(super) fn check_interval(&mut self) {
        if self.interval_warned || !self.bank.interval_past_time_constant() {
            return;
        }
        self.interval_warned = true;
        tracing::warn!(
            thruster = %self.id,
            sample_interval_s = self.bank.sample_interval_s().unwrap_or(0.0),
            shaft_time_constant_s = self.bank.shaft_time_constant_s(),
            "sample interval longer than the shaft's time constant: the odd false alarm on a healthy thruster is possible"
        );
    }

    /// Admits a batch into the stream ([`StreamClock::admit`]) and applies
    /// the verdict to the bank and the counters; false: rejected.
    pub(super) fn admit(&mut self, batch: &v1::MeasurementBatch) -> bool {
        let stamp = BatchStamp {
            sequence: batch.sequence,
            first_t_ns: batch.t_ns.first().copied(),
            last_t_ns: batch.t_ns.last().copied(),
        };
        match self.clock.admit(stamp, self.bank.last_sample_ns()) {
            Admission::Continue => true,
            Admission::Gap { missing } => {
                self.reject(
                    Reason::SequenceGap,
                    missing,
                    &format_args!("{missing} batches missing before {}", batch.sequence),
                );
                self.bank.resynchronise();
                true
            }
            Admission::Reset(why) => {
                self.stream_reset(&why);
                true
            }
            Admission::Repeat { last } => {
                self.reject(
                    Reason::SequenceRepeat,
                    1,
                    &format_args!("sequence {} after {last}", batch.sequence),
                );
                false
            }
        }
    }

    /// The bank's baseline as on the wire.
    pub(super) fn baseline(&self, instance: &str) -> v1::Baseline {
        let b = &self.bank;
        let view = match (b.commissioning_progress(), b.baseline()) {
            (Some(progress), _) => BaselineView::Commissioning(progress),
            (None, Some(base)) => BaselineView::Commissioned(base),
            (None, None) => BaselineView::Datasheet,
        };
        let datasheet = b.datasheet_design().params();
        let t_ns = b.last_sample_ns().unwrap_or(0);
        fleetdiag_proto::convert::baseline_to_wire(&self.id, instance, datasheet, view, t_ns)
    }

    /// The baseline to publish after a batch, if it changed: learned or
    /// restarted, its drift moved, or commissioning gained 10 %.
    pub(super) fn baseline_due(&mut self, instance: &str) -> Option<v1::Baseline> {
        let progress = self.bank.commissioning_progress();
        let decile = progress.map_or(10, |p| (p * 10.0).floor().clamp(0.0, 9.0) as u32);
        let now = (self.bank.baseline_revision(), decile);
        if progress.is_none() && self.bank.baseline().is_none() && self.baseline_published.is_none()
        {
            // Commissioning off: nothing to announce.
            self.baseline_published = Some(now);
            return None;
        }
        if self.baseline_published == Some(now) {
            return None;
        }
        self.baseline_published = Some(now);
        Some(self.baseline(instance))
    }

    pub(super) fn status(
        &self,
        stale: bool,
        instance: &str,
        restored: Option<&Restored>,
    ) -> v1::ThrusterStatus {
        let state = self.bank.state();
        let est = self.bank.estimates();
        let detectable = self.bank.detectable().unwrap_or_default();
        let test_levels = self.bank.test_levels().map(finite);
        let release_levels = self.bank.release_levels();
        let status = v1::ThrusterStatus {
            vehicle_id: self.id.vehicle.clone(),
            thruster_id: self.id.thruster.clone(),
            state: wire::state_to_wire(state) as i32,
            kind: wire::kind_to_wire(state.fault()) as i32,
            torque_nm: shown(state, FaultKind::Torque, est.torque_nm),
            resistance_ohm: shown(state, FaultKind::Resistance, est.resistance_ohm),
            speed_bias_rad_s: shown(state, FaultKind::SpeedSensor, est.speed_bias_rad_s),
            samples_accepted: self.accepted,
            rejected: Reason::PER_THRUSTER
                .iter()
                .zip(&self.rejected)
                .filter(|(_, n)| **n > 0)
                .map(|(r, n)| v1::RejectCount {
                    reason: r.as_str().to_string(),
                    count: *n,
                })
                .collect(),
            last_sample_ns: self.bank.last_sample_ns().unwrap_or(0),
            stale,
            instance_id: instance.to_string(),
            events_published: self.events,
            restored: false,
            last_event_sequence: self.event_sequence,
            stream_resets: self.stream_resets,
            torque_std_error_nm: shown(state, FaultKind::Torque, finite(est.torque_std_nm)),
            resistance_std_error_ohm: shown(
                state,
                FaultKind::Resistance,
                finite(est.resistance_std_ohm),
            ),
            speed_bias_std_error_rad_s: shown(
                state,
                FaultKind::SpeedSensor,
                finite(est.speed_bias_std_rad_s),
            ),
            detectable_torque_nm: detectable.torque_nm,
            detectable_resistance_ohm: detectable.resistance_ohm,
            detectable_speed_bias_rad_s: detectable.speed_bias_rad_s,
            noise_warmup: self.bank.detectable().is_none(),
            input_ramp: self.bank.input_ramp(),
            faults: wire::fault_estimates(state, &est),
            candidates: wire::candidates(state),
            baseline: Some(self.baseline(instance)),
            vehicle_offline: self.vehicle_offline,
            model_hash: self.model.0.clone(),
            model_source: self.model.1 as i32,
            r1_test_level: test_levels[0],
            r2_test_level: test_levels[1],
            r1_release_level: release_levels[0],
            r2_release_level: release_levels[1],
            sample_interval_s: self.bank.sample_interval_s().unwrap_or(0.0),
            shaft_time_constant_s: finite(self.bank.shaft_time_constant_s()),
        };
        match restored {
            Some(r) => r.overlay(status),
            None => status,
        }
    }
}

/// Whether an isolated fault's size has converged at this output, the first
/// time in its episode: its standard error is at most 5 % of its size, or a
/// tenth of the smallest detectable fault of its kind.
pub(super) fn converged_due(entry: &mut Entry, out: &Output) -> bool {
    let fleetdiag_fdi::DiagnosisState::Isolated(kind) = out.state else {
        entry.converged = None;
        return false;
    };
    if entry.converged == Some(kind) {
        return false;
    }
    let (size, _) = out.estimates.of(kind);
    let std_error = out.estimates.std_error_of(kind);
    let detectable = entry
        .bank
        .detectable()
        .map_or(f64::INFINITY, |d| match kind {
            FaultKind::Torque => d.torque_nm,
            FaultKind::Resistance => d.resistance_ohm,
            FaultKind::SpeedSensor => d.speed_bias_rad_s,
        });
    let converged =
        std_error.is_finite() && (std_error <= 0.05 * size.abs() || std_error <= 0.1 * detectable);
    if converged {
        entry.converged = Some(kind);
    }
    converged
}

/// Decimation of estimate updates by sample time, while a fault is active.
pub(super) fn estimate_due(entry: &mut Entry, out: &Output, interval_ns: i64) -> bool {
    if !out.state.is_active() {
        entry.next_estimate_ns = i64::MIN;
        return false;
    }
    if out.t_ns >= entry.next_estimate_ns {
        entry.next_estimate_ns = out.t_ns.saturating_add(interval_ns);
        return true;
    }
    false
}
