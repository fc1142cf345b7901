//! Sharing a fleet between the members of a group (docs/cluster.md), and
//! vehicle presence.
//!
//! ```text
//! liveliness diag/cluster/{group}/members/*  ─┐
//! liveliness fleet/*/online                  ─┼─▶ cluster task: rank each vehicle's members (ownership.rs)
//! query diag/cluster/{group}/handover/*      ─┘     owner:     subscribe fleet/{v}/thruster/*/{measurements,model}
//!                                                   runner-up: subscribe diag/{v}/thruster/*/{events,baseline} → replica
//! ```
//!
//! A vehicle moves gracefully (a member joins, or stops) by a handover: the
//! old owner unsubscribes, lets its workers step what is queued, commits
//! its events, and sends everything it stores for the vehicle on the
//! handover key until the new owner acknowledges it; the new owner
//! subscribes only then, continuing from it.
//! A member that vanishes without a handover (killed) is replaced by the
//! runner-up from its replica. Without a group only presence is tracked.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;
use std::time::{Duration, Instant};

use fleetdiag_proto::keys;
use fleetdiag_proto::{codec, v1};
use tokio::sync::{mpsc, oneshot};

mod moves;

pub(super) use super::cluster_io::{Membership, declare_inputs, declare_state};
use super::ingest::Router;
use super::messages::Control;
use crate::config::ClusterSettings;
use crate::journal::{JournalSender, Journaled};
use crate::ownership;
use crate::store::EventStore;

/// What the cluster task hears.
#[derive(Debug)]
pub(super) enum Input {
    Member {
        instance: String,
        alive: bool,
    },
    Vehicle {
        vehicle: String,
        online: bool,
    },
    Handover(Box<v1::Handover>),
    /// The owner's answer to this instance's replica query.
    State(Box<v1::Handover>),
    /// Whether another member holds (diagnoses) a vehicle this instance
    /// now owns: the answer to its probe of the vehicle's state key.
    Holder {
        vehicle: String,
        held: bool,
    },
    Replica(Journaled),
    /// A handover's delivery ended (acknowledged or given up): the
    /// vehicle's state key stops answering unless it was taken again.
    HandedOver {
        vehicle: String,
    },
    /// Hand every vehicle over, then report.
    Stop(oneshot::Sender<()>),
}

/// What an input changed of what the ranking is computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Change {
    None,
    Vehicles,
    Members,
}

/// A vehicle as seen through its presence token.
#[derive(Debug, Clone, Copy)]
struct Presence {
    online: bool,
    since: Instant,
}

/// A vehicle this instance keeps the replica of.
struct Replica {
    owner: String,
    synced: bool,
    /// When the owner was last asked (its answer takes up to the query's
    /// 500 ms timeout: no second question while one is out).
    asked: Option<Instant>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// The cluster task's state.
pub(super) struct Cluster {
    pub(super) session: zenoh::Session,
    pub(super) settings: ClusterSettings,
    pub(super) me: String,
    pub(super) membership: Arc<Membership>,
    pub(super) router: Router,
    pub(super) control: Arc<Vec<mpsc::Sender<Control>>>,
    pub(super) journal: JournalSender,
    pub(super) store: Arc<EventStore>,
    pub(super) inputs: mpsc::UnboundedSender<Input>,
    pub(super) idle_timeout: Duration,
    members: BTreeSet<String>,
    vehicles: BTreeMap<String, Presence>,
    owned: HashMap<String, Vec<zenoh::pubsub::Subscriber<()>>>,
    /// Vehicles this instance owns and does not diagnose yet: it waits
    /// for the handover of the member that holds them, until the instant
    /// given.
    waiting: HashMap<String, Instant>,
    replicas: HashMap<String, Replica>,
    /// Handovers heard and not yet used, with when.
    handovers: HashMap<String, (Box<v1::Handover>, Instant)>,
    /// The first ranking is done (vehicles seen after it are new).
    settled: bool,
    /// Handovers on their way to their new owners.
    deliveries: tokio::task::JoinSet<()>,
    /// Owned vehicles whose presence token vanished since they were
    /// taken, with when and the member departures heard until then.
    dark: HashMap<String, (Instant, u64)>,
    /// Members that vanished so far, and when the last one did.
    departures: (u64, Option<Instant>),
}

/// A subscriber's failure to declare costs its vehicle, logged.
fn declared<T>(what: &str, key: &str, r: zenoh::Result<T>) -> Option<T> {
    r.map_err(|e| tracing::error!(key, error = %e, "{what} not declared"))
        .ok()
}

impl Cluster {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        session: zenoh::Session,
        settings: ClusterSettings,
        me: String,
        membership: Arc<Membership>,
        router: Router,
        control: Arc<Vec<mpsc::Sender<Control>>>,
        journal: JournalSender,
        store: Arc<EventStore>,
        inputs: mpsc::UnboundedSender<Input>,
        idle_timeout: Duration,
    ) -> Self {
        Self {
            members: BTreeSet::from([me.clone()]),
            session,
            settings,
            me,
            membership,
            router,
            control,
            journal,
            store,
            inputs,
            idle_timeout,
            vehicles: BTreeMap::new(),
            owned: HashMap::new(),
            waiting: HashMap::new(),
            replicas: HashMap::new(),
            handovers: HashMap::new(),
            settled: false,
            deliveries: tokio::task::JoinSet::new(),
            dark: HashMap::new(),
            departures: (0, None),
        }
    }

    fn group(&self) -> &str {
        &self.settings.group
    }

    /// Runs until [`Input::Stop`]; `first_ranking` is when the liveliness
    /// histories have had time to arrive. A member joining or leaving is
    /// ranked at once (takeover latency); new vehicles at the next tick, so
    /// that a fleet appearing token by token is ranked a few times, not
    /// once per vehicle. Queued inputs are applied together before a rank.
    pub(super) async fn run(mut self, mut inputs: mpsc::UnboundedReceiver<Input>) {
        let mut tick = tokio::time::interval(Duration::from_millis(200));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let first_ranking = tokio::time::sleep(Duration::from_millis(300));
        tokio::pin!(first_ranking);
        let mut vehicles_changed = false;
        loop {
            tokio::select! {
                _ = &mut first_ranking, if !self.settled => {
                    self.rank().await;
                    self.settled = true;
                }
                input = inputs.recv() => {
                    let mut next = input;
                    let mut members_changed = false;
                    loop {
                        match next {
                            None => return,
                            Some(Input::Stop(done)) => {
                                self.stop().await;
                                let _ = done.send(());
                                return;
                            }
                            Some(input) => match self.hear(input).await {
                                Change::Members => members_changed = true,
                                Change::Vehicles => vehicles_changed = true,
                                Change::None => {}
                            },
                        }
                        match inputs.try_recv() {
                            Ok(more) => next = Some(more),
                            Err(_) => break,
                        }
                    }
                    if members_changed && self.settled {
                        self.rank().await;
                        vehicles_changed = false;
                    }
                }
                _ = tick.tick() => {
                    if std::mem::take(&mut vehicles_changed) && self.settled {
                        self.rank().await;
                    }
                    self.tick().await;
                }
            }
        }
    }

    /// Applies an input; what it changed of the ranking's inputs.
    async fn hear(&mut self, input: Input) -> Change {
        match input {
            Input::Member { instance, alive } => self.hear_member(instance, alive),
            Input::Vehicle { vehicle, online } => self.hear_vehicle(vehicle, online).await,
            Input::Handover(h) => {
                self.hear_handover(h).await;
                Change::None
            }
            Input::State(state) => {
                let vehicle = state.vehicle_id.clone();
                if let Some(r) = self.replicas.get_mut(&vehicle)
                    && !r.synced
                {
                    r.synced = true;
                    self.journaled(Journaled::Replace {
                        state,
                        keep_newer: true,
                    })
                    .await;
                }
                Change::None
            }
            Input::Replica(item) => {
                self.journaled(item).await;
                Change::None
            }
            Input::HandedOver { vehicle } => {
                if !self.owned.contains_key(&vehicle) {
                    self.untake(&vehicle);
                }
                Change::None
            }
            Input::Holder { vehicle, held } => {
                if held {
                    tracing::info!(vehicle, "held by another member: waiting for its handover");
                } else if self.waiting.remove(&vehicle).is_some() {
                    self.take(&vehicle).await;
                }
                Change::None
            }
            Input::Stop(_) => Change::None,
        }
    }

    /// A member's liveliness token appeared or vanished.
    fn hear_member(&mut self, instance: String, alive: bool) -> Change {
        let changed = if alive {
            self.members.insert(instance)
        } else {
            instance != self.me && self.members.remove(&instance)
        };
        if !changed {
            return Change::None;
        }
        if !alive {
            self.departures = (self.departures.0 + 1, Some(Instant::now()));
            // A holder waited for may be the one that vanished.
            for v in self.waiting.keys() {
                self.probe(v);
            }
        }
        *self
            .membership
            .members
            .write()
            .unwrap_or_else(|e| e.into_inner()) = self.members.iter().cloned().collect();
        tracing::info!(members = ?self.members, "group membership changed");
        Change::Members
    }

    /// A vehicle's presence token appeared or vanished.
    async fn hear_vehicle(&mut self, vehicle: String, online: bool) -> Change {
        let was = self.vehicles.insert(
            vehicle.clone(),
            Presence {
                online,
                since: Instant::now(),
            },
        );
        if was.map(|p| p.online) != Some(online) {
            self.broadcast_presence(&vehicle, online).await;
        }
        if !online && self.owned.contains_key(&vehicle) {
            let departures = self.departures.0;
            self.dark
                .insert(vehicle.clone(), (Instant::now(), departures));
        } else if online && self.split_while_dark(&vehicle) {
            self.restart(&vehicle).await;
        }
        if was.is_none() {
            Change::Vehicles
        } else {
            Change::None
        }
    }

    /// Another member handed a vehicle over (or both held it).
    async fn hear_handover(&mut self, h: Box<v1::Handover>) {
        if h.from_instance == self.me {
            return;
        }
        let vehicle = h.vehicle_id.clone();
        tracing::info!(vehicle, from = h.from_instance, "handover heard");
        if self.owned.contains_key(&vehicle) {
            // Both held it (a partition healed): merged, so that
            // the numbering continues after both.
            self.journaled(Journaled::Replace {
                state: h,
                keep_newer: true,
            })
            .await;
            if self.dark.contains_key(&vehicle) {
                self.restart(&vehicle).await;
            } else {
                self.adopt_stored(&vehicle).await;
            }
            return;
        }
        self.handovers.insert(vehicle.clone(), (h, Instant::now()));
        if self.waiting.remove(&vehicle).is_some() {
            self.take(&vehicle).await;
        }
    }

    async fn journaled(&self, item: Journaled) {
        if self.journal.send(item).await.is_err() {
            tracing::error!("journal closed; replica not stored");
        }
    }

    async fn broadcast_presence(&self, vehicle: &str, online: bool) {
        if !online {
            tracing::info!(vehicle, "vehicle offline: its presence token vanished");
        }
        for tx in self.control.iter() {
            let _ = tx
                .send(Control::Presence {
                    vehicle: vehicle.into(),
                    online,
                })
                .await;
        }
    }

    /// Ranks every known vehicle over the live members and acts on what
    /// changed for this instance.
    async fn rank(&mut self) {
        if !self.settings.enabled() {
            return;
        }
        let vehicles: Vec<&str> = self
            .vehicles
            .keys()
            .filter(|v| self.settings.admits(v))
            .map(String::as_str)
            .collect();
        let members: Vec<&str> = self.members.iter().map(String::as_str).collect();
        let assignment = ownership::assign(&members, &vehicles);
        for (v, (owner, runner_up)) in &assignment.roles {
            let mine = *owner == self.me;
            let held = self.owned.contains_key(v) || self.waiting.contains_key(v);
            if mine && !held {
                self.acquire(v).await;
            } else if !mine && held {
                self.waiting.remove(v);
                self.release(v, Some(owner)).await;
            }
            if runner_up.as_deref() == Some(self.me.as_str()) {
                self.replicate(v, owner);
            } else {
                self.replicas.remove(v);
            }
        }
        *self
            .membership
            .assignment
            .write()
            .unwrap_or_else(|e| e.into_inner()) = assignment;
    }

    /// This instance is `vehicle`'s runner-up: it follows the owner's
    /// events and baselines, and asks the owner for what it stored before.
    fn replicate(&mut self, vehicle: &str, owner: &str) {
        use zenoh::Wait;
        if let Some(r) = self.replicas.get_mut(vehicle) {
            if r.owner != owner {
                r.owner = owner.to_string();
                r.synced = false;
                r.asked = None;
            }
            return;
        }
        let mut subscribers = Vec::new();
        for key in keys::vehicle_replication(vehicle).into_iter().flatten() {
            let inputs = self.inputs.clone();
            let sub = self
                .session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    let item = match keys::parse_diag_key(s.key_expr().as_str()) {
                        Ok((_, keys::DiagChannel::Events)) => codec::decode_event(&bytes)
                            .ok()
                            .map(|e| Journaled::Replica(vec![e])),
                        Ok((_, keys::DiagChannel::Baseline)) => codec::decode_baseline(&bytes)
                            .ok()
                            .filter(|b| b.state == v1::BaselineState::Commissioned as i32)
                            .map(|b| Journaled::ReplicaBaseline(Box::new(b))),
                        _ => None,
                    };
                    if let Some(item) = item {
                        let _ = inputs.send(Input::Replica(item));
                    }
                })
                .wait();
            subscribers.extend(declared("replica subscriber", &key, sub));
        }
        self.replicas.insert(
            vehicle.to_string(),
            Replica {
                owner: owner.to_string(),
                synced: false,
                asked: None,
                _subscribers: subscribers,
            },
        );
    }

    /// Every 200 ms: handovers waited for too long are given up (the
    /// replica is used), replicas not yet synced ask the owner again, and
    /// vehicles offline for the idle timeout are forgotten.
    async fn tick(&mut self) {
        let now = Instant::now();
        let late: Vec<String> = self
            .waiting
            .iter()
            .filter(|(_, deadline)| **deadline <= now)
            .map(|(v, _)| v.clone())
            .collect();
        for v in late {
            tracing::warn!(
                vehicle = v,
                "no handover in time: taking the vehicle from the replica"
            );
            self.waiting.remove(&v);
            self.take(&v).await;
        }
        let keep = Duration::from_secs(10);
        self.handovers.retain(|_, (_, at)| at.elapsed() < keep);
        while self.deliveries.try_join_next().is_some() {}
        let ask_again = Duration::from_secs(1);
        let unsynced: Vec<String> = self
            .replicas
            .iter_mut()
            .filter(|(_, r)| !r.synced && r.asked.is_none_or(|at| at.elapsed() >= ask_again))
            .map(|(v, r)| {
                r.asked = Some(now);
                v.clone()
            })
            .collect();
        for vehicle in unsynced {
            self.ask_state(&vehicle);
        }
        let forgotten: Vec<String> = self
            .vehicles
            .iter()
            .filter(|(_, p)| !p.online && p.since.elapsed() >= self.idle_timeout)
            .map(|(v, _)| v.clone())
            .collect();
        let reassign = !forgotten.is_empty();
        for v in forgotten {
            self.vehicles.remove(&v);
            self.replicas.remove(&v);
            self.waiting.remove(&v);
            self.dark.remove(&v);
            if self.owned.remove(&v).is_some() {
                self.untake(&v);
            }
        }
        if reassign && self.settled {
            self.rank().await;
        }
    }

    /// Queries the owner's state of `vehicle`; the answer comes back as
    /// [`Input::State`].
    fn ask_state(&self, vehicle: &str) {
        let Ok(key) = keys::state_key(self.group(), vehicle) else {
            return;
        };
        let session = self.session.clone();
        let inputs = self.inputs.clone();
        tokio::spawn(async move {
            let Ok(replies) = session.get(key).timeout(Duration::from_millis(500)).await else {
                return;
            };
            while let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result()
                    && let Ok(state) = codec::decode_handover(&sample.payload().to_bytes())
                {
                    let _ = inputs.send(Input::State(Box::new(state)));
                }
            }
        });
    }

    /// At shutdown: every owned vehicle is handed over (to its runner-up,
    /// its owner once this member is gone) before the member token goes,
    /// so that the next owner continues from the handover.
    async fn stop(&mut self) {
        let owned: Vec<String> = self.owned.keys().cloned().collect();
        for v in owned {
            let runner_up = self
                .membership
                .assignment
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .roles
                .get(&v)
                .and_then(|(_, r)| r.clone());
            self.release(&v, runner_up.as_deref()).await;
        }
        while self.deliveries.join_next().await.is_some() {}
        self.replicas.clear();
    }
}
