//! Moving a vehicle between members (docs/cluster.md): taking it (from a
//! handover or the store), letting it go with a handover, and restarting
//! its banks when it comes back from the far side of a split.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use fleetdiag_proto::convert::is_active_state;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::{codec, v1};
use tokio::sync::oneshot;

use super::super::cluster_io::deliver_handover;
use super::super::messages::{Adopted, Control, Work};
use super::{Cluster, Input, declared};
use crate::journal::Journaled;
use crate::observe::Chain;

impl Cluster {
    /// This instance now owns `vehicle`. If another member holds it (a
    /// graceful move: it answers the vehicle's state key until its
    /// handover is out), it is taken from that member's handover; if none
    /// does (new vehicle, or its owner vanished), at once from what this
    /// instance stores (its replica). The probe's answer comes back as
    /// [`Input::Holder`].
    pub(super) async fn acquire(&mut self, vehicle: &str) {
        if self.handovers.contains_key(vehicle) || self.members.len() == 1 {
            self.take(vehicle).await;
            return;
        }
        let deadline = Instant::now() + Duration::from_secs_f64(self.settings.handover_timeout_s);
        self.waiting.insert(vehicle.to_string(), deadline);
        self.probe(vehicle);
    }

    /// Asks whether a member holds `vehicle`; answered by [`Input::Holder`].
    pub(super) fn probe(&self, vehicle: &str) {
        let Ok(key) = keys::state_key(self.group(), vehicle) else {
            return;
        };
        let (session, inputs, vehicle) = (
            self.session.clone(),
            self.inputs.clone(),
            vehicle.to_string(),
        );
        tokio::spawn(async move {
            let mut held = false;
            if let Ok(replies) = session.get(key).timeout(Duration::from_millis(500)).await {
                while let Ok(reply) = replies.recv_async().await {
                    held |= reply.result().is_ok();
                }
            }
            let _ = inputs.send(Input::Holder { vehicle, held });
        });
    }

    /// What the store holds for `vehicle`, read off the runtime's threads.
    pub(super) async fn stored_state(&self, vehicle: &str) -> Result<v1::Handover, String> {
        let (store, v) = (self.store.clone(), vehicle.to_string());
        match tokio::task::spawn_blocking(move || store.vehicle_state(&v)).await {
            Ok(Ok(state)) => Ok(state),
            Ok(Err(e)) => Err(Chain(&e).to_string()),
            Err(e) => Err(e.to_string()),
        }
    }

    /// Once the journal has stored what is queued, tells the workers what
    /// the store holds for `vehicle`'s streams ([`Control::Adopt`]).
    pub(super) async fn adopt_stored(&self, vehicle: &str) {
        self.flush().await;
        let state = self.stored_state(vehicle).await.unwrap_or_else(|why| {
            tracing::error!(
                vehicle,
                error = why,
                "stored state of the vehicle not read; taking it without"
            );
            v1::Handover::default()
        });
        let mut per_worker: Vec<Vec<Adopted>> =
            (0..self.control.len()).map(|_| Vec::new()).collect();
        for adopted in adopted_streams(state) {
            per_worker[self.router.worker_of(&adopted.stream)].push(adopted);
        }
        for (tx, streams) in self.control.iter().zip(per_worker) {
            if !streams.is_empty() {
                let _ = tx.send(Control::Adopt(streams)).await;
            }
        }
    }

    /// Takes `vehicle`: the workers learn what the store holds for it,
    /// then its measurement and model keys are subscribed.
    pub(super) async fn take(&mut self, vehicle: &str) {
        if self.owned.contains_key(vehicle) {
            return;
        }
        if let Some((h, _)) = self.handovers.remove(vehicle) {
            self.journaled(Journaled::Replace {
                state: h,
                keep_newer: false,
            })
            .await;
        }
        self.adopt_stored(vehicle).await;
        let mut subscribers = Vec::new();
        for key in keys::vehicle_subscriptions(vehicle).into_iter().flatten() {
            let sub = self.router.subscribe(&self.session, key.clone()).await;
            subscribers.extend(declared("measurement subscriber", &key, sub));
        }
        self.owned.insert(vehicle.to_string(), subscribers);
        self.dark.remove(vehicle);
        self.membership
            .taken
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(vehicle.to_string());
        tracing::info!(vehicle, "vehicle taken");
    }

    /// Lets `vehicle` go: unsubscribes, lets the workers step what is
    /// queued and retire its banks, commits its events, and (given the new
    /// owner `to`) hands over what the store holds for it.
    pub(super) async fn release(&mut self, vehicle: &str, to: Option<&str>) {
        let Some(subscribers) = self.owned.remove(vehicle) else {
            return;
        };
        self.dark.remove(vehicle);
        for s in subscribers {
            let _ = s.undeclare().await;
        }
        let mut waits = Vec::new();
        for tx in self.router.work.iter() {
            let (done, rx) = oneshot::channel();
            let release = Work::Release {
                vehicle: vehicle.into(),
                done,
            };
            if tx.send(release).await.is_ok() {
                waits.push(rx);
            }
        }
        for rx in waits {
            let _ = rx.await;
        }
        self.flush().await;
        // Still `taken` (answering its state key) until the handover is
        // delivered: a new owner's probe then waits for it.
        match to {
            Some(to) => self.hand_over(vehicle, to).await,
            None => self.untake(vehicle),
        }
    }

    /// Restarts `vehicle`'s banks on what the store holds (its active
    /// faults restored): an owned vehicle back from dark across a split
    /// ([`Self::split_while_dark`]), or one merged with another member's
    /// log while dark. Its banks went on without the
    /// data and events another member may have had; new ones stay silent
    /// through their noise warm-up, by when that member's handover is in.
    pub(super) async fn restart(&mut self, vehicle: &str) {
        tracing::info!(vehicle, "its banks restart on the stored state");
        self.release(vehicle, None).await;
        self.take(vehicle).await;
    }

    /// Whether `vehicle`, owned and dark, may have been diagnosed by a
    /// member on the other side of a split: a member vanished while it was
    /// dark, or within two leases before (the cut takes both tokens, in
    /// either order). A gateway that merely reconnected keeps its banks.
    pub(super) fn split_while_dark(&mut self, vehicle: &str) -> bool {
        let Some(dark) = self.dark.remove(vehicle) else {
            return false;
        };
        let margin = Duration::from_secs_f64(2.0 * self.settings.lease_s);
        across_a_split(dark, self.departures, margin)
    }

    pub(super) fn untake(&self, vehicle: &str) {
        self.membership
            .taken
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .remove(vehicle);
    }

    /// Sends what the store holds for `vehicle` to its new owner `to`, in
    /// a task of its own ([`deliver_handover`]); [`Input::HandedOver`]
    /// reports its end.
    pub(super) async fn hand_over(&mut self, vehicle: &str, to: &str) {
        let state = match self.stored_state(vehicle).await {
            Ok(state) => state,
            Err(why) => {
                tracing::error!(vehicle, error = why, "no handover: the store was not read");
                self.untake(vehicle);
                return;
            }
        };
        let Ok(key) = keys::handover_key(self.group(), vehicle) else {
            self.untake(vehicle);
            return;
        };
        let handover = v1::Handover {
            from_instance: self.me.clone(),
            ..state
        };
        let payload = zenoh::bytes::ZBytes::from(codec::encode(&handover));
        let (session, inputs) = (self.session.clone(), self.inputs.clone());
        let (vehicle, to) = (vehicle.to_string(), to.to_string());
        let timeout = Duration::from_secs_f64(self.settings.handover_timeout_s);
        self.deliveries.spawn(async move {
            if deliver_handover(&session, &key, payload, &to, timeout).await {
                tracing::info!(vehicle, to, "vehicle handed over");
            } else {
                tracing::warn!(vehicle, to, "handover not acknowledged in time");
            }
            let _ = inputs.send(Input::HandedOver { vehicle });
        });
    }

    /// Waits until the journal has stored everything queued before now.
    pub(super) async fn flush(&self) {
        let (done, rx) = oneshot::channel();
        if self.journal.send(Journaled::Flush(done)).await.is_ok() {
            let _ = rx.await;
        }
    }
}

/// Whether a vehicle dark since `dark.0`, when `dark.1` members had
/// vanished, went dark in a split: a member vanished since (`departures`:
/// how many so far, the last when), or at most `margin` before.
fn across_a_split(
    dark: (Instant, u64),
    departures: (u64, Option<Instant>),
    margin: Duration,
) -> bool {
    let (since, departures_then) = dark;
    departures.0 > departures_then || departures.1.is_some_and(|at| at + margin >= since)
}

/// What a new owner's workers carry over, per stream, from a vehicle's
/// stored state: the last sequence, the active fault, the baseline.
fn adopted_streams(state: v1::Handover) -> Vec<Adopted> {
    fn slot(streams: &mut BTreeMap<String, Adopted>, stream: String) -> &mut Adopted {
        streams.entry(stream.clone()).or_insert_with(|| Adopted {
            stream: stream.into(),
            last_sequence: 0,
            active: None,
            baseline: None,
        })
    }
    let mut streams: BTreeMap<String, Adopted> = BTreeMap::new();
    for (stream, last) in state.last_sequences {
        if ThrusterId::from_stream(&stream).is_ok() {
            let a = slot(&mut streams, stream);
            a.last_sequence = a.last_sequence.max(last);
        }
    }
    // Each thruster's events come oldest first: the last one decides.
    for e in state.events {
        let a = slot(&mut streams, keys::stream_of(&e.vehicle_id, &e.thruster_id));
        a.last_sequence = a.last_sequence.max(e.event_sequence);
        a.active = is_active_state(e.to_state).then_some(e);
    }
    for b in state.baselines {
        let stream = keys::stream_of(&b.vehicle_id, &b.thruster_id);
        slot(&mut streams, stream).baseline = Some(b);
    }
    streams.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vehicle_is_dark_across_a_split_only_with_a_member_gone_about_then() {
        let t0 = Instant::now();
        let lease2 = Duration::from_secs(6);
        let at = |s: u64| t0 + Duration::from_secs(s);
        // A gateway reconnect: nobody left, or long before.
        assert!(!across_a_split((at(100), 0), (0, None), lease2));
        assert!(!across_a_split((at(100), 1), (1, Some(at(10))), lease2));
        // A member vanished while it was dark.
        assert!(across_a_split((at(100), 1), (2, Some(at(105))), lease2));
        // The member's token went first, just before the vehicle's.
        assert!(across_a_split((at(100), 1), (1, Some(at(96))), lease2));
        assert!(!across_a_split((at(100), 1), (1, Some(at(93))), lease2));
    }
}
