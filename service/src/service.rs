//! The fleet service: subscribes to every thruster's measurements, runs one
//! observer bank per thruster on a worker chosen by hashing its id, and
//! publishes fault events, estimates and statuses.
//!
//! ```text
//! zenoh subscriber callback ── parse key, decode once ── try_send ──▶ worker i (bounded queue)
//!   (never blocks: a full queue drops the newest batch, counted)        owns its banks, no shared lock
//! status queryable ── control channel of every worker ──▶ replies
//! worker ── events ──▶ journal: commit to the store, then publish
//! history queryable ── reads the store
//! ```

use std::collections::HashMap;
use std::future::Future;
use std::hash::BuildHasher;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleetdiag_fdi::{Bank, BankDesign, Output};
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, FleetChannel, FleetKey, ThrusterId};
use fleetdiag_proto::v1;
use tokio::sync::{mpsc, oneshot};
use zenoh::bytes::ZBytes;
use zenoh::key_expr::{KeyExpr, OwnedKeyExpr, keyexpr};
use zenoh::qos::CongestionControl;

use crate::config::LoadedConfig;
use crate::journal::{self, JournalSender};
use crate::observe::{self, Reason};
use crate::store::{EventStore, HistoryRange};
use crate::wire;
use fleetdiag_proto::convert::{BaselineView, finite};

/// Work for a worker, in arrival order. The payload travels undecoded (a
/// reference-counted buffer, no copy) and is decoded once, by its worker,
/// into a reused batch: the receive path does no allocation and no parsing
/// beyond the key.
#[derive(Debug)]
enum Work {
    Payload {
        key: KeyExpr<'static>,
        payload: ZBytes,
        received: Instant,
    },
    Shutdown {
        done: oneshot::Sender<()>,
    },
}

/// Out-of-band requests, answered even when the work queue is full.
#[derive(Debug)]
enum Control {
    Status {
        selector: OwnedKeyExpr,
        reply: oneshot::Sender<Vec<v1::ThrusterStatus>>,
    },
    /// Re-commission the matching thrusters; replies with their baselines.
    Recommission {
        selector: OwnedKeyExpr,
        reply: oneshot::Sender<Vec<v1::Baseline>>,
    },
}

/// One thruster on a worker.
#[derive(Debug)]
struct Entry {
    id: ThrusterId,
    bank: Bank,
    last_sequence: Option<u64>,
    /// Consecutive batches rejected whole because their time went backwards.
    backwards_batches: u32,
    /// Consecutive batches rejected as sequence repeats.
    repeat_batches: u32,
    /// Times the stream restarted (sequence or clock reset) and the bank
    /// re-synchronised onto the new numbering or timeline.
    stream_resets: u64,
    accepted: u64,
    rejected: [u64; Reason::PER_THRUSTER.len()],
    events: u64,
    event_sequence: u64,
    last_seen: Instant,
    next_estimate_ns: i64,
    /// The measurement key as declared to this session (see
    /// [`Worker::manage_declarations`]); dropping it undeclares it.
    route_key: Option<KeyExpr<'static>>,
    /// The bank's baseline revision and commissioning decile last published.
    baseline_published: Option<(u32, u32)>,
}

/// Consecutive whole batches behind the bank's last sample time, or
/// numbered at or below the last batch with older samples, after which the
/// stream is taken to have restarted (they are rejected until then).
const RESET_AFTER_BATCHES: u32 = 3;

/// Largest forward jump of a batch sequence counted as lost batches; a larger
/// one is a new numbering (a stream reset).
const MAX_PLAUSIBLE_GAP: u64 = 1 << 32;

impl Entry {
    /// The stream restarted: the bank re-synchronises (its next sample
    /// re-initialises the observers), counted and logged.
    fn stream_reset(&mut self, why: &dyn std::fmt::Display) {
        self.stream_resets += 1;
        self.bank.resynchronise();
        metrics::counter!("fleetdiag_stream_resets_total").increment(1);
        tracing::warn!(thruster = %self.id, "stream reset: {why}");
    }

    fn reject(&mut self, reason: Reason, count: u64, detail: &dyn std::fmt::Display) {
        if let Some(slot) = reason.slot() {
            self.rejected[slot] += count;
        }
        observe::dropped(reason, count, Some(&self.id), detail);
    }

    /// The bank's baseline as on the wire.
    fn baseline(&self, instance: &str) -> v1::Baseline {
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
    fn baseline_due(&mut self, instance: &str) -> Option<v1::Baseline> {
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

    fn status(
        &self,
        stale: bool,
        instance: &str,
        restored: Option<&Restored>,
    ) -> v1::ThrusterStatus {
        let state = self.bank.state();
        let est = self.bank.estimates();
        let detectable = self.bank.detectable().unwrap_or_default();
        let status = v1::ThrusterStatus {
            vehicle_id: self.id.vehicle.clone(),
            thruster_id: self.id.thruster.clone(),
            state: wire::state_to_wire(state) as i32,
            kind: wire::kind_to_wire(state.fault()) as i32,
            torque_nm: est.torque_nm,
            resistance_ohm: est.resistance_ohm,
            speed_bias_rad_s: est.speed_bias_rad_s,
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
            torque_std_error_nm: finite(est.torque_std_nm),
            resistance_std_error_ohm: finite(est.resistance_std_ohm),
            speed_bias_std_error_rad_s: finite(est.speed_bias_std_rad_s),
            detectable_torque_nm: detectable.torque_nm,
            detectable_resistance_ohm: detectable.resistance_ohm,
            detectable_speed_bias_rad_s: detectable.speed_bias_rad_s,
            noise_warmup: self.bank.detectable().is_none(),
            input_ramp: self.bank.input_ramp(),
            faults: wire::fault_estimates(state, &est),
            candidates: wire::candidates(state),
            baseline: Some(self.baseline(instance)),
        };
        match restored {
            Some(r) => r.overlay(status),
            None => status,
        }
    }
}

/// An active fault carried over from the store of a previous run, not yet
/// confirmed or cleared by this run's samples.
#[derive(Debug)]
struct Restored {
    /// The last stored event (its state is active).
    event: v1::FaultEvent,
    /// Sample time of this run's first sample of the thruster, ns.
    first_sample_ns: Option<i64>,
}

impl Restored {
    /// A status showing the restored fault instead of the (healthy) new bank.
    fn overlay(&self, mut s: v1::ThrusterStatus) -> v1::ThrusterStatus {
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
    fn status(&self, instance: &str) -> v1::ThrusterStatus {
        self.overlay(v1::ThrusterStatus {
            vehicle_id: self.event.vehicle_id.clone(),
            thruster_id: self.event.thruster_id.clone(),
            last_sample_ns: self.event.detection_ns,
            instance_id: instance.to_string(),
            ..Default::default()
        })
    }
}

/// Metric handles, registered once per worker.
struct WorkerMetrics {
    accepted: metrics::Counter,
    batches: metrics::Counter,
    latency: metrics::Histogram,
    queue_depth: metrics::Gauge,
    active_banks: metrics::Gauge,
    declared_streams: metrics::Gauge,
}

struct Worker {
    index: usize,
    session: zenoh::Session,
    config: Arc<LoadedConfig>,
    instance: String,
    /// Banks by stream (`{vehicle}/thruster/{thruster}`), looked up from the
    /// key without allocating.
    /// Entries are boxed: a map grown to 2ⁿ slots keeps its spare slots
    /// at a pointer's size instead of an entry's (0.2–0.3 KB less RSS per
    /// bank, measured at 10,000 banks).
    banks: HashMap<Box<str>, Box<Entry>>,
    /// Designs of announced models, by stream.
    announced: HashMap<Box<str>, Arc<BankDesign>>,
    /// The last event sequence number of every stream without a bank
    /// (retired, or known from the store at start): it continues from there.
    known_sequences: HashMap<Box<str>, u64>,
    /// Active faults restored from the store, by stream.
    restored: HashMap<Box<str>, Restored>,
    /// Baselines from the store not yet taken by a bank, by stream.
    baselines: HashMap<Box<str>, v1::Baseline>,
    /// The store, for baselines (events go through the journal).
    store: Arc<EventStore>,
    restore_confirm_ns: i64,
    /// Publish events here, at once (store in memory); otherwise the journal
    /// publishes them once they are committed.
    publish_events: bool,
    journal: JournalSender,
    /// Reused decode buffer.
    scratch: v1::MeasurementBatch,
    /// The scratch batch as samples, for the step loop (`wire::samples_into`).
    samples: Vec<fleetdiag_fdi::Sample>,
    estimate_interval_ns: i64,
    idle_timeout: Duration,
    /// This worker's share of `zenoh.declared_streams`: it declares the
    /// keys of its streams while it has at most this many.
    declaration_share: usize,
    /// Entries whose `route_key` is set.
    declared: usize,
    /// Where keys go to be undeclared while their streams run.
    pending_undeclare: Arc<PendingUndeclare>,
    /// Streams at the previous tick.
    streams_at_last_tick: usize,
    metrics: WorkerMetrics,
}

impl Worker {
    async fn run(mut self, mut work: mpsc::Receiver<Work>, mut control: mpsc::Receiver<Control>) {
        // A restarted instance says at once what was active when it stopped.
        let restored: Vec<v1::ThrusterStatus> = self
            .restored
            .values()
            .map(|r| r.status(&self.instance))
            .collect();
        for status in restored {
            if let Ok(id) = ThrusterId::new(&status.vehicle_id, &status.thruster_id) {
                self.put_reliable(&id.status_key(), codec::encode(&status))
                    .await;
            }
        }
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                biased;
                Some(c) = control.recv() => self.control(c),
                item = work.recv() => match item {
                    Some(Work::Shutdown { done }) => {
                        self.retire_all().await;
                        let _ = done.send(());
                        return;
                    }
                    Some(Work::Payload { key, payload, received }) => {
                        // Sampled here: the tick below only runs when the
                        // queue is empty, so it would always read 0.
                        self.metrics
                            .queue_depth
                            .set((work.max_capacity() - work.capacity()) as f64);
                        self.payload(key.as_str(), &payload).await;
                        self.metrics.latency.record(received.elapsed().as_secs_f64());
                    }
                    None => return,
                },
                _ = tick.tick() => {
                    self.retire_idle().await;
                    self.manage_declarations();
                    self.metrics
                        .queue_depth
                        .set((work.max_capacity() - work.capacity()) as f64);
                }
            }
        }
    }

    fn control(&mut self, c: Control) {
        match c {
            Control::Recommission { selector, reply } => {
                let mut baselines = Vec::new();
                for (stream, e) in &mut self.banks {
                    if !selects(&selector, &e.id.commission_key()) {
                        continue;
                    }
                    e.bank.recommission();
                    if let Err(err) = self.store.remove_baseline(stream) {
                        tracing::error!(thruster = %e.id, error = %err, "stored baseline not removed");
                    }
                    tracing::info!(thruster = %e.id, "re-commissioning on request");
                    baselines.push(e.baseline(&self.instance));
                }
                let _ = reply.send(baselines);
            }
            Control::Status { selector, reply } => {
                let wanted = |id: &ThrusterId| selects(&selector, &id.status_key());
                let mut statuses: Vec<v1::ThrusterStatus> = self
                    .banks
                    .iter()
                    .filter(|(_, e)| wanted(&e.id))
                    .map(|(stream, e)| e.status(false, &self.instance, self.restored.get(stream)))
                    .collect();
                for (stream, r) in &self.restored {
                    if self.banks.contains_key(stream) {
                        continue;
                    }
                    if let Ok(id) = ThrusterId::new(&r.event.vehicle_id, &r.event.thruster_id)
                        && wanted(&id)
                    {
                        statuses.push(r.status(&self.instance));
                    }
                }
                let _ = reply.send(statuses);
            }
        }
    }

    /// The design for a stream: its announcement's, else the configured one.
    fn design_for(&self, stream: &str, id: &ThrusterId) -> Arc<BankDesign> {
        match self.announced.get(stream) {
            Some(design) => design.clone(),
            None => self.config.design_for(&id.vehicle, &id.thruster).clone(),
        }
    }

    /// The entry of a stream, created on first sight.
    fn entry(&mut self, key: &FleetKey<'_>) -> Option<&mut Entry> {
        if !self.banks.contains_key(key.stream) {
            let id = ThrusterId::new(key.vehicle, key.thruster).ok()?;
            // Designs were synthesised at start (configured models) or at
            // the announcement: a new bank is only fresh state.
            let design = self.design_for(key.stream, &id);
            // A baseline stored for this very model skips commissioning.
            let stored = self
                .baselines
                .remove(key.stream)
                .and_then(|b| fleetdiag_proto::convert::baseline_from_wire(&b, design.params()));
            let bank = match stored {
                Some(baseline) => match Bank::with_baseline(design.clone(), baseline) {
                    Ok(bank) => {
                        tracing::info!(thruster = %id, "bank created on its stored baseline");
                        bank
                    }
                    Err(e) => {
                        tracing::warn!(thruster = %id, error = %e, "stored baseline refused; commissioning anew");
                        Bank::from_design(design)
                    }
                },
                None => Bank::from_design(design),
            };
            self.metrics.active_banks.increment(1.0);
            tracing::info!(thruster = %id, worker = self.index, "bank created");
            // Numbers continue across retirement and, with a store, restarts.
            let event_sequence = self.known_sequences.remove(key.stream).unwrap_or(0);
            self.banks.insert(
                key.stream.into(),
                Box::new(Entry {
                    id,
                    bank,
                    last_sequence: None,
                    backwards_batches: 0,
                    repeat_batches: 0,
                    stream_resets: 0,
                    accepted: 0,
                    rejected: [0; Reason::PER_THRUSTER.len()],
                    events: 0,
                    event_sequence,
                    last_seen: Instant::now(),
                    next_estimate_ns: i64::MIN,
                    route_key: None,
                    baseline_published: None,
                }),
            );
        }
        self.banks.get_mut(key.stream).map(|e| &mut **e)
    }

    /// Every tick: declares the measurement keys of this worker's streams
    /// once their number has held still for a tick within its share of
    /// `zenoh.declared_streams`, and undeclares them all when it exceeds
    /// it. zenoh then holds a resource for each key in its routing tables,
    /// and every batch on it reuses the route cached there instead of
    /// matching the key against every subscription anew. Waiting for the
    /// count to settle keeps a fleet that appears at once, beyond the
    /// share, from being declared and undeclared on the way (which left
    /// the undeclared routing ~10% dearer than never declaring, measured
    /// at 10,000 streams).
    fn manage_declarations(&mut self) {
        let streams = self.banks.len();
        let settled = streams == std::mem::replace(&mut self.streams_at_last_tick, streams);
        if streams > self.declaration_share {
            self.undeclare_routes();
        } else if settled && self.declared < streams {
            use zenoh::Wait;
            for (stream, entry) in self.banks.iter_mut().filter(|(_, e)| e.route_key.is_none()) {
                // Still declared if its stream has sent nothing since.
                let key = match self.pending_undeclare.take(stream) {
                    Some(key) => Ok(key),
                    None => self
                        .session
                        .declare_keyexpr(entry.id.measurements_key())
                        .wait(),
                };
                // A failure only costs the saving.
                match key {
                    Ok(key) => {
                        entry.route_key = Some(key);
                        self.declared += 1;
                        self.metrics.declared_streams.increment(1.0);
                    }
                    Err(e) => {
                        tracing::debug!(thruster = %entry.id, error = %e, "measurement key not declared");
                    }
                }
            }
        }
    }

    /// Undeclares every stream's key, once the worker has more streams than
    /// its share. Some keys declared and the rest not is the worst case:
    /// each batch on an undeclared key is matched against a routing tree
    /// that the declared ones have made large (measured at 10,000 streams,
    /// 4,096 of them declared: +60% receive-thread CPU per sample over
    /// none declared), while declaring every key of a fleet that large
    /// saves nothing measurable.
    ///
    /// The streams are running, so the keys are handed to the receive
    /// threads to undeclare (see [`PendingUndeclare`]).
    fn undeclare_routes(&mut self) {
        if self.declared == 0 {
            return;
        }
        for (stream, entry) in self.banks.iter_mut() {
            if let Some(key) = entry.route_key.take() {
                self.pending_undeclare.hand_over(stream.clone(), key);
            }
        }
        self.metrics
            .declared_streams
            .decrement(self.declared as f64);
        tracing::info!(
            worker = self.index,
            streams = self.banks.len(),
            share = self.declaration_share,
            "more streams than this worker's share of zenoh.declared_streams: their keys are undeclared"
        );
        self.declared = 0;
    }

    async fn payload(&mut self, key: &str, payload: &ZBytes) {
        let Ok(fleet_key) = keys::split_fleet_key(key) else {
            return; // checked by the router already
        };
        let bytes = payload.to_bytes();
        match fleet_key.channel {
            FleetChannel::Measurements => {
                let mut batch = std::mem::take(&mut self.scratch);
                match codec::decode_batch_into(&bytes, &mut batch) {
                    Ok(()) => self.batch(&fleet_key, &batch).await,
                    Err(e) => {
                        if let Some(entry) = self.entry(&fleet_key) {
                            entry.reject(Reason::from_decode(&e), 1, &e);
                        }
                    }
                }
                self.scratch = batch;
            }
            FleetChannel::Model => self.model(&fleet_key, &bytes),
            FleetChannel::Truth => {}
        }
    }

    fn model(&mut self, key: &FleetKey<'_>, bytes: &[u8]) {
        let Ok(id) = ThrusterId::new(key.vehicle, key.thruster) else {
            return;
        };
        let parsed = codec::decode_model(bytes)
            .map_err(|e| e.to_string())
            .and_then(|m| wire::model_from_wire(&m).map_err(|e| e.to_string()));
        match parsed {
            Ok((params, envelope)) => {
                let mut file = *self.config.model_for(&id.vehicle, &id.thruster);
                file.thruster = params;
                if let Some(env) = envelope {
                    file.envelope = env;
                }
                // The same model again (gateways re-announce periodically)
                // changes nothing: the bank, its baseline and its state stay.
                if let Some(entry) = self.banks.get(key.stream) {
                    let running = entry.bank.datasheet_design();
                    if *running.params() == file.thruster && *running.config() == file.bank_config()
                    {
                        tracing::debug!(thruster = %id, "model re-announced unchanged");
                        return;
                    }
                }
                let design = match BankDesign::new(file.thruster, file.bank_config()) {
                    Ok(d) => d,
                    Err(e) => {
                        observe::dropped(Reason::BadModel, 1, Some(&id), &e);
                        return;
                    }
                };
                tracing::info!(thruster = %id, "model announced");
                self.announced.insert(key.stream.into(), design);
                // The next batch builds the bank on the announced model.
                if let Some(old) = self.banks.remove(key.stream) {
                    self.metrics.active_banks.decrement(1.0);
                    self.known_sequences
                        .insert(key.stream.into(), old.event_sequence);
                }
            }
            Err(e) => {
                if let Some(entry) = self.entry(key) {
                    entry.reject(Reason::BadModel, 1, &e);
                }
            }
        }
    }

    async fn batch(&mut self, key: &FleetKey<'_>, batch: &v1::MeasurementBatch) {
        let interval = self.estimate_interval_ns;
        if self.entry(key).is_none() {
            return;
        }
        // Borrow only the map, so that the instance id and metrics stay usable.
        let Some(entry) = self.banks.get_mut(key.stream) else {
            return;
        };
        entry.last_seen = Instant::now();
        // The key is authoritative (the router's ACL is on keys).
        if (!batch.vehicle_id.is_empty() && batch.vehicle_id != entry.id.vehicle)
            || (!batch.thruster_id.is_empty() && batch.thruster_id != entry.id.thruster)
        {
            entry.reject(
                Reason::IdMismatch,
                1,
                &format_args!("payload says {}/{}", batch.vehicle_id, batch.thruster_id),
            );
            return;
        }
        let newer = batch.t_ns.first().copied().unwrap_or(i64::MIN)
            > entry.bank.last_sample_ns().unwrap_or(i64::MAX);
        match entry.last_sequence {
            // A publisher that restarted numbers from scratch but sends newer
            // samples: a new stream epoch, not a repeat.
            Some(last) if batch.sequence <= last && newer => {
                entry.stream_reset(&format_args!(
                    "sequence {} after {last} with newer samples: publisher restarted",
                    batch.sequence
                ));
            }
            // A run of repeats with older samples is a publisher that
            // restarted with its clock set back: followed after a few.
            Some(last) if batch.sequence <= last && entry.repeat_batches >= RESET_AFTER_BATCHES => {
                entry.stream_reset(&format_args!(
                    "{} batches in a row numbered at or below {last}: publisher restarted",
                    entry.repeat_batches + 1
                ));
            }
            Some(last) if batch.sequence <= last => {
                entry.repeat_batches += 1;
                entry.reject(
                    Reason::SequenceRepeat,
                    1,
                    &format_args!("sequence {} after {last}", batch.sequence),
                );
                return;
            }
            // A jump no outage explains (2³² batches is 50 days at 1 kHz,
            // batch 1): a new numbering, not billions of lost batches.
            Some(last) if batch.sequence - last > MAX_PLAUSIBLE_GAP => {
                entry.stream_reset(&format_args!(
                    "sequence jumped from {last} to {}",
                    batch.sequence
                ));
            }
            Some(last) if batch.sequence > last + 1 => {
                let missing = batch.sequence - last - 1;
                entry.reject(
                    Reason::SequenceGap,
                    missing,
                    &format_args!("{missing} batches missing before {}", batch.sequence),
                );
                entry.bank.resynchronise();
            }
            _ => {}
        }
        entry.last_sequence = Some(batch.sequence);
        entry.repeat_batches = 0;
        let mut accepted = 0u64;
        let mut events: Vec<v1::FaultEvent> = Vec::new();
        let mut estimates: Vec<v1::EstimateUpdate> = Vec::new();
        let mut last_output: Option<Output> = None;
        // A clock that jumped back for good (e.g. a gateway's time reset):
        // after a few whole batches behind, follow the new timeline.
        let behind = batch.t_ns.last().copied().unwrap_or(i64::MAX)
            < entry.bank.last_sample_ns().unwrap_or(i64::MIN);
        entry.backwards_batches = if behind {
            entry.backwards_batches + 1
        } else {
            0
        };
        if entry.backwards_batches > RESET_AFTER_BATCHES {
            entry.stream_reset(&"sample clock went back for good");
            entry.backwards_batches = 0;
        }
        wire::samples_into(batch, &mut self.samples);
        // Only a restored fault needs the last output (`settle_restored`);
        // and the output is looked at where the step left it: copying it
        // right after the step's narrower stores stalls (store forwarding).
        let keep_last = self.restored.contains_key(key.stream);
        for sample in &self.samples {
            let result = entry.bank.step(sample);
            match &result {
                Ok(out) => {
                    accepted += 1;
                    if keep_last {
                        last_output = Some(*out);
                    }
                    if let Some(tr) = &out.transition {
                        entry.event_sequence += 1;
                        events.push(wire::fault_event(
                            &entry.id,
                            entry.event_sequence,
                            tr,
                            out,
                            &self.instance,
                        ));
                    }
                    if estimate_due(entry, out, interval) {
                        estimates.push(wire::estimate_update(&entry.id, out, &self.instance));
                    }
                }
                Err(e) => entry.reject(Reason::from_sample(e.reason()), 1, e),
            }
        }
        if !self.restored.is_empty()
            && let Some(out) = &last_output
        {
            settle_restored(
                &mut self.restored,
                key.stream,
                entry,
                out,
                &mut events,
                self.restore_confirm_ns,
                &self.instance,
            );
        }
        entry.accepted += accepted;
        entry.events += events.len() as u64;
        let baseline = entry.baseline_due(&self.instance);
        self.metrics.accepted.increment(accepted);
        self.metrics.batches.increment(1);
        if baseline.is_none() && events.is_empty() && estimates.is_empty() {
            return;
        }
        let id = entry.id.clone();
        if let Some(b) = baseline {
            self.publish_baseline(&id, b).await;
        }
        if !events.is_empty() {
            // In-memory store: publish now, keep for history after. Durable
            // store: the journal commits, then publishes.
            if self.publish_events {
                for ev in &events {
                    if let Some(put) = journal::event_put(&self.session, ev)
                        && let Err(e) = put.await
                    {
                        tracing::error!(thruster = %id, error = %e, "event put failed");
                    }
                }
            }
            if self.journal.send(events).await.is_err() {
                tracing::error!(thruster = %id, "journal closed; events not stored");
            }
        }
        for est in &estimates {
            if let Err(e) = self
                .session
                .put(id.estimates_key(), codec::encode(est))
                .await
            {
                tracing::warn!(thruster = %id, error = %e, "estimate put failed");
            }
        }
    }

    /// Stores a commissioned baseline (so that it survives a restart) and
    /// publishes it on the thruster's baseline key.
    async fn publish_baseline(&self, id: &ThrusterId, b: v1::Baseline) {
        if b.state == v1::BaselineState::Commissioned as i32
            && let Err(e) = self.store.put_baseline(&b)
        {
            tracing::error!(thruster = %id, error = %e, "baseline not stored");
        }
        if b.state == v1::BaselineState::Commissioned as i32 && b.progress >= 1.0 {
            tracing::info!(thruster = %id, "baseline learned");
        }
        self.put_reliable(&id.baseline_key(), codec::encode(&b))
            .await;
    }

    async fn put_reliable(&self, key: &str, payload: Vec<u8>) {
        if let Err(e) = self
            .session
            .put(key, payload)
            .congestion_control(CongestionControl::Block)
            .await
        {
            tracing::error!(key, error = %e, "put failed");
        }
    }

    async fn retire(&mut self, stream: Box<str>) {
        if let Some(entry) = self.banks.remove(&stream) {
            self.metrics.active_banks.decrement(1.0);
            if entry.route_key.is_some() {
                // Undeclared when the entry is dropped, below.
                self.declared -= 1;
                self.metrics.declared_streams.decrement(1.0);
            }
            // Idle for `idle_timeout`: no batch of it is in flight, so its
            // key can be undeclared here.
            drop(self.pending_undeclare.take(&stream));
            let status = entry.status(true, &self.instance, self.restored.get(&stream));
            tracing::info!(thruster = %entry.id, accepted = entry.accepted, "bank retired");
            self.known_sequences.insert(stream, entry.event_sequence);
            self.put_reliable(&entry.id.status_key(), codec::encode(&status))
                .await;
        }
    }

    async fn retire_idle(&mut self) {
        let idle: Vec<Box<str>> = self
            .banks
            .iter()
            .filter(|(_, e)| e.last_seen.elapsed() >= self.idle_timeout)
            .map(|(k, _)| k.clone())
            .collect();
        for k in idle {
            self.retire(k).await;
        }
    }

    async fn retire_all(&mut self) {
        let all: Vec<Box<str>> = self.banks.keys().cloned().collect();
        for k in all {
            self.retire(k).await;
        }
    }
}

/// Resolves a restored fault against the new bank: the bank's own events
/// supersede it; a bank healthy for `confirm_ns` of sample time since its
/// first sample clears it with an event (restored state → CLEARED).
fn settle_restored(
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
    if !events.is_empty() {
        restored.remove(stream);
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

/// Decimation of estimate updates by sample time, while a fault is active.
fn estimate_due(entry: &mut Entry, out: &Output, interval_ns: i64) -> bool {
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

/// Whether a query's key expression covers `key`.
fn selects(selector: &OwnedKeyExpr, key: &str) -> bool {
    keyexpr::new(key).is_ok_and(|k| selector.intersects(k))
}

/// One reply of a queryable: its key and encoded message.
type Reply = (String, Vec<u8>);

/// A queryable answered by every worker: each query's key expression goes
/// to all of them as `request`, and each answer is replied on the key (with
/// the payload) that `reply` gives it.
async fn declare_fan_out<T: Send + 'static>(
    session: &zenoh::Session,
    key_expr: &'static str,
    control: Arc<Vec<mpsc::Sender<Control>>>,
    request: fn(OwnedKeyExpr, oneshot::Sender<Vec<T>>) -> Control,
    reply: fn(&T) -> Option<Reply>,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    let runtime = tokio::runtime::Handle::current();
    session
        .declare_queryable(key_expr)
        .callback(move |query| {
            let control = control.clone();
            runtime.spawn(async move {
                let selector: OwnedKeyExpr = query.key_expr().clone().into_owned().into();
                let mut answers = Vec::new();
                for tx in control.iter() {
                    let (tx_reply, rx) = oneshot::channel();
                    if tx.send(request(selector.clone(), tx_reply)).await.is_ok()
                        && let Ok(mut part) = rx.await
                    {
                        answers.append(&mut part);
                    }
                }
                let replies: Vec<Reply> = answers.iter().filter_map(reply).collect();
                for (key, payload) in replies {
                    if let Err(e) = query.reply(key, payload).await {
                        tracing::warn!(key_expr, error = %e, "reply failed");
                    }
                }
            });
        })
        .await
}

/// The queryable of `diag/*/thruster/*/history`: stored events of every
/// matching thruster, oldest first, one reply each on its history key.
/// Parameters (all optional): `from_ns`, `to_ns` (detection time, inclusive),
/// `after_seq` (events after this sequence number), `limit` (per thruster).
async fn declare_history(
    session: &zenoh::Session,
    store: Arc<EventStore>,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    let runtime = tokio::runtime::Handle::current();
    session
        .declare_queryable(keys::ALL_HISTORY)
        .callback(move |query| {
            let store = store.clone();
            // redb reads are blocking I/O: tokio's blocking pool, off the
            // Zenoh threads and the workers.
            runtime.spawn_blocking(move || answer_history(&store, &query));
        })
        .await
}

fn answer_history(store: &EventStore, query: &zenoh::query::Query) {
    use zenoh::Wait;
    let params = query.parameters();
    let range = match HistoryRange::from_parameters(|k| params.get(k).map(str::to_string)) {
        Ok(r) => r,
        Err(e) => {
            let _ = query.reply_err(e).wait();
            return;
        }
    };
    let selector: &zenoh::key_expr::keyexpr = query.key_expr();
    let streams = match keys::parse_diag_key(selector.as_str()) {
        Ok((id, keys::DiagChannel::History)) => Ok(vec![id.stream()]),
        _ => store
            .last_sequences()
            .map(|s| s.into_iter().map(|(stream, _)| stream).collect()),
    };
    let result = streams.and_then(|streams| {
        for stream in streams {
            let Ok(id) = ThrusterId::from_stream(&stream) else {
                continue;
            };
            let key = id.history_key();
            if !keyexpr::new(key.as_str()).is_ok_and(|k| selector.intersects(k)) {
                continue;
            }
            for event in store.history(&stream, &range)? {
                if let Err(e) = query.reply(key.as_str(), codec::encode(&event)).wait() {
                    tracing::warn!(error = %e, "history reply failed");
                    return Ok(());
                }
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        tracing::error!(error = %e, "history query failed");
        let _ = query.reply_err(e.to_string()).wait();
    }
}

/// Senders into the workers, shared by the subscriber callbacks.
#[derive(Clone)]
struct Router {
    work: Arc<Vec<mpsc::Sender<Work>>>,
    hasher: std::collections::hash_map::RandomState,
    pending_undeclare: Arc<PendingUndeclare>,
}

/// Measurement keys that a worker has stopped using, waiting to be
/// undeclared by a receive thread.
///
/// zenoh 1.10's session forgets a declared key's id before its routing
/// tables stop using the id, so a batch routed with the id in between is
/// dropped ("Received Data for unknown expr_id"; the service then counts a
/// sequence gap). Undeclaring 64 running keys 48 times, each key at 1,000
/// batches/s, lost 3 batches that way. The receive thread delivers a link's
/// batches one at a time; undeclaring a stream's key right after one of its
/// batches was delivered, on that thread, leaves no batch of the stream
/// routed with the id and not yet delivered (unless a second link carries
/// the same stream).
#[derive(Default)]
struct PendingUndeclare {
    /// `keys.len()`, read without the lock on every batch.
    count: AtomicUsize,
    keys: Mutex<HashMap<Box<str>, KeyExpr<'static>>>,
}

impl PendingUndeclare {
    fn hand_over(&self, stream: Box<str>, key: KeyExpr<'static>) {
        let mut keys = self.keys.lock().unwrap_or_else(|e| e.into_inner());
        if keys.insert(stream, key).is_none() {
            self.count.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Takes `stream`'s key back, still declared.
    fn take(&self, stream: &str) -> Option<KeyExpr<'static>> {
        if self.count.load(Ordering::Relaxed) == 0 {
            return None;
        }
        let key = self
            .keys
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(stream);
        if key.is_some() {
            self.count.fetch_sub(1, Ordering::Relaxed);
        }
        key
    }

    /// On the receive thread, once a batch of `stream` was delivered.
    fn after_delivery(&self, stream: &str) {
        // Dropping the key undeclares it, outside the lock.
        drop(self.take(stream));
    }
}

impl Router {
    /// Checks the key, hashes its stream to a worker and hands the payload
    /// over. Never blocks: a full queue drops the item, counted.
    fn ingest(&self, key: &KeyExpr<'static>, payload: &ZBytes, received: Instant) {
        let stream = match keys::split_fleet_key(key.as_str()) {
            Ok(k) if k.channel == FleetChannel::Truth => return,
            Ok(k) => k.stream,
            Err(e) => {
                observe::dropped(Reason::BadKey, 1, None, &e);
                return;
            }
        };
        let worker = (self.hasher.hash_one(stream) % self.work.len() as u64) as usize;
        let item = Work::Payload {
            key: key.clone(),
            payload: payload.clone(),
            received,
        };
        match self.work[worker].try_send(item) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                observe::dropped(
                    Reason::QueueFull,
                    1,
                    None,
                    &format_args!("worker queue full, batch of {stream} dropped"),
                );
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
        self.pending_undeclare.after_delivery(stream);
    }
}

/// What a finished service run reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// The instance id used.
    pub instance_id: String,
    /// Whether every worker drained within the shutdown bound.
    pub drained: bool,
}

/// Runs the service until `shutdown` resolves, then stops subscribing,
/// drains the queues, publishes final (stale) statuses and closes the
/// session, within `shutdown_timeout_s`. `ready` is told the instance id
/// once the subscriptions are declared.
pub async fn run(
    config: LoadedConfig,
    shutdown: impl Future<Output = ()>,
    ready: Option<oneshot::Sender<String>>,
) -> anyhow::Result<RunReport> {
    let instance = config.instance_id();
    let priority = config.config.service.realtime_priority;
    if priority > 0 && crate::scheduling::current() != Some(priority) {
        // Only the process's first thread can give it to all the others.
        tracing::warn!(
            priority,
            "realtime_priority is not in effect: call fleetdiag::scheduling::apply before the runtime starts (fleetdiag run does)"
        );
    }
    let zenoh_config = config.zenoh_config()?;
    let session = zenoh::open(zenoh_config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let store = Arc::new(
        EventStore::open(
            config.store_path.as_deref(),
            config.config.store.retain_events_per_thruster,
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let config = Arc::new(config);
    let settings = config.config.service.clone();
    let workers = config.workers();
    let hasher = std::collections::hash_map::RandomState::new();
    let worker_of = |stream: &str| (hasher.hash_one(stream) % workers as u64) as usize;
    // Read once at start, so that a new bank never waits for the store.
    let mut known_sequences: Vec<HashMap<Box<str>, u64>> =
        (0..workers).map(|_| HashMap::new()).collect();
    for (stream, last) in store.last_sequences().map_err(|e| anyhow::anyhow!("{e}"))? {
        known_sequences[worker_of(&stream)].insert(stream.into(), last);
    }
    let mut baselines: Vec<HashMap<Box<str>, v1::Baseline>> =
        (0..workers).map(|_| HashMap::new()).collect();
    for (stream, baseline) in store.baselines().map_err(|e| anyhow::anyhow!("{e}"))? {
        baselines[worker_of(&stream)].insert(stream.into(), baseline);
    }
    let mut restored: Vec<HashMap<Box<str>, Restored>> =
        (0..workers).map(|_| HashMap::new()).collect();
    let active = store.active().map_err(|e| anyhow::anyhow!("{e}"))?;
    if !active.is_empty() {
        tracing::info!(
            faults = active.len(),
            "active faults restored from the store"
        );
    }
    for event in active {
        let Ok(id) = ThrusterId::new(&event.vehicle_id, &event.thruster_id) else {
            continue;
        };
        let stream = id.stream();
        restored[worker_of(&stream)].insert(
            stream.into(),
            Restored {
                event,
                first_sample_ns: None,
            },
        );
    }
    let (journal_tx, journal) = journal::start(store.clone(), session.clone(), 1024);
    let mut work_tx = Vec::with_capacity(workers);
    let mut control_tx = Vec::with_capacity(workers);
    let pending_undeclare = Arc::new(PendingUndeclare::default());
    let mut handles = Vec::with_capacity(workers);
    for (index, ((restored, known_sequences), baselines)) in restored
        .into_iter()
        .zip(known_sequences)
        .zip(baselines)
        .enumerate()
    {
        let (wtx, wrx) = mpsc::channel(settings.queue_capacity);
        let (ctx, crx) = mpsc::channel(64);
        let worker = Worker {
            index,
            session: session.clone(),
            config: config.clone(),
            instance: instance.clone(),
            banks: HashMap::new(),
            announced: HashMap::new(),
            known_sequences,
            restored,
            baselines,
            store: store.clone(),
            restore_confirm_ns: (config.config.store.restore_confirm_s * 1e9).round() as i64,
            publish_events: !store.is_durable(),
            journal: journal_tx.clone(),
            scratch: v1::MeasurementBatch::default(),
            samples: Vec::new(),
            metrics: WorkerMetrics {
                accepted: metrics::counter!("fleetdiag_samples_accepted_total"),
                batches: metrics::counter!("fleetdiag_batches_total"),
                latency: metrics::histogram!("fleetdiag_batch_latency_seconds"),
                queue_depth: metrics::gauge!("fleetdiag_queue_depth", "worker" => index.to_string()),
                active_banks: metrics::gauge!("fleetdiag_active_banks"),
                declared_streams: metrics::gauge!("fleetdiag_declared_streams"),
            },
            declaration_share: config.config.zenoh.declared_streams.div_ceil(workers),
            declared: 0,
            pending_undeclare: pending_undeclare.clone(),
            streams_at_last_tick: 0,
            estimate_interval_ns: (1e9 / settings.estimate_rate_hz).round() as i64,
            idle_timeout: Duration::from_secs_f64(settings.idle_timeout_s),
        };
        handles.push(tokio::spawn(worker.run(wrx, crx)));
        work_tx.push(wtx);
        control_tx.push(ctx);
    }
    drop(journal_tx);
    let router = Router {
        work: Arc::new(work_tx),
        hasher,
        pending_undeclare,
    };
    let zerr = |what: &str, e: zenoh::Error| anyhow::anyhow!("{what}: {e}");
    let r = router.clone();
    let measurements = session
        .declare_subscriber(keys::ALL_MEASUREMENTS)
        .callback(move |sample| r.ingest(sample.key_expr(), sample.payload(), Instant::now()))
        .await
        .map_err(|e| zerr("subscribing to measurements", e))?;
    let r = router.clone();
    let models = session
        .declare_subscriber(keys::ALL_MODELS)
        .callback(move |sample| r.ingest(sample.key_expr(), sample.payload(), Instant::now()))
        .await
        .map_err(|e| zerr("subscribing to models", e))?;
    let control = Arc::new(control_tx);
    let queryable = declare_fan_out(
        &session,
        keys::ALL_STATUS,
        control.clone(),
        |selector, reply| Control::Status { selector, reply },
        |s: &v1::ThrusterStatus| {
            let id = ThrusterId::new(&s.vehicle_id, &s.thruster_id).ok()?;
            Some((id.status_key(), codec::encode(s)))
        },
    )
    .await
    .map_err(|e| zerr("declaring the status queryable", e))?;
    // An operator's query re-commissions every matching thruster (the
    // router lets only operators send it); each replies with its restarted
    // baseline on its commission key (the new one follows on its baseline key).
    let commission = declare_fan_out(
        &session,
        keys::ALL_COMMISSION,
        control.clone(),
        |selector, reply| Control::Recommission { selector, reply },
        |b: &v1::Baseline| {
            let id = ThrusterId::new(&b.vehicle_id, &b.thruster_id).ok()?;
            Some((id.commission_key(), codec::encode(b)))
        },
    )
    .await
    .map_err(|e| zerr("declaring the commission queryable", e))?;
    let history = declare_history(&session, store.clone())
        .await
        .map_err(|e| zerr("declaring the history queryable", e))?;
    let token = session
        .liveliness()
        .declare_token(keys::instance_key(&instance)?)
        .await
        .map_err(|e| zerr("declaring the liveliness token", e))?;
    tracing::info!(instance, workers, "fleetdiag running");
    if let Some(ready) = ready {
        let _ = ready.send(instance.clone());
    }

    shutdown.await;
    tracing::info!("shutting down: unsubscribing, draining queues");
    let _ = measurements.undeclare().await;
    let _ = models.undeclare().await;
    let deadline = Duration::from_secs_f64(settings.shutdown_timeout_s);
    let drain = async {
        let mut waits = Vec::new();
        for tx in router.work.iter() {
            let (done, rx) = oneshot::channel();
            if tx.send(Work::Shutdown { done }).await.is_ok() {
                waits.push(rx);
            }
        }
        for rx in waits {
            let _ = rx.await;
        }
    };
    let started = Instant::now();
    let mut drained = tokio::time::timeout(deadline, drain).await.is_ok();
    for h in handles {
        h.abort();
    }
    // The workers are gone, and with them the journal's senders: it ends
    // once every queued event is committed and published.
    let left = deadline.saturating_sub(started.elapsed());
    drained &= tokio::time::timeout(left, journal).await.is_ok();
    if !drained {
        tracing::warn!("shutdown bound reached before every queue drained");
    }
    let _ = queryable.undeclare().await;
    let _ = history.undeclare().await;
    let _ = commission.undeclare().await;
    let _ = token.undeclare().await;
    session
        .close()
        .await
        .map_err(|e| zerr("closing the session", e))?;
    Ok(RunReport {
        instance_id: instance,
        drained,
    })
}
