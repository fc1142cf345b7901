//! The status, commission and history queryables.

use std::sync::Arc;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use tokio::sync::{mpsc, oneshot};
use zenoh::key_expr::{OwnedKeyExpr, keyexpr};

use super::cluster::Membership;
use super::messages::Control;
use crate::store::{EventStore, HistoryRange};

/// Whether a query's key expression covers `key`.
pub(super) fn selects(selector: &OwnedKeyExpr, key: &str) -> bool {
    keyexpr::new(key).is_ok_and(|k| selector.intersects(k))
}

/// One reply of a queryable: its key and encoded message.
pub(super) type Reply = (String, Vec<u8>);

/// A queryable answered by every worker: each query's key expression goes
/// to all of them as `request`, and each answer is replied on the key (with
/// the payload) that `reply` gives it.
pub(super) async fn declare_fan_out<T: Send + 'static>(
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
///
/// In a group, each member answers only for the vehicles it owns, so that
/// a query gets each event once whichever members hold it.
pub(super) async fn declare_history(
    session: &zenoh::Session,
    store: Arc<EventStore>,
    membership: Arc<Membership>,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    let runtime = tokio::runtime::Handle::current();
    session
        .declare_queryable(keys::ALL_HISTORY)
        .callback(move |query| {
            let store = store.clone();
            let membership = membership.clone();
            // redb reads are blocking I/O: tokio's blocking pool, off the
            // Zenoh threads and the workers.
            runtime.spawn_blocking(move || answer_history(&store, &membership, &query));
        })
        .await
}

fn answer_history(store: &EventStore, membership: &Membership, query: &zenoh::query::Query) {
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
            if !membership.owns(&id.vehicle) {
                continue;
            }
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
        let why = crate::observe::Chain(&e).to_string();
        tracing::error!(error = %why, "history query failed");
        let _ = query.reply_err(why).wait();
    }
}
