//! A worker: owns the banks of its streams (no shared lock), steps them,
//! and publishes what they say.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleetdiag_fdi::{Bank, BankDesign};
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{FleetChannel, FleetKey, ThrusterId};
use fleetdiag_proto::v1;
use tokio::sync::mpsc;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;

use super::entry::Entry;
use super::events::EventPath;
use super::ingest::PendingUndeclare;
use super::messages::{Control, Work};
use super::queryables::selects;
use super::quota::Quota;
use super::restore::{Restored, settle_restored};
use super::stepping::step_samples;
use crate::config::LoadedConfig;
use crate::observe::{self, Chain, Reason};
use crate::store::EventStore;
use crate::wire;

/// Metric handles, registered once per worker.
pub(super) struct WorkerMetrics {
    accepted: metrics::Counter,
    batches: metrics::Counter,
    latency: metrics::Histogram,
    queue_depth: metrics::Gauge,
    active_banks: metrics::Gauge,
    pub(super) declared_streams: metrics::Gauge,
}

impl WorkerMetrics {
    /// The handles of worker `index`.
    pub(super) fn register(index: usize) -> Self {
        Self {
            accepted: metrics::counter!("fleetdiag_samples_accepted_total"),
            batches: metrics::counter!("fleetdiag_batches_total"),
            latency: metrics::histogram!("fleetdiag_batch_latency_seconds"),
            queue_depth: metrics::gauge!("fleetdiag_queue_depth", "worker" => index.to_string()),
            active_banks: metrics::gauge!("fleetdiag_active_banks"),
            declared_streams: metrics::gauge!("fleetdiag_declared_streams"),
        }
    }
}

pub(super) struct Worker {
    pub(super) index: usize,
    pub(super) session: zenoh::Session,
    pub(super) config: Arc<LoadedConfig>,
    pub(super) instance: String,
    /// Banks by stream (`{vehicle}/thruster/{thruster}`), looked up from the
    /// key without allocating.
    /// Entries are boxed: a map grown to 2ⁿ slots keeps its spare slots
    /// at a pointer's size instead of an entry's.
    pub(super) banks: HashMap<Box<str>, Box<Entry>>,
    /// Designs of announced models, by stream, with when each was last
    /// announced (an announcement lasts while its stream is live).
    pub(super) announced: HashMap<Box<str>, (Arc<BankDesign>, Instant)>,
    /// The bank quotas, shared by the workers: a stream with a bank or an
    /// announced model holds a slot.
    pub(super) quota: Arc<Quota>,
    /// The last event sequence number of every stream without a bank
    /// (retired, or known from the store at start): it continues from there.
    pub(super) known_sequences: HashMap<Box<str>, u64>,
    /// Active faults restored from the store, by stream.
    pub(super) restored: HashMap<Box<str>, Restored>,
    /// Baselines from the store not yet taken by a bank, by stream.
    pub(super) baselines: HashMap<Box<str>, v1::Baseline>,
    /// The store, for baselines (events go through the journal).
    pub(super) store: Arc<EventStore>,
    pub(super) restore_confirm_ns: i64,
    /// Where fault events go (the store mode's order of commit and publish).
    pub(super) events: Arc<dyn EventPath>,
    /// Vehicles whose presence token vanished (their new banks start offline).
    pub(super) offline_vehicles: std::collections::HashSet<Box<str>>,
    /// Reused decode buffer.
    pub(super) scratch: v1::MeasurementBatch,
    /// The scratch batch as samples, for the step loop (`wire::samples_into`).
    pub(super) samples: Vec<fleetdiag_fdi::Sample>,
    pub(super) estimate_interval_ns: i64,
    pub(super) idle_timeout: Duration,
    /// This worker's share of `zenoh.declared_streams`: it declares the
    /// keys of its streams while it has at most this many.
    pub(super) declaration_share: usize,
    /// Entries whose `route_key` is set.
    pub(super) declared: usize,
    /// Where keys go to be undeclared while their streams run.
    pub(super) pending_undeclare: Arc<PendingUndeclare>,
    /// Streams at the previous tick.
    pub(super) streams_at_last_tick: usize,
    pub(super) metrics: WorkerMetrics,
}

impl Worker {
    pub(super) async fn run(
        mut self,
        mut work: mpsc::Receiver<Work>,
        mut control: mpsc::Receiver<Control>,
    ) {
        // A restarted instance says at once what was active when it stopped.
        let restored: Vec<Box<str>> = self.restored.keys().cloned().collect();
        self.publish_restored(restored.iter().map(|s| &**s)).await;
        let mut tick = tokio::time::interval(Duration::from_millis(250));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                biased;
                Some(c) = control.recv() => self.control(c).await,
                item = work.recv() => {
                    let Some(item) = item else {
                        return; // every sender is gone
                    };
                    // Sampled here: the tick below only runs when the
                    // queue is empty, so it would always read 0.
                    self.metrics
                        .queue_depth
                        .set((work.max_capacity() - work.capacity()) as f64);
                    // One item per turn of the loop: control requests are
                    // answered between any two batches (taking several per
                    // wake kept status queries waiting for seconds under
                    // overload, `service/tests/overload.rs`).
                    if self.work(item).await.is_break() {
                        return;
                    }
                }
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

    /// One item of the work queue; `Break` after a shutdown.
    async fn work(&mut self, item: Work) -> std::ops::ControlFlow<()> {
        match item {
            Work::Shutdown { done } => {
                self.retire_all().await;
                let _ = done.send(());
                return std::ops::ControlFlow::Break(());
            }
            Work::Release { vehicle, done } => {
                self.release(&vehicle).await;
                let _ = done.send(());
            }
            Work::Payload {
                key,
                spans,
                payload,
                received,
            } => {
                if let Some(fleet_key) = spans.apply(key.as_str()) {
                    self.payload(&fleet_key, &payload, received).await;
                }
                self.metrics
                    .latency
                    .record(received.elapsed().as_secs_f64());
            }
        }
        std::ops::ControlFlow::Continue(())
    }

    async fn control(&mut self, c: Control) {
        match c {
            Control::Adopt(streams) => self.adopt(streams).await,
            Control::Presence { vehicle, online } => self.presence(vehicle, online).await,
            Control::Recommission { selector, reply } => {
                let mut baselines = Vec::new();
                for (stream, e) in &mut self.banks {
                    if !selects(&selector, &e.id.commission_key()) {
                        continue;
                    }
                    e.bank.recommission();
                    if let Err(err) = self.store.remove_baseline(stream) {
                        tracing::error!(thruster = %e.id, error = %Chain(&err), "stored baseline not removed");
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

    /// The design for a stream: its announcement's, else the configured
    /// one; and where it came from.
    fn design_for(&self, stream: &str, id: &ThrusterId) -> (Arc<BankDesign>, v1::ModelSource) {
        match self.announced.get(stream) {
            Some((design, _)) => (design.clone(), v1::ModelSource::Announced),
            None => {
                let source = if self.config.has_pattern_for(&id.vehicle, &id.thruster) {
                    v1::ModelSource::ConfigPattern
                } else {
                    v1::ModelSource::Default
                };
                (
                    self.config.design_for(&id.vehicle, &id.thruster).clone(),
                    source,
                )
            }
        }
    }

    /// The entry of a stream, created on first sight.
    fn entry(&mut self, key: &FleetKey<'_>) -> Option<&mut Entry> {
        if !self.has_entry(key) {
            return None;
        }
        self.banks.get_mut(key.stream).map(|e| &mut **e)
    }

    /// Whether the stream has an entry, creating it on first sight (none
    /// past a quota or for a bad id).
    fn has_entry(&mut self, key: &FleetKey<'_>) -> bool {
        if self.banks.contains_key(key.stream) {
            return true;
        }
        let Ok(id) = ThrusterId::new(key.vehicle, key.thruster) else {
            return false;
        };
        // An announced stream holds its slot already.
        if !self.announced.contains_key(key.stream) && !self.take_slot(&id) {
            return false;
        }
        // Designs were synthesised at start (configured models) or at
        // the announcement: a new bank is only fresh state.
        let (design, source) = self.design_for(key.stream, &id);
        let model_hash = wire::model_hash(design.params(), design.config());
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
                    tracing::warn!(thruster = %id, error = %Chain(&e), "stored baseline refused; commissioning anew");
                    Bank::from_design(design)
                }
            },
            None => Bank::from_design(design),
        };
        self.metrics.active_banks.increment(1.0);
        tracing::info!(thruster = %id, worker = self.index, "bank created");
        // Numbers continue across retirement and, with a store, restarts.
        let event_sequence = self.known_sequences.remove(key.stream).unwrap_or(0);
        let mut entry = Entry::new(id, bank, event_sequence);
        entry.vehicle_offline = self.offline_vehicles.contains(key.vehicle);
        entry.model = (model_hash, source);
        self.banks.insert(key.stream.into(), Box::new(entry));
        true
    }

    /// One payload on `fleet_key` (split by the receive path), received at
    /// `received`.
    async fn payload(&mut self, fleet_key: &FleetKey<'_>, payload: &ZBytes, received: Instant) {
        let bytes = payload.to_bytes();
        match fleet_key.channel {
            FleetChannel::Measurements => {
                let mut batch = std::mem::take(&mut self.scratch);
                match codec::decode_batch_into(&bytes, &mut batch) {
                    Ok(()) => self.batch(fleet_key, &batch, received).await,
                    Err(e) => {
                        if let Some(entry) = self.entry(fleet_key) {
                            entry.reject(Reason::from_decode(&e), 1, &e);
                        }
                    }
                }
                self.scratch = batch;
            }
            FleetChannel::Model => self.model(fleet_key, &bytes).await,
            FleetChannel::Truth => {}
        }
    }

    async fn model(&mut self, key: &FleetKey<'_>, bytes: &[u8]) {
        let Ok(id) = ThrusterId::new(key.vehicle, key.thruster) else {
            return;
        };
        let mut file = *self.config.model_for(&id.vehicle, &id.thruster);
        let parsed = codec::decode_model(bytes)
            .map_err(|e| e.to_string())
            .and_then(|m| wire::model_from_wire(&m, &file.envelope).map_err(|e| e.to_string()));
        match parsed {
            Ok((params, envelope)) => {
                file.thruster = params;
                file.envelope = envelope;
                // The same model again (gateways re-announce periodically)
                // changes nothing: the bank, its baseline and its state stay.
                if let Some(entry) = self.banks.get(key.stream) {
                    let running = entry.bank.datasheet_design();
                    if *running.params() == file.thruster && *running.config() == file.bank_config()
                    {
                        tracing::debug!(thruster = %id, "model re-announced unchanged");
                        if let Some((_, at)) = self.announced.get_mut(key.stream) {
                            *at = Instant::now();
                        }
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
                let has_slot =
                    self.banks.contains_key(key.stream) || self.announced.contains_key(key.stream);
                if !has_slot && !self.take_slot(&id) {
                    return;
                }
                tracing::info!(thruster = %id, "model announced");
                self.announced
                    .insert(key.stream.into(), (design, Instant::now()));
                // The next batch builds the bank on the announced model; the
                // old bank's episode ends with an event saying why.
                if let Some(mut old) = self.remove_entry(key.stream, true) {
                    old.event_sequence += 1;
                    let event = wire::model_changed_event(
                        &old.id,
                        old.event_sequence,
                        old.bank.state(),
                        old.bank.last_sample_ns().unwrap_or(0),
                        &self.instance,
                    );
                    self.known_sequences
                        .insert(key.stream.into(), old.event_sequence);
                    tracing::info!(thruster = %id, "model changed: the bank restarts on the new one");
                    self.events.emit(&id, vec![event]).await;
                }
            }
            Err(e) => {
                if let Some(entry) = self.entry(key) {
                    entry.reject(Reason::BadModel, 1, &e);
                }
            }
        }
    }

    async fn batch(&mut self, key: &FleetKey<'_>, batch: &v1::MeasurementBatch, received: Instant) {
        if !self.has_entry(key) {
            return;
        }
        // Borrow only the map, so that the instance id and metrics stay usable.
        let Some(entry) = self.banks.get_mut(key.stream) else {
            return;
        };
        // The receive time: no second clock read.
        entry.last_seen = received;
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
        if !entry.admit(batch) {
            return;
        }
        wire::samples_into(batch, &mut self.samples);
        let keep_last = !self.restored.is_empty() && self.restored.contains_key(key.stream);
        let mut stepped = step_samples(
            entry,
            &self.samples,
            keep_last,
            self.estimate_interval_ns,
            &self.instance,
        );
        if let Some(out) = &stepped.last_output {
            settle_restored(
                &mut self.restored,
                key.stream,
                entry,
                out,
                &mut stepped.events,
                self.restore_confirm_ns,
                &self.instance,
            );
        }
        entry.accepted += stepped.accepted;
        entry.events += stepped.events.len() as u64;
        entry.check_interval();
        let baseline = entry.baseline_due(&self.instance);
        self.metrics.accepted.increment(stepped.accepted);
        self.metrics.batches.increment(1);
        if baseline.is_none() && stepped.events.is_empty() && stepped.estimates.is_empty() {
            return;
        }
        let id = entry.id.clone();
        if let Some(b) = baseline {
            self.publish_baseline(&id, b).await;
        }
        if !stepped.events.is_empty() {
            self.events.emit(&id, stepped.events).await;
        }
        for est in &stepped.estimates {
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
            tracing::error!(thruster = %id, error = %Chain(&e), "baseline not stored");
        }
        if b.state == v1::BaselineState::Commissioned as i32 && b.progress >= 1.0 {
            tracing::info!(thruster = %id, "baseline learned");
        }
        self.put_reliable(&id.baseline_key(), codec::encode(&b))
            .await;
    }

    /// Puts a status on its thruster's status key.
    pub(super) async fn put_status(&self, status: &v1::ThrusterStatus) {
        if let Ok(id) = ThrusterId::new(&status.vehicle_id, &status.thruster_id) {
            self.put_reliable(&id.status_key(), codec::encode(status))
                .await;
        }
    }

    pub(super) async fn put_reliable(&self, key: &str, payload: Vec<u8>) {
        if let Err(e) = self
            .session
            .put(key, payload)
            .congestion_control(CongestionControl::Block)
            .await
        {
            tracing::error!(key, error = %e, "put failed");
        }
    }

    /// Takes a quota slot for a new stream of `id`'s vehicle; a refusal is
    /// counted (`thruster_quota`) and logged, and creates nothing.
    fn take_slot(&self, id: &ThrusterId) -> bool {
        match self.quota.take(&id.vehicle) {
            Ok(()) => true,
            Err(why) => {
                observe::dropped(Reason::ThrusterQuota, 1, None, &format_args!("{id}: {why}"));
                false
            }
        }
    }

    /// Takes a stream's bank out, with its metrics and declared key: a
    /// `live` stream (batches may be in flight) hands its key to the receive
    /// threads to undeclare ([`PendingUndeclare`]); otherwise it goes now.
    fn remove_entry(&mut self, stream: &str, live: bool) -> Option<Box<Entry>> {
        let mut entry = self.banks.remove(stream)?;
        self.metrics.active_banks.decrement(1.0);
        if let Some(key) = entry.route_key.take() {
            self.declared -= 1;
            self.metrics.declared_streams.decrement(1.0);
            if live {
                self.pending_undeclare.hand_over(stream.into(), key);
            }
        }
        if !live {
            drop(self.pending_undeclare.take(stream));
        }
        Some(entry)
    }

    /// Retires a stream: its bank (with a final stale status), its
    /// announcement and its quota slot.
    pub(super) async fn retire(&mut self, stream: Box<str>, final_status: bool) {
        let announced = self.announced.remove(&stream).is_some();
        // Idle for `idle_timeout`, or released after its queued batches: no
        // batch of it is in flight, so its key can be undeclared here.
        let entry = self.remove_entry(&stream, false);
        if announced || entry.is_some() {
            let vehicle = stream.split('/').next().unwrap_or_default();
            self.quota.release(vehicle);
        }
        if let Some(entry) = entry {
            tracing::info!(thruster = %entry.id, accepted = entry.accepted, "bank retired");
            self.known_sequences
                .insert(stream.clone(), entry.event_sequence);
            if final_status {
                let status = entry.status(true, &self.instance, self.restored.get(&stream));
                self.put_status(&status).await;
            }
        }
    }

    async fn retire_idle(&mut self) {
        let mut idle: Vec<Box<str>> = self
            .banks
            .iter()
            .filter(|(_, e)| e.last_seen.elapsed() >= self.idle_timeout)
            .map(|(k, _)| k.clone())
            .collect();
        // Announced and never (or no longer) sending.
        idle.extend(
            self.announced
                .iter()
                .filter(|(k, (_, at))| {
                    !self.banks.contains_key(*k) && at.elapsed() >= self.idle_timeout
                })
                .map(|(k, _)| k.clone()),
        );
        for k in idle {
            self.retire(k, true).await;
        }
    }

    async fn retire_all(&mut self) {
        let all: Vec<Box<str>> = self.banks.keys().cloned().collect();
        for k in all {
            self.retire(k, true).await;
        }
    }
}
