//! The fleet service: subscribes to every thruster's measurements, runs one
//! observer bank per thruster on a worker chosen by hashing its id, and
//! publishes fault events, estimates and statuses.
//!
//! ```text
//! zenoh subscriber callback ── parse key, decode once ── try_send ──▶ worker i (bounded queue)
//!   (never blocks: a full queue drops the newest batch, counted)        owns its banks, no shared lock
//! status queryable ── control channel of every worker ──▶ replies
//! ```

use std::collections::HashMap;
use std::future::Future;
use std::hash::BuildHasher;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleetdiag_fdi::{Bank, Output};
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, FleetChannel, ThrusterId};
use fleetdiag_proto::v1;
use tokio::sync::{mpsc, oneshot};
use zenoh::key_expr::{OwnedKeyExpr, keyexpr};
use zenoh::qos::CongestionControl;

use crate::config::LoadedConfig;
use crate::model_file::ModelFile;
use crate::observe::{self, Reason};
use crate::wire;

/// Work for a worker, in arrival order.
#[derive(Debug)]
enum Work {
    Batch {
        id: ThrusterId,
        batch: v1::MeasurementBatch,
        received: Instant,
    },
    Model {
        id: ThrusterId,
        model: v1::ThrusterModel,
    },
    Rejected {
        id: ThrusterId,
        reason: Reason,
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
}

/// One thruster on a worker.
#[derive(Debug)]
struct Entry {
    bank: Bank,
    last_sequence: Option<u64>,
    accepted: u64,
    rejected: [u64; Reason::PER_THRUSTER.len()],
    events: u64,
    last_seen: Instant,
    next_estimate_ns: i64,
}

impl Entry {
    fn reject(
        &mut self,
        id: &ThrusterId,
        reason: Reason,
        count: u64,
        detail: &dyn std::fmt::Display,
    ) {
        if let Some(slot) = reason.slot() {
            self.rejected[slot] += count;
        }
        observe::dropped(reason, count, Some(id), detail);
    }

    fn status(&self, id: &ThrusterId, stale: bool, instance: &str) -> v1::ThrusterStatus {
        let state = self.bank.state();
        let est = self.bank.estimates();
        v1::ThrusterStatus {
            vehicle_id: id.vehicle.clone(),
            thruster_id: id.thruster.clone(),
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
        }
    }
}

struct Worker {
    index: usize,
    session: zenoh::Session,
    config: Arc<LoadedConfig>,
    instance: String,
    banks: HashMap<ThrusterId, Entry>,
    announced: HashMap<ThrusterId, ModelFile>,
    /// Event sequence numbers survive a bank's retirement.
    event_sequence: HashMap<ThrusterId, u64>,
    estimate_interval_ns: i64,
    idle_timeout: Duration,
}

impl Worker {
    async fn run(mut self, mut work: mpsc::Receiver<Work>, mut control: mpsc::Receiver<Control>) {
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
                    Some(w) => self.handle(w).await,
                    None => return,
                },
                _ = tick.tick() => self.retire_idle().await,
            }
            metrics::gauge!("fleetdiag_queue_depth", "worker" => self.index.to_string())
                .set((work.max_capacity() - work.capacity()) as f64);
        }
    }

    fn control(&self, c: Control) {
        match c {
            Control::Status { selector, reply } => {
                let statuses = self
                    .banks
                    .iter()
                    .filter(|(id, _)| {
                        keyexpr::new(id.status_key().as_str()).is_ok_and(|k| selector.intersects(k))
                    })
                    .map(|(id, e)| e.status(id, false, &self.instance))
                    .collect();
                let _ = reply.send(statuses);
            }
        }
    }

    fn model_for(&self, id: &ThrusterId) -> ModelFile {
        self.announced
            .get(id)
            .copied()
            .unwrap_or_else(|| *self.config.model_for(&id.vehicle, &id.thruster))
    }

    fn new_entry(&self, id: &ThrusterId) -> Option<Entry> {
        let model = self.model_for(id);
        let bank = match Bank::new(model.thruster, model.bank_config()) {
            Ok(b) => b,
            Err(e) => {
                // The configured model was validated at start; only an
                // announcement can fail here: fall back to the config.
                observe::dropped(Reason::BadModel, 1, Some(id), &e);
                let fallback = *self.config.model_for(&id.vehicle, &id.thruster);
                Bank::new(fallback.thruster, fallback.bank_config()).ok()?
            }
        };
        metrics::gauge!("fleetdiag_active_banks").increment(1.0);
        tracing::info!(thruster = %id, worker = self.index, "bank created");
        Some(Entry {
            bank,
            last_sequence: None,
            accepted: 0,
            rejected: [0; Reason::PER_THRUSTER.len()],
            events: 0,
            last_seen: Instant::now(),
            next_estimate_ns: i64::MIN,
        })
    }

    async fn handle(&mut self, w: Work) {
        match w {
            Work::Batch {
                id,
                batch,
                received,
            } => {
                self.batch(&id, &batch).await;
                metrics::histogram!("fleetdiag_batch_latency_seconds")
                    .record(received.elapsed().as_secs_f64());
            }
            Work::Model { id, model } => match wire::model_from_wire(&model) {
                Ok((params, envelope)) => {
                    let mut file = *self.config.model_for(&id.vehicle, &id.thruster);
                    file.thruster = params;
                    if let Some(env) = envelope {
                        file.envelope = env;
                    }
                    if let Err(e) = Bank::new(file.thruster, file.bank_config()) {
                        observe::dropped(Reason::BadModel, 1, Some(&id), &e);
                        return;
                    }
                    tracing::info!(thruster = %id, "model announced");
                    self.announced.insert(id.clone(), file);
                    // The next batch builds the bank on the announced model.
                    if self.banks.remove(&id).is_some() {
                        metrics::gauge!("fleetdiag_active_banks").decrement(1.0);
                    }
                }
                Err(e) => observe::dropped(Reason::BadModel, 1, Some(&id), &e),
            },
            Work::Rejected { id, reason } => {
                if !self.banks.contains_key(&id)
                    && let Some(entry) = self.new_entry(&id)
                {
                    self.banks.insert(id.clone(), entry);
                }
                if let Some(e) = self.banks.get_mut(&id) {
                    e.reject(&id, reason, 1, &"payload refused");
                }
            }
            Work::Shutdown { .. } => {}
        }
    }

    async fn batch(&mut self, id: &ThrusterId, batch: &v1::MeasurementBatch) {
        if !self.banks.contains_key(id) {
            let Some(entry) = self.new_entry(id) else {
                return;
            };
            self.banks.insert(id.clone(), entry);
        }
        let Some(entry) = self.banks.get_mut(id) else {
            return;
        };
        entry.last_seen = Instant::now();
        // The key is authoritative (the router's ACL is on keys).
        if (!batch.vehicle_id.is_empty() && batch.vehicle_id != id.vehicle)
            || (!batch.thruster_id.is_empty() && batch.thruster_id != id.thruster)
        {
            entry.reject(
                id,
                Reason::IdMismatch,
                1,
                &format_args!("payload says {}/{}", batch.vehicle_id, batch.thruster_id),
            );
            return;
        }
        match entry.last_sequence {
            Some(last) if batch.sequence <= last => {
                entry.reject(
                    id,
                    Reason::SequenceRepeat,
                    1,
                    &format_args!("sequence {} after {last}", batch.sequence),
                );
                return;
            }
            Some(last) if batch.sequence > last + 1 => {
                let missing = batch.sequence - last - 1;
                entry.reject(
                    id,
                    Reason::SequenceGap,
                    missing,
                    &format_args!("{missing} batches missing before {}", batch.sequence),
                );
                entry.bank.resynchronise();
            }
            _ => {}
        }
        entry.last_sequence = Some(batch.sequence);
        let mut accepted = 0u64;
        let mut events: Vec<v1::FaultEvent> = Vec::new();
        let mut estimates: Vec<v1::EstimateUpdate> = Vec::new();
        let mut seq = self.event_sequence.get(id).copied().unwrap_or(0);
        for i in 0..batch.t_ns.len() {
            match entry.bank.step(&wire::sample_at(batch, i)) {
                Ok(out) => {
                    accepted += 1;
                    if let Some(tr) = out.transition {
                        seq += 1;
                        events.push(wire::fault_event(id, seq, &tr, &out, &self.instance));
                    }
                    if estimate_due(entry, &out, self.estimate_interval_ns) {
                        estimates.push(wire::estimate_update(id, &out, &self.instance));
                    }
                }
                Err(e) => entry.reject(id, Reason::from_sample(e.reason()), 1, &e),
            }
        }
        entry.accepted += accepted;
        entry.events += events.len() as u64;
        self.event_sequence.insert(id.clone(), seq);
        metrics::counter!("fleetdiag_samples_accepted_total").increment(accepted);
        metrics::counter!("fleetdiag_batches_total").increment(1);
        for ev in &events {
            let to =
                v1::DiagnosisState::try_from(ev.to_state).map_or("unknown", |s| s.as_str_name());
            let kind = v1::FaultKind::try_from(ev.kind).map_or("unknown", |k| k.as_str_name());
            metrics::counter!("fleetdiag_events_total", "to_state" => to, "kind" => kind)
                .increment(1);
            tracing::info!(thruster = %id, sequence = ev.event_sequence, to, kind, magnitude = ev.magnitude, "fault event");
            self.put_reliable(&id.events_key(), codec::encode(ev)).await;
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

    async fn retire(&mut self, id: ThrusterId) {
        if let Some(entry) = self.banks.remove(&id) {
            metrics::gauge!("fleetdiag_active_banks").decrement(1.0);
            let status = entry.status(&id, true, &self.instance);
            tracing::info!(thruster = %id, accepted = entry.accepted, "bank retired");
            self.put_reliable(&id.status_key(), codec::encode(&status))
                .await;
        }
    }

    async fn retire_idle(&mut self) {
        let idle: Vec<ThrusterId> = self
            .banks
            .iter()
            .filter(|(_, e)| e.last_seen.elapsed() >= self.idle_timeout)
            .map(|(id, _)| id.clone())
            .collect();
        for id in idle {
            self.retire(id).await;
        }
    }

    async fn retire_all(&mut self) {
        let all: Vec<ThrusterId> = self.banks.keys().cloned().collect();
        for id in all {
            self.retire(id).await;
        }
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

/// Senders into the workers, shared by the subscriber callbacks.
#[derive(Clone)]
struct Router {
    work: Arc<Vec<mpsc::Sender<Work>>>,
    hasher: std::collections::hash_map::RandomState,
}

impl Router {
    fn worker_of(&self, id: &ThrusterId) -> usize {
        (self.hasher.hash_one(id) % self.work.len() as u64) as usize
    }

    /// Never blocks: a full queue drops the item, counted.
    fn offer(&self, id: &ThrusterId, item: Work) {
        match self.work[self.worker_of(id)].try_send(item) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                observe::dropped(
                    Reason::QueueFull,
                    1,
                    Some(id),
                    &"worker queue full, batch dropped",
                );
            }
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }

    fn ingest(&self, key: &str, payload: &[u8], received: Instant) {
        let (id, channel) = match keys::parse_fleet_key(key) {
            Ok(x) => x,
            Err(e) => {
                observe::dropped(Reason::BadKey, 1, None, &e);
                return;
            }
        };
        let item = match channel {
            FleetChannel::Measurements => match codec::decode_batch(payload) {
                Ok(batch) => Work::Batch {
                    id: id.clone(),
                    batch,
                    received,
                },
                Err(e) => Work::Rejected {
                    id: id.clone(),
                    reason: Reason::from_decode(&e),
                },
            },
            FleetChannel::Model => match codec::decode_model(payload) {
                Ok(model) => Work::Model {
                    id: id.clone(),
                    model,
                },
                Err(_) => Work::Rejected {
                    id: id.clone(),
                    reason: Reason::BadModel,
                },
            },
            // Not subscribed: simulator ground truth is for scorers only.
            FleetChannel::Truth => return,
        };
        self.offer(&id, item);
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
    let zenoh_config = config.zenoh_config()?;
    let session = zenoh::open(zenoh_config)
        .await
        .map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
    let config = Arc::new(config);
    let settings = config.config.service.clone();
    let workers = config.workers();
    let mut work_tx = Vec::with_capacity(workers);
    let mut control_tx = Vec::with_capacity(workers);
    let mut handles = Vec::with_capacity(workers);
    for index in 0..workers {
        let (wtx, wrx) = mpsc::channel(settings.queue_capacity);
        let (ctx, crx) = mpsc::channel(64);
        let worker = Worker {
            index,
            session: session.clone(),
            config: config.clone(),
            instance: instance.clone(),
            banks: HashMap::new(),
            announced: HashMap::new(),
            event_sequence: HashMap::new(),
            estimate_interval_ns: (1e9 / settings.estimate_rate_hz).round() as i64,
            idle_timeout: Duration::from_secs_f64(settings.idle_timeout_s),
        };
        handles.push(tokio::spawn(worker.run(wrx, crx)));
        work_tx.push(wtx);
        control_tx.push(ctx);
    }
    let router = Router {
        work: Arc::new(work_tx),
        hasher: Default::default(),
    };
    let zerr = |what: &str, e: zenoh::Error| anyhow::anyhow!("{what}: {e}");
    let r = router.clone();
    let measurements = session
        .declare_subscriber(keys::ALL_MEASUREMENTS)
        .callback(move |sample| {
            let payload = sample.payload().to_bytes();
            r.ingest(sample.key_expr().as_str(), &payload, Instant::now());
        })
        .await
        .map_err(|e| zerr("subscribing to measurements", e))?;
    let r = router.clone();
    let models = session
        .declare_subscriber(keys::ALL_MODELS)
        .callback(move |sample| {
            let payload = sample.payload().to_bytes();
            r.ingest(sample.key_expr().as_str(), &payload, Instant::now());
        })
        .await
        .map_err(|e| zerr("subscribing to models", e))?;
    let runtime = tokio::runtime::Handle::current();
    let control = Arc::new(control_tx);
    let queryable = session
        .declare_queryable(keys::ALL_STATUS)
        .callback(move |query| {
            let control = control.clone();
            runtime.spawn(async move {
                let selector = query.key_expr().clone().into_owned();
                let selector: OwnedKeyExpr = selector.into();
                let mut statuses = Vec::new();
                for tx in control.iter() {
                    let (reply, rx) = oneshot::channel();
                    if tx
                        .send(Control::Status {
                            selector: selector.clone(),
                            reply,
                        })
                        .await
                        .is_ok()
                        && let Ok(mut s) = rx.await
                    {
                        statuses.append(&mut s);
                    }
                }
                for s in statuses {
                    let Ok(id) = ThrusterId::new(&s.vehicle_id, &s.thruster_id) else {
                        continue;
                    };
                    if let Err(e) = query.reply(id.status_key(), codec::encode(&s)).await {
                        tracing::warn!(error = %e, "status reply failed");
                    }
                }
            });
        })
        .await
        .map_err(|e| zerr("declaring the status queryable", e))?;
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
    let drained = tokio::time::timeout(deadline, drain).await.is_ok();
    if !drained {
        tracing::warn!("shutdown bound reached before every queue drained");
    }
    for h in handles {
        h.abort();
    }
    let _ = queryable.undeclare().await;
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
