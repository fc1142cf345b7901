//! The journal: the one path of every fault event from a worker to the wire.
//!
//! ```text
//! worker ── events of a batch ──▶ bounded queue ──▶ journal thread
//!                                                    1. append all pending events in one transaction (durable)
//!                                                    2. put each on diag/{v}/thruster/{t}/events
//! ```
//!
//! With a store file, committing before publishing is what makes a
//! published event survive a SIGKILL, at the price of one fsync in each
//! event's latency; grouping what is pending into one transaction (group commit)
//! keeps a burst of events from many thrusters to one fsync instead of one
//! per batch. A full queue makes the worker wait (events are never dropped);
//! the worker's own queue then fills and measurements are dropped and counted
//! there instead.
//!
//! With the store in memory there is no durability to wait for: the worker
//! publishes each event itself, at once, and the journal only keeps it for
//! history queries.
//!
//! In a group (docs/cluster.md) the journal is also the one writer of the
//! replica: events and baselines of vehicles this instance is runner-up
//! for are stored without publishing, a handover replaces a vehicle's
//! records, and a flush tells when everything queued before it is stored.

use std::sync::Arc;
use std::time::Instant;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1;
use tokio::sync::mpsc;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

use crate::store::EventStore;

/// Most events committed in one transaction.
const MAX_GROUP: usize = 4096;

/// What the journal is given, in order.
#[derive(Debug)]
pub enum Journaled {
    /// This instance's events: stored, then (store file) published.
    Events(Vec<v1::FaultEvent>),
    /// Another member's events (replica): stored only.
    Replica(Vec<v1::FaultEvent>),
    /// Another member's commissioned baseline (replica): stored only.
    ReplicaBaseline(Box<v1::Baseline>),
    /// Everything a vehicle's owner stored: replaces the local copy (but
    /// for events newer than it, if `keep_newer`: heard live since).
    Replace {
        /// The owner's state.
        state: Box<v1::Handover>,
        /// Keep local events numbered after the state's.
        keep_newer: bool,
    },
    /// Answered once everything queued before it is stored and published.
    Flush(tokio::sync::oneshot::Sender<()>),
}

/// The sending side, one clone per worker.
pub type JournalSender = mpsc::Sender<Journaled>;

/// Starts the journal on tokio's blocking pool. It ends when every sender
/// is dropped and what was queued is committed and published.
pub fn start(
    store: Arc<EventStore>,
    session: zenoh::Session,
    capacity: usize,
) -> (JournalSender, tokio::task::JoinHandle<()>) {
    let (tx, rx) = mpsc::channel(capacity);
    let handle = tokio::task::spawn_blocking(move || run(&store, &session, rx));
    (tx, handle)
}

fn run(store: &EventStore, session: &zenoh::Session, mut rx: mpsc::Receiver<Journaled>) {
    let commits = metrics::histogram!("fleetdiag_store_commit_seconds");
    let store_errors = metrics::counter!("fleetdiag_store_errors_total");
    let mut group: Vec<v1::FaultEvent> = Vec::new();
    let mut replica: Vec<v1::FaultEvent> = Vec::new();
    while let Some(first) = rx.blocking_recv() {
        group.clear();
        replica.clear();
        let mut next = Some(first);
        // Group what is pending, up to the first item that must wait for it.
        let mut after = None;
        while let Some(item) = next.take() {
            match item {
                Journaled::Events(mut e) => group.append(&mut e),
                Journaled::Replica(mut e) => replica.append(&mut e),
                other => {
                    after = Some(other);
                    break;
                }
            }
            if group.len() + replica.len() < MAX_GROUP {
                next = rx.try_recv().ok();
            }
        }
        let started = Instant::now();
        let stored = store.append(&group).and_then(|()| store.append(&replica));
        if let Err(e) = stored {
            // Safety data goes out even when it cannot be kept: publishing
            // unstored beats withholding. Counted and logged.
            store_errors.increment(1);
            tracing::error!(error = %crate::observe::Chain(&e), events = group.len(), "events not stored; publishing anyway");
        }
        commits.record(started.elapsed().as_secs_f64());
        if store.is_durable() {
            for ev in &group {
                publish(session, ev);
            }
        }
        let outcome = match after {
            None => Ok(()),
            Some(Journaled::ReplicaBaseline(b)) => store.put_baseline(&b),
            Some(Journaled::Replace { state, keep_newer }) => {
                store.replace_vehicle(&state, keep_newer)
            }
            Some(Journaled::Flush(done)) => {
                let _ = done.send(());
                Ok(())
            }
            // Grouped above, never held back.
            Some(Journaled::Events(_) | Journaled::Replica(_)) => Ok(()),
        };
        if let Err(e) = outcome {
            store_errors.increment(1);
            tracing::error!(error = %crate::observe::Chain(&e), "replica not stored");
        }
    }
}

fn publish(session: &zenoh::Session, ev: &v1::FaultEvent) {
    if let Some(put) = event_put(session, ev)
        && let Err(e) = put.wait()
    {
        tracing::error!(thruster = %format_args!("{}/{}", ev.vehicle_id, ev.thruster_id), error = %e, "event put failed");
    }
}

/// Counts and logs an event, and builds its put: events are rare and
/// urgent, so they have their own priority, go out at once (express) and
/// are never dropped for congestion.
pub fn event_put<'a>(
    session: &'a zenoh::Session,
    ev: &v1::FaultEvent,
) -> Option<zenoh::session::SessionPutBuilder<'a, 'static>> {
    let id = ThrusterId::new(&ev.vehicle_id, &ev.thruster_id).ok()?;
    let to = v1::DiagnosisState::try_from(ev.to_state).map_or("unknown", |s| s.as_str_name());
    let kind = v1::FaultKind::try_from(ev.kind).map_or("unknown", |k| k.as_str_name());
    metrics::counter!("fleetdiag_events_total", "to_state" => to, "kind" => kind).increment(1);
    tracing::info!(thruster = %id, sequence = ev.event_sequence, to, kind, magnitude = ev.magnitude, "fault event");
    Some(
        session
            .put(id.events_key(), codec::encode(ev))
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .express(true),
    )
}
