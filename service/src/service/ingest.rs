//! The receive path: from a Zenoh sample to a worker's queue, and the
//! measurement keys handed back to it to undeclare.

use std::collections::HashMap;
use std::hash::BuildHasher;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use fleetdiag_proto::keys::{self, FleetChannel};
use tokio::sync::mpsc;
use zenoh::bytes::ZBytes;
use zenoh::key_expr::KeyExpr;

use super::messages::Work;
use crate::observe::{self, Reason};

/// Senders into the workers, shared by the subscriber callbacks.
#[derive(Clone)]
pub(super) struct Router {
    pub(super) work: Arc<Vec<mpsc::Sender<Work>>>,
    pub(super) hasher: std::collections::hash_map::RandomState,
    pub(super) pending_undeclare: Arc<PendingUndeclare>,
    /// Bytes of fleet payloads received (what a group member's share is
    /// measured in).
    pub(super) received_bytes: metrics::Counter,
}

/// Measurement keys that a worker has stopped using, waiting to be
/// undeclared by a receive thread.
///
/// zenoh 1.10's session forgets a declared key's id before its routing
/// tables stop using the id, so a batch routed with the id in between is
/// dropped ("Received Data for unknown expr_id"; the service then counts a
/// sequence gap; docs/performance.md). The receive thread delivers a link's
/// batches one at a time; undeclaring a stream's key right after one of its
/// batches was delivered, on that thread, leaves no batch of the stream
/// routed with the id and not yet delivered (unless a second link carries
/// the same stream).
#[derive(Default)]
pub(super) struct PendingUndeclare {
    /// `keys.len()`, read without the lock on every batch.
    count: AtomicUsize,
    keys: Mutex<HashMap<Box<str>, KeyExpr<'static>>>,
}

impl PendingUndeclare {
    pub(super) fn hand_over(&self, stream: Box<str>, key: KeyExpr<'static>) {
        let mut keys = self.keys.lock().unwrap_or_else(|e| e.into_inner());
        if keys.insert(stream, key).is_none() {
            self.count.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Takes `stream`'s key back, still declared.
    pub(super) fn take(&self, stream: &str) -> Option<KeyExpr<'static>> {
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
    /// Subscribes to `key` (measurements, models), each sample to
    /// [`Router::ingest`].
    pub(super) async fn subscribe(
        &self,
        session: &zenoh::Session,
        key: String,
    ) -> zenoh::Result<zenoh::pubsub::Subscriber<()>> {
        let r = self.clone();
        session
            .declare_subscriber(key)
            .callback(move |s| r.ingest(s.key_expr(), s.payload(), Instant::now()))
            .await
    }

    /// The worker that owns `stream`'s bank.
    pub(super) fn worker_of(&self, stream: &str) -> usize {
        (self.hasher.hash_one(stream) % self.work.len() as u64) as usize
    }

    /// Checks the key, hashes its stream to a worker and hands the payload
    /// over. Never blocks: a full queue drops the item, counted.
    pub(super) fn ingest(&self, key: &KeyExpr<'static>, payload: &ZBytes, received: Instant) {
        let (stream, spans) = match keys::split_fleet_key(key.as_str()) {
            Ok(k) if k.channel == FleetChannel::Truth => return,
            Ok(k) => (k.stream, k.spans()),
            Err(e) => {
                observe::dropped(Reason::BadKey, 1, None, &e);
                return;
            }
        };
        self.received_bytes.increment(payload.len() as u64);
        let worker = self.worker_of(stream);
        let item = Work::Payload {
            key: key.clone(),
            spans,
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
