//! Start and shutdown: the session, the store's carry-over, the workers,
//! the subscriptions, the queryables and the liveliness token.

use std::collections::HashMap;
use std::future::Future;
use std::hash::BuildHasher;
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleetdiag_proto::codec;
use fleetdiag_proto::convert::is_active_state;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use tokio::sync::{mpsc, oneshot};

use super::cluster::{Cluster, Input, Membership, declare_inputs, declare_state};
use super::events::{CommitThenPublish, EventPath, PublishThenKeep};
use super::ingest::{PendingUndeclare, Router};
use super::messages::{Control, Work};
use super::queryables::{declare_fan_out, declare_history};
use super::quota::Quota;
use super::restore::Restored;
use super::worker::{Worker, WorkerMetrics};
use crate::config::{ConfigError, LoadedConfig};
use crate::journal::{self, JournalSender};
use crate::store::{EventStore, StoreError};

/// What a finished service run reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RunReport {
    /// The instance id used.
    pub instance_id: String,
    /// Whether every worker drained within the shutdown bound.
    pub drained: bool,
}

/// Why the service could not start or stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The configuration does not make a zenoh config.
    #[error("service config")]
    Config(#[from] ConfigError),
    /// The zenoh session did not open.
    #[error("opening the zenoh session")]
    Open(#[source] zenoh::Error),
    /// The event store could not be opened or read.
    #[error("event store")]
    Store(#[from] StoreError),
    /// A subscription, queryable or token was refused.
    #[error("declaring {what}")]
    Declare {
        /// What was declared.
        what: &'static str,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// The instance id is not a valid key chunk.
    #[error("instance id")]
    Key(#[from] keys::KeyError),
    /// The session did not close.
    #[error("closing the zenoh session")]
    Close(#[source] zenoh::Error),
    /// The task of a [`spawn`]ed service panicked or was cancelled.
    #[error("service task")]
    Task(#[from] tokio::task::JoinError),
    /// A [`spawn`]ed service ended without error before it was ready.
    #[error("the service stopped before it was ready")]
    NotReady,
}

/// A service running on the current tokio runtime, started by [`spawn`].
#[derive(Debug)]
pub struct Running {
    /// Its instance id.
    pub instance: String,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<Result<RunReport, ServiceError>>,
}

impl Running {
    /// Shuts it down as [`run`] does when its shutdown resolves, and waits
    /// for its report.
    pub async fn stop(self) -> Result<RunReport, ServiceError> {
        let _ = self.stop.send(());
        self.task.await?
    }
}

/// Starts [`run`] on the current runtime and returns once it is ready (its
/// subscriptions declared); [`Running::stop`] shuts it down. A service that
/// fails to start returns its error here.
pub async fn spawn(config: LoadedConfig) -> Result<Running, ServiceError> {
    let (stop, stop_rx) = oneshot::channel::<()>();
    let (ready, ready_rx) = oneshot::channel();
    let shutdown = async {
        let _ = stop_rx.await;
    };
    let task = tokio::spawn(run(config, shutdown, Some(ready)));
    match ready_rx.await {
        Ok(instance) => Ok(Running {
            instance,
            stop,
            task,
        }),
        Err(_) => Err(task.await?.err().unwrap_or(ServiceError::NotReady)),
    }
}

fn declaring(what: &'static str) -> impl FnOnce(zenoh::Error) -> ServiceError {
    move |source| ServiceError::Declare { what, source }
}

/// What the store carries over from a previous run, split by worker.
struct CarryOver {
    known_sequences: Vec<HashMap<Box<str>, u64>>,
    baselines: Vec<HashMap<Box<str>, v1::Baseline>>,
    restored: Vec<HashMap<Box<str>, Restored>>,
}

impl CarryOver {
    /// Nothing carried over, for `workers` workers.
    fn empty(workers: usize) -> Self {
        fn per_worker<V>(workers: usize) -> Vec<HashMap<Box<str>, V>> {
            (0..workers).map(|_| HashMap::new()).collect()
        }
        Self {
            known_sequences: per_worker(workers),
            baselines: per_worker(workers),
            restored: per_worker(workers),
        }
    }

    /// Read once at start, so that a new bank never waits for the store.
    fn read(
        store: &EventStore,
        workers: usize,
        worker_of: impl Fn(&str) -> usize,
    ) -> Result<Self, StoreError> {
        let mut c = Self::empty(workers);
        for (stream, last) in store.last_sequences()? {
            c.known_sequences[worker_of(&stream)].insert(stream.into(), last);
        }
        for (stream, baseline) in store.baselines()? {
            c.baselines[worker_of(&stream)].insert(stream.into(), baseline);
        }
        // Every stored thruster's last event, active or not: its status is
        // put at once and answered until its new bank settles it, so that a
        // consumer learns of events committed but never published (the
        // process was killed in between) from `last_event_sequence`.
        let last = store.last_events()?;
        let active = last.iter().filter(|e| is_active_state(e.to_state)).count();
        if !last.is_empty() {
            tracing::info!(
                thrusters = last.len(),
                active_faults = active,
                "last events restored from the store"
            );
        }
        for event in last {
            let Ok(id) = ThrusterId::new(&event.vehicle_id, &event.thruster_id) else {
                continue;
            };
            let stream = id.stream();
            c.restored[worker_of(&stream)].insert(
                stream.into(),
                Restored {
                    event,
                    first_sample_ns: None,
                },
            );
        }
        Ok(c)
    }
}

/// The running workers.
struct Workers {
    handles: Vec<tokio::task::JoinHandle<()>>,
    router: Router,
    control: Arc<Vec<mpsc::Sender<Control>>>,
    journal: tokio::task::JoinHandle<()>,
    journal_tx: JournalSender,
}

fn spawn_workers(
    config: &Arc<LoadedConfig>,
    session: &zenoh::Session,
    store: &Arc<EventStore>,
    instance: &str,
) -> Result<Workers, StoreError> {
    let settings = &config.config.service;
    let workers = config.workers();
    let hasher = std::collections::hash_map::RandomState::new();
    // In a group, what a vehicle carries over comes with the vehicle
    // when this instance takes it (cluster.rs).
    let carry = if config.config.cluster.enabled() {
        CarryOver::empty(workers)
    } else {
        CarryOver::read(store, workers, |stream| {
            (hasher.hash_one(stream) % workers as u64) as usize
        })?
    };
    let (journal_tx, journal) = journal::start(store.clone(), session.clone(), 1024);
    let events = event_path(store, session, &journal_tx);
    let pending_undeclare = Arc::new(PendingUndeclare::default());
    let quota = Arc::new(Quota::new(
        settings.max_thrusters_per_vehicle,
        settings.max_banks,
    ));
    let (mut work_tx, mut control_tx, mut handles) = (Vec::new(), Vec::new(), Vec::new());
    let per_worker = carry
        .restored
        .into_iter()
        .zip(carry.known_sequences)
        .zip(carry.baselines);
    for (index, ((restored, known_sequences), baselines)) in per_worker.enumerate() {
        let (wtx, wrx) = mpsc::channel(settings.queue_capacity);
        let (ctx, crx) = mpsc::channel(64);
        let worker = Worker {
            index,
            session: session.clone(),
            config: config.clone(),
            instance: instance.to_string(),
            banks: HashMap::new(),
            announced: HashMap::new(),
            quota: quota.clone(),
            known_sequences,
            restored,
            baselines,
            offline_vehicles: Default::default(),
            store: store.clone(),
            restore_confirm_ns: fleetdiag_fdi::seconds_to_ns(config.config.store.restore_confirm_s),
            events: events.clone(),
            scratch: v1::MeasurementBatch::default(),
            samples: Vec::new(),
            metrics: WorkerMetrics::register(index),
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
    Ok(Workers {
        handles,
        router: Router {
            work: Arc::new(work_tx),
            hasher,
            pending_undeclare,
            received_bytes: metrics::counter!("fleetdiag_received_bytes_total"),
        },
        control: Arc::new(control_tx),
        journal,
        journal_tx,
    })
}

/// Where the workers' fault events go: a durable store commits each before
/// it is published, an in-memory one keeps it after.
fn event_path(
    store: &EventStore,
    session: &zenoh::Session,
    journal: &JournalSender,
) -> Arc<dyn EventPath> {
    if store.is_durable() {
        Arc::new(CommitThenPublish {
            journal: journal.clone(),
        })
    } else {
        Arc::new(PublishThenKeep {
            session: session.clone(),
            journal: journal.clone(),
        })
    }
}

/// Everything the service declared on the session, undeclared at shutdown.
struct Declared {
    /// Fleet-wide or per `cluster.vehicles` pattern; none in a group (the
    /// cluster task subscribes per vehicle).
    measurements: Vec<zenoh::pubsub::Subscriber<()>>,
    cluster: ClusterRun,
    status: zenoh::query::Queryable<()>,
    commission: zenoh::query::Queryable<()>,
    history: zenoh::query::Queryable<()>,
    token: zenoh::liveliness::LivelinessToken,
}

/// The cluster task and what feeds it.
struct ClusterRun {
    inputs: mpsc::UnboundedSender<Input>,
    task: tokio::task::JoinHandle<()>,
    /// Its liveliness subscribers and handover queryable.
    _inputs_declared: Vec<Box<dyn std::any::Any + Send>>,
    state: Option<zenoh::query::Queryable<()>>,
    member_token: Option<zenoh::liveliness::LivelinessToken>,
}

/// Starts the cluster task (presence only, without a group) and, in a
/// group, declares this member: its state queryable, then its token.
async fn start_cluster(
    config: &Arc<LoadedConfig>,
    session: &zenoh::Session,
    workers: &Workers,
    store: &Arc<EventStore>,
    instance: &str,
    membership: Arc<Membership>,
) -> Result<ClusterRun, ServiceError> {
    let settings = config.config.cluster.clone();
    let (tx, rx) = mpsc::unbounded_channel();
    let inputs_declared = declare_inputs(session, &settings, instance, &tx)
        .await
        .map_err(declaring("the presence and membership subscribers"))?;
    let (mut state, mut member_token) = (None, None);
    if settings.enabled() {
        state = Some(
            declare_state(
                session,
                &settings.group,
                store.clone(),
                membership.clone(),
                instance.to_string(),
            )
            .await
            .map_err(declaring("the state queryable"))?,
        );
        member_token = Some(
            session
                .liveliness()
                .declare_token(keys::member_key(&settings.group, instance)?)
                .await
                .map_err(declaring("the member token"))?,
        );
    }
    let cluster = Cluster::new(
        session.clone(),
        settings,
        instance.to_string(),
        membership,
        workers.router.clone(),
        workers.control.clone(),
        workers.journal_tx.clone(),
        store.clone(),
        tx.clone(),
        Duration::from_secs_f64(config.config.service.idle_timeout_s),
    );
    Ok(ClusterRun {
        inputs: tx,
        task: tokio::spawn(cluster.run(rx)),
        _inputs_declared: inputs_declared,
        state,
        member_token,
    })
}

async fn declare(
    config: &Arc<LoadedConfig>,
    session: &zenoh::Session,
    workers: &Workers,
    store: &Arc<EventStore>,
    instance: &str,
) -> Result<Declared, ServiceError> {
    let cluster = &config.config.cluster;
    let mut measurements = Vec::new();
    if !cluster.enabled() {
        let keys: Vec<String> = if cluster.vehicles.is_empty() {
            vec![keys::ALL_MEASUREMENTS.into(), keys::ALL_MODELS.into()]
        } else {
            let mut keys = Vec::new();
            for pattern in &cluster.vehicles {
                keys.extend(keys::vehicle_subscriptions(pattern)?);
            }
            keys
        };
        for key in keys {
            let sub = workers
                .router
                .subscribe(session, key)
                .await
                .map_err(declaring("the measurement subscriber"))?;
            measurements.push(sub);
        }
    }
    let status = declare_fan_out(
        session,
        keys::ALL_STATUS,
        workers.control.clone(),
        |selector, reply| Control::Status { selector, reply },
        |s: &v1::ThrusterStatus| {
            let id = ThrusterId::new(&s.vehicle_id, &s.thruster_id).ok()?;
            Some((id.status_key(), codec::encode(s)))
        },
    )
    .await
    .map_err(declaring("the status queryable"))?;
    // An operator's query re-commissions every matching thruster (the
    // router lets only operators send it); each replies with its restarted
    // baseline on its commission key (the new one follows on its baseline key).
    let commission = declare_fan_out(
        session,
        keys::ALL_COMMISSION,
        workers.control.clone(),
        |selector, reply| Control::Recommission { selector, reply },
        |b: &v1::Baseline| {
            let id = ThrusterId::new(&b.vehicle_id, &b.thruster_id).ok()?;
            Some((id.commission_key(), codec::encode(b)))
        },
    )
    .await
    .map_err(declaring("the commission queryable"))?;
    let membership = Arc::new(Membership::new(instance, cluster.enabled()));
    let history = declare_history(session, store.clone(), membership.clone())
        .await
        .map_err(declaring("the history queryable"))?;
    let cluster = start_cluster(config, session, workers, store, instance, membership).await?;
    let token = session
        .liveliness()
        .declare_token(keys::instance_key(instance)?)
        .await
        .map_err(declaring("the liveliness token"))?;
    Ok(Declared {
        measurements,
        cluster,
        status,
        commission,
        history,
        token,
    })
}

/// Runs the service until `shutdown` resolves, then stops subscribing,
/// drains the queues, publishes final (stale) statuses and closes the
/// session, within `shutdown_timeout_s`. `ready` is told the instance id
/// once the subscriptions are declared.
pub async fn run(
    config: LoadedConfig,
    shutdown: impl Future<Output = ()>,
    ready: Option<oneshot::Sender<String>>,
) -> Result<RunReport, ServiceError> {
    let instance = config.instance_id();
    let priority = config.config.service.realtime_priority;
    if priority > 0 && crate::scheduling::current() != Some(priority) {
        // Only the process's first thread can give it to all the others.
        tracing::warn!(
            priority,
            "realtime_priority is not in effect: call fleetdiag::scheduling::apply before the runtime starts (fleetdiag run does)"
        );
    }
    let session = zenoh::open(config.zenoh_config()?)
        .await
        .map_err(ServiceError::Open)?;
    let store = Arc::new(EventStore::open(
        config.store_path.as_deref(),
        config.config.store.retain_events_per_thruster,
    )?);
    let config = Arc::new(config);
    let workers = spawn_workers(&config, &session, &store, &instance)?;
    let declared = declare(&config, &session, &workers, &store, &instance).await?;
    tracing::info!(instance, workers = config.workers(), "fleetdiag running");
    if let Some(ready) = ready {
        let _ = ready.send(instance.clone());
    }

    shutdown.await;
    let bound = Duration::from_secs_f64(config.config.service.shutdown_timeout_s);
    let drained = stop(workers, declared, bound).await;
    session.close().await.map_err(ServiceError::Close)?;
    Ok(RunReport {
        instance_id: instance,
        drained,
    })
}

/// Unsubscribes, drains every worker and the journal within `bound`, and
/// undeclares the rest; whether everything drained in time.
async fn stop(workers: Workers, declared: Declared, bound: Duration) -> bool {
    tracing::info!("shutting down: unsubscribing, draining queues");
    let started = Instant::now();
    let cluster = declared.cluster;
    // In a group: every vehicle is handed over before the member token goes.
    let (done, handed_over) = oneshot::channel();
    if cluster.inputs.send(Input::Stop(done)).is_ok() {
        let _ = tokio::time::timeout(bound, handed_over).await;
    }
    cluster.task.abort();
    if let Some(token) = cluster.member_token {
        let _ = token.undeclare().await;
    }
    if let Some(state) = cluster.state {
        let _ = state.undeclare().await;
    }
    for s in declared.measurements {
        let _ = s.undeclare().await;
    }
    let drain = async {
        let mut waits = Vec::new();
        for tx in workers.router.work.iter() {
            let (done, rx) = oneshot::channel();
            if tx.send(Work::Shutdown { done }).await.is_ok() {
                waits.push(rx);
            }
        }
        for rx in waits {
            let _ = rx.await;
        }
    };
    let left = bound.saturating_sub(started.elapsed());
    let mut drained = tokio::time::timeout(left, drain).await.is_ok();
    for h in workers.handles {
        h.abort();
    }
    // The workers are gone, and with them the journal's senders: it ends
    // once every queued event is committed and published.
    drop(workers.router);
    drop(workers.journal_tx);
    let left = bound.saturating_sub(started.elapsed());
    drained &= tokio::time::timeout(left, workers.journal).await.is_ok();
    if !drained {
        tracing::warn!("shutdown bound reached before every queue drained");
    }
    let _ = declared.status.undeclare().await;
    let _ = declared.history.undeclare().await;
    let _ = declared.commission.undeclare().await;
    let _ = declared.token.undeclare().await;
    drained
}
