//! Sessions of a test: a router, collecting subscribers, status and
//! commission queries.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleetdiag_proto::codec;
use fleetdiag_proto::v1;

use crate::{TIMEOUT, loopback};

/// A Zenoh router (a session in router mode) on `endpoint`, optionally
/// connected to `connect`.
pub async fn router(endpoint: &str, connect: Option<&str>) -> zenoh::Session {
    let c = loopback::config("router", Some(endpoint), connect).expect("config");
    tokio::time::timeout(TIMEOUT, zenoh::open(c))
        .await
        .expect("router opens in time")
        .expect("router opens")
}

/// Collected messages of one kind.
pub type Collected<T> = Arc<Mutex<Vec<T>>>;

/// Subscribes and decodes every message on `key` into a shared vector.
pub async fn collect<T: Send + 'static>(
    session: &zenoh::Session,
    key: &str,
    decode: fn(&[u8]) -> Result<T, codec::DecodeError>,
) -> (zenoh::pubsub::Subscriber<()>, Collected<T>) {
    let out: Collected<T> = Arc::default();
    let o = out.clone();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s| {
            if let Ok(m) = decode(&s.payload().to_bytes()) {
                o.lock().unwrap_or_else(|p| p.into_inner()).push(m);
            }
        })
        .await
        .expect("subscribe");
    (sub, out)
}

/// A snapshot of a collected vector.
pub fn snapshot<T: Clone>(c: &Collected<T>) -> Vec<T> {
    c.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Polls the status of every thruster until their accepted samples sum to
/// `expected` (or the timeout); returns the last answer.
pub async fn wait_accepted(
    session: &zenoh::Session,
    selector: &str,
    expected: u64,
) -> Vec<v1::ThrusterStatus> {
    fleetdiag::watch::wait_accepted(session, selector, expected, TIMEOUT)
        .await
        .expect("status query")
}

/// Sends a query on a thruster's commission key from `session` and returns
/// the restarted baseline it is answered with (None: no answer within
/// `within`, as when the router refuses the query).
pub async fn recommission(
    session: &zenoh::Session,
    commission_key: &str,
    within: Duration,
) -> Option<v1::Baseline> {
    let replies = session.get(commission_key).await.expect("query sent");
    let reply = tokio::time::timeout(within, replies.recv_async())
        .await
        .ok()?
        .ok()?;
    let sample = reply.result().ok()?;
    Some(codec::decode_baseline(&sample.payload().to_bytes()).expect("a baseline"))
}

/// Waits until `events` holds, for every thruster in `statuses`, the event
/// numbered its `last_event_sequence` (every event the service counted has
/// arrived); returns them. Panics after [`TIMEOUT`].
pub async fn wait_events(
    events: &Collected<v1::FaultEvent>,
    statuses: &[v1::ThrusterStatus],
) -> Vec<v1::FaultEvent> {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let seen = snapshot(events);
        if fleetdiag::watch::events_arrived(statuses, &seen) {
            return seen;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "events counted in the statuses never arrived"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits until `collected` holds at least `n` items; returns them. Panics
/// after [`TIMEOUT`].
pub async fn wait_len<T: Clone>(collected: &Collected<T>, n: usize) -> Vec<T> {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let seen = snapshot(collected);
        if seen.len() >= n {
            return seen;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "{} of {n} items arrived",
            seen.len()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
