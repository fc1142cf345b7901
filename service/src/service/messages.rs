//! What the receive path and the queryables send a worker.

use std::time::Instant;

use fleetdiag_proto::keys::FleetKeySpans;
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
        /// The key's parts, split and checked by the receive path.
        spans: FleetKeySpans,
        payload: ZBytes,
        received: Instant,
    },
    Shutdown {
        done: oneshot::Sender<()>,
    },
    /// The vehicle moves to another member: retire its banks once the
    /// batches queued before this are stepped (docs/cluster.md).
    Release {
        vehicle: Box<str>,
        done: oneshot::Sender<()>,
    },
}

/// What a new owner carries over for one stream of a vehicle it takes.
#[derive(Debug)]
pub(super) struct Adopted {
    pub(super) stream: Box<str>,
    pub(super) last_sequence: u64,
    /// The last event, when it is active.
    pub(super) active: Option<v1::FaultEvent>,
    pub(super) baseline: Option<v1::Baseline>,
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
    /// Streams of a vehicle this instance takes over: its banks continue
    /// from them; active faults are reported at once, restored.
    Adopt(Vec<Adopted>),
    /// A vehicle's presence token appeared or vanished.
    Presence { vehicle: Box<str>, online: bool },
}
