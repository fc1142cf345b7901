//! What feeds the cluster task (docs/cluster.md): the liveliness
//! subscribers of members and vehicles, the handover subscriber, and the
//! state queryable; and the shared view of who owns what.

use std::collections::BTreeSet;
use std::sync::{Arc, RwLock};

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

/// Declares the liveliness subscribers and the handover subscriber that
/// feed the cluster task.
pub(super) async fn declare_inputs(
    session: &zenoh::Session,
    settings: &ClusterSettings,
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
    let tx = inputs.clone();
    let handovers = session
        .declare_subscriber(keys::handovers_of(&settings.group)?)
        .callback(
            move |s| match codec::decode_handover(&s.payload().to_bytes()) {
                Ok(h) => {
                    let _ = tx.send(Input::Handover(Box::new(h)));
                }
                Err(e) => tracing::warn!(error = %e, "undecodable handover dropped"),
            },
        )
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
