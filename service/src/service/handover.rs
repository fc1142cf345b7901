//! A worker's side of sharing a fleet (docs/cluster.md): taking over a
//! vehicle's streams, letting them go, and its presence.

use fleetdiag_proto::v1;

use super::messages::Adopted;
use super::restore::Restored;
use super::worker::Worker;

/// Whether `stream` (`{vehicle}/thruster/{thruster}`) is one of `vehicle`'s.
fn of_vehicle(stream: &str, vehicle: &str) -> bool {
    stream
        .strip_prefix(vehicle)
        .is_some_and(|rest| rest.starts_with("/thruster/"))
}

impl Worker {
    /// Puts the status of every restored fault named, at once: a consumer
    /// learns what was active without waiting for a sample.
    pub(super) async fn publish_restored<'a>(&self, streams: impl Iterator<Item = &'a str>) {
        let statuses: Vec<v1::ThrusterStatus> = streams
            .filter_map(|s| self.restored.get(s))
            .map(|r| r.status(&self.instance))
            .collect();
        for status in &statuses {
            self.put_status(status).await;
        }
    }

    /// Streams of a vehicle this instance takes over: each bank created
    /// from now on continues its event numbering and baseline, and reports
    /// its active fault as restored until its own samples confirm or clear it.
    pub(super) async fn adopt(&mut self, streams: Vec<Adopted>) {
        let mut restored = Vec::new();
        for a in streams {
            match self.banks.get_mut(&a.stream) {
                Some(entry) => entry.event_sequence = entry.event_sequence.max(a.last_sequence),
                None => {
                    let known = self.known_sequences.entry(a.stream.clone()).or_default();
                    *known = (*known).max(a.last_sequence);
                }
            }
            if let Some(b) = a.baseline {
                self.baselines.insert(a.stream.clone(), b);
            }
            match a.active {
                Some(event) => {
                    self.restored.insert(
                        a.stream.clone(),
                        Restored {
                            event,
                            first_sample_ns: None,
                        },
                    );
                    restored.push(a.stream);
                }
                None => {
                    self.restored.remove(&a.stream);
                }
            }
        }
        self.publish_restored(restored.iter().map(|s| &**s)).await;
    }

    /// The vehicle moved to another member: its banks retire without a
    /// final status (the thruster lives on there), and nothing of it stays.
    pub(super) async fn release(&mut self, vehicle: &str) {
        let streams: Vec<Box<str>> = self
            .banks
            .keys()
            .chain(self.announced.keys())
            .filter(|s| of_vehicle(s, vehicle))
            .cloned()
            .collect();
        for stream in streams {
            self.retire(stream, false).await;
        }
        self.known_sequences.retain(|s, _| !of_vehicle(s, vehicle));
        self.restored.retain(|s, _| !of_vehicle(s, vehicle));
        self.baselines.retain(|s, _| !of_vehicle(s, vehicle));
        self.offline_vehicles.remove(vehicle);
        tracing::info!(vehicle, worker = self.index, "vehicle handed over");
    }

    /// A vehicle's presence token appeared or vanished: its thrusters'
    /// statuses say so, and each is put at once.
    pub(super) async fn presence(&mut self, vehicle: Box<str>, online: bool) {
        let mut changed = Vec::new();
        for (stream, entry) in self.banks.iter_mut() {
            if entry.id.vehicle == *vehicle && entry.vehicle_offline == online {
                entry.vehicle_offline = !online;
                changed.push(entry.status(false, &self.instance, self.restored.get(stream)));
            }
        }
        if online {
            self.offline_vehicles.remove(&vehicle);
        } else {
            self.offline_vehicles.insert(vehicle);
        }
        for status in &changed {
            self.put_status(status).await;
        }
    }
}
