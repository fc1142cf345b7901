//! What feeds the cluster task (docs/cluster.md): the liveliness
//! subscribers of members and vehicles, the handover subscriber, and the
//! state queryable; and the shared view of who owns what.

use std::collections::BTreeSet;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use fleetdiag_proto::{codec, keys, v1};
use tokio::sync::mpsc;
use zenoh::sample::SampleKind;

use super::cluster::Input;
use crate::config::ClusterSettings;
use crate::observe::Chain;
use crate::ownership;
use crate::store::EventStore;

/// Which vehicles this instance owns, read by the history and state
/// queryables: without a group, all of them.
#[derive(Debug)]
pub(super) struct Membership {
    me: String,
    enabled: bool,
    /// Live members, this one included.
    pub(super) members: RwLock<Vec<String>>,
    /// The last assignment of the known vehicles.
    pub(super) assignment: RwLock<ownership::Assignment>,
    /// Vehicles taken (subscribed), in a group.
    pub(super) taken: RwLock<BTreeSet<String>>,
}

impl Membership {
    pub(super) fn new(me: &str, enabled: bool) -> Self {
        Self {
            me: me.to_string(),
            enabled,
            members: RwLock::new(vec![me.to_string()]),
            assignment: RwLock::default(),
            taken: RwLock::new(BTreeSet::new()),
        }
    }

    /// Whether this instance answers for `vehicle`: it is its owner (for
    /// a vehicle the group does not know now, its highest-ranked member).
    pub(super) fn owns(&self, vehicle: &str) -> bool {
        if !self.enabled {
            return true;
        }
        let members = self.members.read().unwrap_or_else(|e| e.into_inner());
        let assignment = self.assignment.read().unwrap_or_else(|e| e.into_inner());
        assignment.owner(&members, vehicle) == Some(self.me.as_str())
    }

    /// Whether this instance has taken `vehicle` (its replica is current).
    pub(super) fn has_taken(&self, vehicle: &str) -> bool {
        self.taken
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .contains(vehicle)
    }
}

/// Declares the liveliness subscribers and the handover queryable that
/// feed the cluster task. A handover comes as a query carrying it, and is
/// acknowledged with a reply naming this member (`me`).
pub(super) async fn declare_inputs(
    session: &zenoh::Session,
    settings: &ClusterSettings,
    me: &str,
    inputs: &mpsc::UnboundedSender<Input>,
) -> zenoh::Result<Vec<Box<dyn std::any::Any + Send>>> {
    let mut held: Vec<Box<dyn std::any::Any + Send>> = Vec::new();
    let tx = inputs.clone();
    let vehicles = session
        .liveliness()
        .declare_subscriber(keys::ALL_ONLINE)
        .history(true)
        .callback(move |s| {
            if let Ok(vehicle) = keys::vehicle_of_online_key(s.key_expr().as_str()) {
                let _ = tx.send(Input::Vehicle {
                    vehicle: vehicle.to_string(),
                    online: s.kind() == SampleKind::Put,
                });
            }
        })
        .await?;
    held.push(Box::new(vehicles));
    if !settings.enabled() {
        return Ok(held);
    }
    let group = settings.group.clone();
    let tx = inputs.clone();
    let members = session
        .liveliness()
        .declare_subscriber(keys::members_of(&group)?)
        .history(true)
        .callback(move |s| {
            if let Ok(instance) = keys::instance_of_member_key(&group, s.key_expr().as_str()) {
                let _ = tx.send(Input::Member {
                    instance: instance.to_string(),
                    alive: s.kind() == SampleKind::Put,
                });
            }
        })
        .await?;
    held.push(Box::new(members));
    let (tx, me) = (inputs.clone(), me.to_string());
    let handovers = session
        .declare_queryable(keys::handovers_of(&settings.group)?)
        .callback(move |query| {
            use zenoh::Wait;
            let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
            match codec::decode_handover(&bytes) {
                Ok(h) => {
                    let _ = tx.send(Input::Handover(Box::new(h)));
                    // The acknowledgement names this member: the sender
                    // waits for the new owner's.
                    let _ = query.reply(query.key_expr().clone(), me.as_bytes()).wait();
                }
                Err(e) => {
                    tracing::warn!(error = %e, "undecodable handover dropped");
                    let _ = query.reply_err(e.to_string()).wait();
                }
            }
        })
        .await?;
    held.push(Box::new(handovers));
    Ok(held)
}

/// The queryable of `diag/cluster/{group}/state/*`: what this instance
/// stores for a vehicle it has taken, for the vehicle's runner-up.
pub(super) async fn declare_state(
    session: &zenoh::Session,
    group: &str,
    store: Arc<EventStore>,
    membership: Arc<Membership>,
    me: String,
) -> zenoh::Result<zenoh::query::Queryable<()>> {
    let runtime = tokio::runtime::Handle::current();
    session
        .declare_queryable(keys::states_of(group)?)
        .callback(move |query| {
            let Ok(vehicle) = keys::vehicle_of_cluster_key(query.key_expr().as_str()) else {
                return;
            };
            if !membership.has_taken(vehicle) {
                return;
            }
            let vehicle = vehicle.to_string();
            let store = store.clone();
            let me = me.clone();
            runtime.spawn_blocking(move || {
                use zenoh::Wait;
                match store.vehicle_state(&vehicle) {
                    Ok(state) => {
                        let state = v1::Handover {
                            from_instance: me,
                            ..state
                        };
                        let _ = query
                            .reply(query.key_expr().clone(), codec::encode(&state))
                            .wait();
                    }
                    Err(e) => {
                        let _ = query.reply_err(Chain(&e).to_string()).wait();
                    }
                }
            });
        })
        .await
}

/// Sends `handover` to the members' handover queryables, again until
/// `recipient` acknowledges it or `timeout` has passed; whether it did.
/// Right after a member joined (or a partition healed) the routes to it
/// may not be complete, and a handover sent once could reach nobody: the
/// old owner's store is authoritative, so its delivery is confirmed.
pub(super) async fn deliver_handover(
    session: &zenoh::Session,
    key: &str,
    handover: zenoh::bytes::ZBytes,
    recipient: &str,
    timeout: Duration,
) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        let attempt = deadline
            .saturating_duration_since(Instant::now())
            .clamp(Duration::from_millis(100), Duration::from_millis(250));
        let replies = session
            .get(key)
            .payload(handover.clone())
            .target(zenoh::query::QueryTarget::All)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .allowed_destination(zenoh::sample::Locality::Remote)
            .timeout(attempt)
            .await;
        if let Ok(replies) = replies {
            while let Ok(reply) = replies.recv_async().await {
                if reply
                    .result()
                    .is_ok_and(|ack| *ack.payload().to_bytes() == *recipient.as_bytes())
                {
                    return true;
                }
            }
        }
        if Instant::now() >= deadline {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{Link, loopback_endpoint};

    async fn open(mode: &str, listen: Option<&str>, connect: Option<&str>) -> zenoh::Session {
        let config = Link::loopback(mode, listen, connect)
            .zenoh_config()
            .expect("config");
        zenoh::open(config).await.expect("session")
    }

    fn settings() -> ClusterSettings {
        ClusterSettings {
            group: "g-delivery".into(),
            ..ClusterSettings::default()
        }
    }

    /// Polls `check` every 10 ms for up to 10 s.
    async fn eventually(mut check: impl FnMut() -> bool) -> bool {
        for _ in 0..1000 {
            if check() {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        false
    }

    /// The partition-heal race: the old owner hands over before the new
    /// owner's handover queryable is reachable. The delivery must wait for
    /// the new owner's acknowledgement; another member's does not count.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_handover_reaches_a_new_owner_that_appears_after_it_was_sent() {
        let endpoint = loopback_endpoint().expect("port");
        let _router = open("router", Some(&endpoint), None).await;
        let old_owner = open("client", None, Some(&endpoint)).await;
        let bystander = open("client", None, Some(&endpoint)).await;
        let new_owner = open("client", None, Some(&endpoint)).await;
        let (by_tx, mut by_rx) = mpsc::unbounded_channel();
        let _bystanding = declare_inputs(&bystander, &settings(), "svc-c", &by_tx)
            .await
            .expect("bystander's inputs");

        let key = keys::handover_key("g-delivery", "auv-9").expect("key");
        let handover = v1::Handover {
            from_instance: "svc-a".into(),
            vehicle_id: "auv-9".into(),
            ..Default::default()
        };
        let payload = zenoh::bytes::ZBytes::from(codec::encode(&handover));
        let delivery = tokio::spawn(async move {
            let ok =
                deliver_handover(&old_owner, &key, payload, "svc-b", Duration::from_secs(5)).await;
            (ok, old_owner)
        });

        // The bystander heard it and acknowledged: the delivery goes on.
        let mut heard = None;
        assert!(
            eventually(|| {
                heard = heard.take().or_else(|| by_rx.try_recv().ok());
                heard.is_some()
            })
            .await,
            "the bystander never heard the handover"
        );
        assert!(matches!(heard, Some(Input::Handover(h)) if h.vehicle_id == "auv-9"));
        assert!(
            !delivery.is_finished(),
            "the delivery ended on another member's acknowledgement"
        );

        // The new owner appears: it gets the handover and ends the delivery.
        let (tx, mut rx) = mpsc::unbounded_channel();
        let _inputs = declare_inputs(&new_owner, &settings(), "svc-b", &tx)
            .await
            .expect("new owner's inputs");
        let (delivered, _old_owner) = delivery.await.expect("delivery task");
        assert!(
            delivered,
            "the handover was not acknowledged by its new owner"
        );
        let mut got = None;
        assert!(
            eventually(|| {
                got = got.take().or_else(|| rx.try_recv().ok());
                got.is_some()
            })
            .await
        );
        match got {
            Some(Input::Handover(h)) => {
                assert_eq!(
                    (h.vehicle_id.as_str(), h.from_instance.as_str()),
                    ("auv-9", "svc-a")
                );
            }
            other => panic!("the new owner heard {other:?}"),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_handover_nobody_acknowledges_is_given_up_at_its_timeout() {
        let endpoint = loopback_endpoint().expect("port");
        let _router = open("router", Some(&endpoint), None).await;
        let old_owner = open("client", None, Some(&endpoint)).await;
        let key = keys::handover_key("g-delivery", "auv-9").expect("key");
        let payload = zenoh::bytes::ZBytes::from(codec::encode(&v1::Handover::default()));
        let started = Instant::now();
        let delivered = deliver_handover(
            &old_owner,
            &key,
            payload,
            "svc-b",
            Duration::from_millis(600),
        )
        .await;
        let took = started.elapsed();
        assert!(!delivered);
        assert!(
            took >= Duration::from_millis(600) && took < Duration::from_secs(3),
            "gave up after {took:?}"
        );
    }
}
