//! What the receive path and the queryables send a worker.

use std::time::Instant;

use fleetdiag_proto::v1;
use tokio::sync::oneshot;
use zenoh::bytes::ZBytes;
use zenoh::key_expr::{KeyExpr, OwnedKeyExpr};

/// Work for a worker, in arrival order. The payload travels undecoded (a
/// reference-counted buffer, no copy) and is decoded once, by its worker,
/// into a reused batch: the receive path does no allocation and no parsing
/// beyond the key.
#[derive(Debug)]
pub(super) enum Work {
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
pub(super) enum Control {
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
