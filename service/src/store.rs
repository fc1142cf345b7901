//! The event store: every fault event and the active fault of every thruster,
//! in redb (an embedded, crash-safe B-tree database with ACID transactions).
//!
//! Events are committed before they are published (see [`crate::journal`]),
//! so a published event is on disk even if the process is killed right after.
//! Without a path the same store lives in memory: history queries work for
//! the run, nothing survives it.
//!
//! ```text
//! events     ({vehicle}/thruster/{thruster}, event_sequence) → FaultEvent bytes
//! active     {vehicle}/thruster/{thruster} → the last event, while it is DETECTED, ISOLATED or UNISOLABLE
//! sequences  {vehicle}/thruster/{thruster} → the last event_sequence stored
//! baselines  {vehicle}/thruster/{thruster} → its commissioned Baseline
//! ```

use std::path::Path;

use fleetdiag_proto::convert::is_active_state;
use fleetdiag_proto::v1;
use fleetdiag_proto::{codec, keys};
use redb::{Database, ReadableTable, TableDefinition};

const EVENTS: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("events");
const ACTIVE: TableDefinition<&str, &[u8]> = TableDefinition::new("active");
const SEQUENCES: TableDefinition<&str, u64> = TableDefinition::new("sequences");
const BASELINES: TableDefinition<&str, &[u8]> = TableDefinition::new("baselines");

/// A store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The store file's directory could not be created.
    #[error("creating the event store's directory {path}")]
    CreateDir {
        /// The directory.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The store file could not be opened or created.
    #[error("opening the event store {path}")]
    Open {
        /// The file.
        path: std::path::PathBuf,
        /// redb's reason.
        source: Box<redb::DatabaseError>,
    },
    /// A transaction, table or commit failed.
    #[error("event store")]
    Database(#[source] Box<redb::Error>),
    /// A stored record does not decode.
    #[error("event store: a stored record does not decode")]
    Decode(#[from] codec::DecodeError),
}

fn failed(e: impl Into<redb::Error>) -> StoreError {
    StoreError::Database(Box::new(e.into()))
}

/// Which stored events a history query wants. All bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HistoryRange {
    /// Events with `detection_ns` ≥ this, ns since the epoch.
    pub from_ns: i64,
    /// Events with `detection_ns` ≤ this, ns since the epoch.
    pub to_ns: i64,
    /// Events with `event_sequence` > this (a consumer's cursor).
    pub after_sequence: u64,
    /// At most this many events per thruster (the oldest that match).
    pub limit: usize,
}

impl Default for HistoryRange {
    fn default() -> Self {
        Self {
            from_ns: i64::MIN,
            to_ns: i64::MAX,
            after_sequence: 0,
            limit: usize::MAX,
        }
    }
}

impl HistoryRange {
    /// From a Zenoh selector's parameters: `from_ns`, `to_ns`, `after_seq`,
    /// `limit` (all optional integers).
    pub fn from_parameters(get: impl Fn(&str) -> Option<String>) -> Result<Self, String> {
        fn int<T: std::str::FromStr>(
            get: &impl Fn(&str) -> Option<String>,
            name: &str,
            default: T,
        ) -> Result<T, String> {
            match get(name) {
                None => Ok(default),
                Some(v) => v
                    .parse()
                    .map_err(|_| format!("parameter {name}={v:?} is not an integer in range")),
            }
        }
        let d = Self::default();
        Ok(Self {
            from_ns: int(&get, "from_ns", d.from_ns)?,
            to_ns: int(&get, "to_ns", d.to_ns)?,
            after_sequence: int(&get, "after_seq", d.after_sequence)?,
            limit: int(&get, "limit", d.limit)?,
        })
    }
}

/// The event store of one service instance.
#[derive(Debug)]
pub struct EventStore {
    db: Database,
    retain_per_thruster: u64,
    durable: bool,
}

impl EventStore {
    /// Opens (or creates) the store at `path`, or an in-memory one. Keeps
    /// the newest `retain_per_thruster` events of each thruster.
    pub fn open(path: Option<&Path>, retain_per_thruster: u64) -> Result<Self, StoreError> {
        let db = match path {
            Some(p) => {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
                        path: dir.to_path_buf(),
                        source,
                    })?;
                }
                // redb's page cache defaults to 1 GiB; the log is small and
                // read rarely, so keep the service's memory bound tight.
                Database::builder()
                    .set_cache_size(16 << 20)
                    .create(p)
                    .map_err(|source| StoreError::Open {
                        path: p.to_path_buf(),
                        source: Box::new(source),
                    })?
            }
            None => Database::builder()
                .create_with_backend(redb::backends::InMemoryBackend::new())
                .map_err(failed)?,
        };
        // Create the tables, so that readers never meet a missing one.
        let tx = db.begin_write().map_err(failed)?;
        tx.open_table(EVENTS).map_err(failed)?;
        tx.open_table(ACTIVE).map_err(failed)?;
        tx.open_table(SEQUENCES).map_err(failed)?;
        tx.open_table(BASELINES).map_err(failed)?;
        tx.commit().map_err(failed)?;
        Ok(Self {
            db,
            retain_per_thruster: retain_per_thruster.max(1),
            durable: path.is_some(),
        })
    }

    /// Whether the store survives the process (a file, not memory).
    pub fn is_durable(&self) -> bool {
        self.durable
    }

    /// Appends events (any thrusters, each thruster's in sequence order) in
    /// one transaction, durable when this returns. Updates each thruster's
    /// active fault and drops its events beyond the retention.
    pub fn append(&self, events: &[v1::FaultEvent]) -> Result<(), StoreError> {
        if events.is_empty() {
            return Ok(());
        }
        let tx = self.db.begin_write().map_err(failed)?;
        {
            let mut log = tx.open_table(EVENTS).map_err(failed)?;
            let mut active = tx.open_table(ACTIVE).map_err(failed)?;
            let mut sequences = tx.open_table(SEQUENCES).map_err(failed)?;
            for e in events {
                record(&mut log, &mut active, &mut sequences, e)?;
                let stream = keys::stream_of(&e.vehicle_id, &e.thruster_id);
                if e.event_sequence > self.retain_per_thruster {
                    let oldest_kept = e.event_sequence - self.retain_per_thruster + 1;
                    log.retain_in(
                        (stream.as_str(), 0u64)..(stream.as_str(), oldest_kept),
                        |_, _| false,
                    )
                    .map_err(failed)?;
                }
            }
        }
        tx.commit().map_err(failed)
    }

    /// Stores a thruster's commissioned baseline (replacing the one before),
    /// durable when this returns.
    pub fn put_baseline(&self, baseline: &v1::Baseline) -> Result<(), StoreError> {
        let stream = keys::stream_of(&baseline.vehicle_id, &baseline.thruster_id);
        let tx = self.db.begin_write().map_err(failed)?;
        tx.open_table(BASELINES)
            .map_err(failed)?
            .insert(stream.as_str(), codec::encode(baseline).as_slice())
            .map_err(failed)?;
        tx.commit().map_err(failed)
    }

    /// Forgets a thruster's baseline (it is being re-commissioned).
    pub fn remove_baseline(&self, stream: &str) -> Result<(), StoreError> {
        let tx = self.db.begin_write().map_err(failed)?;
        tx.open_table(BASELINES)
            .map_err(failed)?
            .remove(stream)
            .map_err(failed)?;
        tx.commit().map_err(failed)
    }

    /// Every stored baseline, by stream.
    pub fn baselines(&self) -> Result<Vec<(String, v1::Baseline)>, StoreError> {
        let tx = self.db.begin_read().map_err(failed)?;
        let t = tx.open_table(BASELINES).map_err(failed)?;
        let mut out = Vec::new();
        for row in t.iter().map_err(failed)? {
            let (k, v) = row.map_err(failed)?;
            out.push((k.value().to_string(), codec::decode_baseline(v.value())?));
        }
        Ok(out)
    }

    /// The last event of every thruster whose fault is active.
    pub fn active(&self) -> Result<Vec<v1::FaultEvent>, StoreError> {
        let tx = self.db.begin_read().map_err(failed)?;
        let t = tx.open_table(ACTIVE).map_err(failed)?;
        let mut out = Vec::new();
        for row in t.iter().map_err(failed)? {
            let (_, v) = row.map_err(failed)?;
            out.push(codec::decode_event(v.value())?);
        }
        Ok(out)
    }

    /// The last stored event of every thruster (active or not), in stream order.
    pub fn last_events(&self) -> Result<Vec<v1::FaultEvent>, StoreError> {
        let tx = self.db.begin_read().map_err(failed)?;
        let sequences = tx.open_table(SEQUENCES).map_err(failed)?;
        let events = tx.open_table(EVENTS).map_err(failed)?;
        let mut out = Vec::new();
        for row in sequences.iter().map_err(failed)? {
            let (stream, last) = row.map_err(failed)?;
            if let Some(bytes) = events.get((stream.value(), last.value())).map_err(failed)? {
                out.push(codec::decode_event(bytes.value())?);
            }
        }
        Ok(out)
    }

    /// Every stream (`{vehicle}/thruster/{thruster}`) with stored events,
    /// with its last event sequence number, in stream order.
    pub fn last_sequences(&self) -> Result<Vec<(String, u64)>, StoreError> {
        let tx = self.db.begin_read().map_err(failed)?;
        let t = tx.open_table(SEQUENCES).map_err(failed)?;
        let mut out = Vec::new();
        for row in t.iter().map_err(failed)? {
            let (k, v) = row.map_err(failed)?;
            out.push((k.value().to_string(), v.value()));
        }
        Ok(out)
    }

    /// Everything stored for `vehicle`'s thrusters, as handed to its next
    /// owner or its runner-up (`Handover`; `from_instance` left empty).
    pub fn vehicle_state(&self, vehicle: &str) -> Result<v1::Handover, StoreError> {
        let (first, end) = vehicle_streams(vehicle);
        let tx = self.db.begin_read().map_err(failed)?;
        let mut state = v1::Handover {
            vehicle_id: vehicle.to_string(),
            ..Default::default()
        };
        let events = tx.open_table(EVENTS).map_err(failed)?;
        for row in events
            .range((first.as_str(), 0u64)..(end.as_str(), 0u64))
            .map_err(failed)?
        {
            let (_, v) = row.map_err(failed)?;
            state.events.push(codec::decode_event(v.value())?);
        }
        let baselines = tx.open_table(BASELINES).map_err(failed)?;
        for row in baselines
            .range(first.as_str()..end.as_str())
            .map_err(failed)?
        {
            let (_, v) = row.map_err(failed)?;
            state.baselines.push(codec::decode_baseline(v.value())?);
        }
        let sequences = tx.open_table(SEQUENCES).map_err(failed)?;
        for row in sequences
            .range(first.as_str()..end.as_str())
            .map_err(failed)?
        {
            let (k, v) = row.map_err(failed)?;
            state
                .last_sequences
                .insert(k.value().to_string(), v.value());
        }
        Ok(state)
    }

    /// Replaces everything stored for the handover's vehicle by its content,
    /// in one transaction: what the vehicle's owner stored is authoritative
    /// (an older local copy may hold events it never published). With
    /// `keep_newer`, local events numbered after the state's last of their
    /// thruster stay (a replica heard them live after the state was read).
    pub fn replace_vehicle(
        &self,
        state: &v1::Handover,
        keep_newer: bool,
    ) -> Result<(), StoreError> {
        let (first, end) = vehicle_streams(&state.vehicle_id);
        let ours = |vehicle: &str| vehicle == state.vehicle_id;
        let newer = if keep_newer {
            let local = self.vehicle_state(&state.vehicle_id)?;
            let last_of = |e: &v1::FaultEvent| {
                let stream = keys::stream_of(&e.vehicle_id, &e.thruster_id);
                state.last_sequences.get(&stream).copied().unwrap_or(0)
            };
            local
                .events
                .into_iter()
                .filter(|e| e.event_sequence > last_of(e))
                .collect()
        } else {
            Vec::new()
        };
        let tx = self.db.begin_write().map_err(failed)?;
        {
            let mut log = tx.open_table(EVENTS).map_err(failed)?;
            log.retain_in((first.as_str(), 0u64)..(end.as_str(), 0u64), |_, _| false)
                .map_err(failed)?;
            let mut active = tx.open_table(ACTIVE).map_err(failed)?;
            active
                .retain_in(first.as_str()..end.as_str(), |_, _| false)
                .map_err(failed)?;
            let mut sequences = tx.open_table(SEQUENCES).map_err(failed)?;
            sequences
                .retain_in(first.as_str()..end.as_str(), |_, _| false)
                .map_err(failed)?;
            let mut baselines = tx.open_table(BASELINES).map_err(failed)?;
            baselines
                .retain_in(first.as_str()..end.as_str(), |_, _| false)
                .map_err(failed)?;
            let events = state.events.iter().chain(&newer);
            for e in events.filter(|e| ours(&e.vehicle_id)) {
                record(&mut log, &mut active, &mut sequences, e)?;
            }
            for (stream, last) in &state.last_sequences {
                if !(stream.starts_with(first.as_str())) {
                    continue;
                }
                let stored = sequences
                    .get(stream.as_str())
                    .map_err(failed)?
                    .map_or(0, |g| g.value());
                sequences
                    .insert(stream.as_str(), stored.max(*last))
                    .map_err(failed)?;
            }
            for b in state.baselines.iter().filter(|b| ours(&b.vehicle_id)) {
                let stream = keys::stream_of(&b.vehicle_id, &b.thruster_id);
                baselines
                    .insert(stream.as_str(), codec::encode(b).as_slice())
                    .map_err(failed)?;
            }
        }
        tx.commit().map_err(failed)
    }

    /// A stream's stored events in `range`, oldest first.
    pub fn history(
        &self,
        stream: &str,
        range: &HistoryRange,
    ) -> Result<Vec<v1::FaultEvent>, StoreError> {
        let tx = self.db.begin_read().map_err(failed)?;
        let t = tx.open_table(EVENTS).map_err(failed)?;
        let mut out = Vec::new();
        if range.after_sequence == u64::MAX {
            return Ok(out);
        }
        for row in t
            .range((stream, range.after_sequence + 1)..=(stream, u64::MAX))
            .map_err(failed)?
        {
            if out.len() >= range.limit {
                break;
            }
            let (_, v) = row.map_err(failed)?;
            let e = codec::decode_event(v.value())?;
            // No early exit on time: a vehicle clock may be reset between runs.
            if (range.from_ns..=range.to_ns).contains(&e.detection_ns) {
                out.push(e);
            }
        }
        Ok(out)
    }
}

/// Stores one event: in the log, as its thruster's active fault (or not),
/// and its sequence as the thruster's last if it is the highest.
fn record(
    log: &mut redb::Table<(&str, u64), &[u8]>,
    active: &mut redb::Table<&str, &[u8]>,
    sequences: &mut redb::Table<&str, u64>,
    e: &v1::FaultEvent,
) -> Result<(), StoreError> {
    let stream = keys::stream_of(&e.vehicle_id, &e.thruster_id);
    let bytes = codec::encode(e);
    log.insert((stream.as_str(), e.event_sequence), bytes.as_slice())
        .map_err(failed)?;
    // Each thruster's events come in order: its last one decides.
    if is_active_state(e.to_state) {
        active
            .insert(stream.as_str(), bytes.as_slice())
            .map_err(failed)?;
    } else {
        active.remove(stream.as_str()).map_err(failed)?;
    }
    let last = sequences
        .get(stream.as_str())
        .map_err(failed)?
        .map_or(0, |g| g.value());
    sequences
        .insert(stream.as_str(), last.max(e.event_sequence))
        .map_err(failed)?;
    Ok(())
}

/// The key range of a vehicle's streams: `{vehicle}/thruster/` up to (not
/// including) `{vehicle}/thruster0` ('0' follows '/').
fn vehicle_streams(vehicle: &str) -> (String, String) {
    (
        format!("{vehicle}/thruster/"),
        format!("{vehicle}/thruster0"),
    )
}

#[cfg(test)]
mod tests;
