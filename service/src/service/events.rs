//! The one path of a batch's fault events: to the journal, which stores
//! them, and to the wire, in the order the store mode needs.

use std::future::Future;
use std::pin::Pin;

use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1;

use crate::journal::{self, JournalSender, Journaled};

/// A future an [`EventPath`] returns (events are rare: boxing is free).
pub(super) type Emitting<'a> = Pin<Box<dyn Future<Output = ()> + Send + 'a>>;

/// Where a worker hands the fault events of one batch.
pub(super) trait EventPath: Send + Sync {
    /// Publishes and stores `events` of `thruster`, in order.
    fn emit<'a>(&'a self, thruster: &'a ThrusterId, events: Vec<v1::FaultEvent>) -> Emitting<'a>;
}

/// The store is a file: the journal commits, then publishes (a published
/// event survives a SIGKILL).
#[derive(Debug)]
pub(super) struct CommitThenPublish {
    /// The journal's queue.
    pub journal: JournalSender,
}

impl EventPath for CommitThenPublish {
    fn emit<'a>(&'a self, thruster: &'a ThrusterId, events: Vec<v1::FaultEvent>) -> Emitting<'a> {
        Box::pin(async move { keep(&self.journal, thruster, events).await })
    }
}

/// The store is in memory: nothing to wait for, so publish at once and
/// keep the events for history queries after.
#[derive(Debug)]
pub(super) struct PublishThenKeep {
    /// The worker's session.
    pub session: zenoh::Session,
    /// The journal's queue.
    pub journal: JournalSender,
}

impl EventPath for PublishThenKeep {
    fn emit<'a>(&'a self, thruster: &'a ThrusterId, events: Vec<v1::FaultEvent>) -> Emitting<'a> {
        Box::pin(async move {
            for ev in &events {
                if let Some(put) = journal::event_put(&self.session, ev)
                    && let Err(e) = put.await
                {
                    tracing::error!(%thruster, error = %e, "event put failed");
                }
            }
            keep(&self.journal, thruster, events).await;
        })
    }
}

async fn keep(journal: &JournalSender, thruster: &ThrusterId, events: Vec<v1::FaultEvent>) {
    if journal.send(Journaled::Events(events)).await.is_err() {
        tracing::error!(%thruster, "journal closed; events not stored");
    }
}
