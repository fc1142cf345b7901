//! `fleetdiag watch`: a consumer that prints fault events as a table, after
//! listing the thrusters that are faulty right now (a status query).

use std::collections::HashMap;
use std::io::Write;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1::{self, DiagnosisState, FaultKind};

/// What went wrong while following the service.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// A query could not be sent.
    #[error("query {selector}")]
    Query {
        /// The selector.
        selector: String,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// The service (or the router) answered a query with an error.
    #[error("query {selector} refused: {reason}")]
    Refused {
        /// The selector.
        selector: String,
        /// The error reply's text.
        reason: String,
    },
    /// A subscription could not be declared.
    #[error("subscribing to {key}")]
    Subscribe {
        /// The key expression.
        key: String,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// A reply is not a valid message.
    #[error("undecodable reply")]
    Decode(#[from] codec::DecodeError),
    /// An event or status names an invalid thruster.
    #[error("invalid thruster id in a reply")]
    Key(#[from] keys::KeyError),
    /// The service's liveliness token did not appear in time.
    #[error("service instance {instance} never became visible")]
    NotVisible {
        /// The instance id.
        instance: String,
    },
    /// Writing the table failed.
    #[error("writing the event table")]
    Output(#[from] std::io::Error),
}

/// Waits until the liveliness token of service instance `instance` is
/// visible from `session`, up to `within`.
pub async fn wait_for_instance(
    session: &zenoh::Session,
    instance: &str,
    within: std::time::Duration,
) -> Result<(), WatchError> {
    let key = keys::instance_key(instance)?;
    let deadline = std::time::Instant::now() + within;
    while std::time::Instant::now() < deadline {
        if let Ok(replies) = session.liveliness().get(&key).await
            && let Ok(reply) = replies.recv_async().await
            && reply.result().is_ok()
        {
            return Ok(());
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    Err(WatchError::NotVisible {
        instance: instance.to_string(),
    })
}

/// Header of the event table.
pub const HEADER: &str = "sample time (UTC)  vehicle        thruster   seq   transition              fault          magnitude        r1 (A)     r2 (rad/s)";

/// `HH:MM:SS.mmm` (UTC) of a time in ns since the Unix epoch.
pub fn utc_time_of_day(t_ns: i64) -> String {
    let ms = t_ns.div_euclid(1_000_000);
    let day_ms = ms.rem_euclid(86_400_000);
    format!(
        "{:02}:{:02}:{:02}.{:03}",
        day_ms / 3_600_000,
        day_ms / 60_000 % 60,
        day_ms / 1000 % 60,
        day_ms % 1000
    )
}

fn state_name(s: i32) -> &'static str {
    match DiagnosisState::try_from(s) {
        Ok(DiagnosisState::Healthy) => "healthy",
        Ok(DiagnosisState::Detected) => "detected",
        Ok(DiagnosisState::Isolated) => "isolated",
        Ok(DiagnosisState::Unisolable) => "unisolable",
        Ok(DiagnosisState::Multiple) => "multiple",
        Ok(DiagnosisState::Commissioning) => "commissioning",
        Ok(DiagnosisState::Cleared) => "cleared",
        _ => "?",
    }
}

fn kind_name(k: i32) -> &'static str {
    match FaultKind::try_from(k) {
        Ok(FaultKind::Torque) => "torque",
        Ok(FaultKind::Resistance) => "resistance",
        Ok(FaultKind::SpeedSensor) => "speed_sensor",
        _ => "-",
    }
}

/// The fault column of an event: one kind, two joined by `+` (multiple),
/// or an unisolable fault's candidates joined by `|`.
fn faults_name(e: &v1::FaultEvent) -> String {
    if e.faults.len() > 1 {
        let names: Vec<_> = e.faults.iter().map(|f| kind_name(f.kind)).collect();
        names.join("+")
    } else if !e.candidates.is_empty() {
        let names: Vec<_> = e.candidates.iter().map(|&k| kind_name(k)).collect();
        names.join("|")
    } else {
        kind_name(e.kind).to_string()
    }
}

/// One table row for an event.
pub fn event_row(e: &v1::FaultEvent) -> String {
    let magnitude = if e.faults.len() > 1 {
        let parts: Vec<_> = e
            .faults
            .iter()
            .map(|f| format!("{:.4} {}", f.magnitude, f.magnitude_unit))
            .collect();
        parts.join(", ")
    } else if e.magnitude_unit.is_empty() {
        "-".to_string()
    } else {
        format!("{:.4} {}", e.magnitude, e.magnitude_unit)
    };
    format!(
        "{:<18} {:<14} {:<10} {:<5} {:<23} {:<14} {:<16} {:>10.4} {:>12.5}",
        utc_time_of_day(e.detection_ns),
        e.vehicle_id,
        e.thruster_id,
        e.event_sequence,
        format!("{} → {}", state_name(e.from_state), state_name(e.to_state)),
        faults_name(e),
        magnitude,
        e.r1_a,
        e.r2_rad_s
    )
}

/// One line for a status.
pub fn status_row(s: &v1::ThrusterStatus) -> String {
    format!(
        "{:<14} {:<10} {:<11} {:<13} M~ {:+.4} N·m  R~ {:+.5} Ω  ω~ {:+.4} rad/s  samples {}{}",
        s.vehicle_id,
        s.thruster_id,
        state_name(s.state),
        kind_name(s.kind),
        s.torque_nm,
        s.resistance_ohm,
        s.speed_bias_rad_s,
        s.samples_accepted,
        if s.stale { "  (stale)" } else { "" }
    )
}

/// How many samples (or batches, by the reason's unit) a status counts as
/// rejected for `reason` (e.g. `sequence_gap`); 0 if none.
pub fn rejected(status: &v1::ThrusterStatus, reason: &str) -> u64 {
    status
        .rejected
        .iter()
        .filter(|r| r.reason == reason)
        .map(|r| r.count)
        .sum()
}

/// Queries the current status of every thruster matching `selector`.
pub async fn query_status(
    session: &zenoh::Session,
    selector: &str,
) -> Result<Vec<v1::ThrusterStatus>, WatchError> {
    let replies = session
        .get(selector)
        .timeout(std::time::Duration::from_secs(5))
        .await
        .map_err(|source| WatchError::Query {
            selector: selector.to_string(),
            source,
        })?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Ok(status) = codec::decode_status(&sample.payload().to_bytes())
        {
            out.push(status);
        }
    }
    out.sort_by(|a, b| (&a.vehicle_id, &a.thruster_id).cmp(&(&b.vehicle_id, &b.thruster_id)));
    Ok(out)
}

/// Queries the status of `selector` until the accepted samples of its
/// thrusters sum to at least `expected`, or `within` has passed; the last
/// answer either way (the caller compares).
pub async fn wait_accepted(
    session: &zenoh::Session,
    selector: &str,
    expected: u64,
    within: std::time::Duration,
) -> Result<Vec<v1::ThrusterStatus>, WatchError> {
    let deadline = std::time::Instant::now() + within;
    loop {
        let statuses = query_status(session, selector).await?;
        let accepted: u64 = statuses.iter().map(|s| s.samples_accepted).sum();
        if accepted >= expected || std::time::Instant::now() >= deadline {
            return Ok(statuses);
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// Whether `events` holds, for every thruster of `statuses`, the event
/// numbered its `last_event_sequence`: every event the service counted
/// has arrived.
pub fn events_arrived(statuses: &[v1::ThrusterStatus], events: &[v1::FaultEvent]) -> bool {
    statuses.iter().all(|s| {
        s.last_event_sequence == 0
            || events.iter().any(|e| {
                e.vehicle_id == s.vehicle_id
                    && e.thruster_id == s.thruster_id
                    && e.instance_id == s.instance_id
                    && e.event_sequence >= s.last_event_sequence
            })
    })
}

/// Queries the stored events of every thruster matching `selector`
/// (`diag/{v}/thruster/{t}/history`, wildcards allowed, with optional
/// `?from_ns=…;to_ns=…;after_seq=…;limit=…`), sorted by thruster and
/// sequence number.
///
/// Every event of a thruster is a reply on the same key, so the query turns
/// Zenoh's reply consolidation off (the default would keep one per key).
pub async fn query_history(
    session: &zenoh::Session,
    selector: &str,
) -> Result<Vec<v1::FaultEvent>, WatchError> {
    let replies = session
        .get(selector)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(std::time::Duration::from_secs(10))
        .await
        .map_err(|source| WatchError::Query {
            selector: selector.to_string(),
            source,
        })?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => out.push(codec::decode_event(&sample.payload().to_bytes())?),
            Err(e) => {
                return Err(WatchError::Refused {
                    selector: selector.to_string(),
                    reason: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
                });
            }
        }
    }
    out.sort_by(|a, b| {
        (&a.vehicle_id, &a.thruster_id, a.event_sequence).cmp(&(
            &b.vehicle_id,
            &b.thruster_id,
            b.event_sequence,
        ))
    });
    Ok(out)
}

/// How an event reached the consumer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// As it was published.
    Live,
    /// Fetched from the history after a sequence gap or a reconnection.
    Recovered,
}

/// The consumer's side of event delivery: tracks the last event sequence
/// number of every (instance, thruster), drops repeats, and fetches what a
/// gap says was missed from the service's history. Events of one thruster
/// come out gapless and in order.
///
/// A gap is seen in two ways: a live event numbered beyond the next one, or
/// a status (queried at start and whenever an instance's liveliness token
/// reappears, i.e. after a reconnection) whose `last_event_sequence` is
/// ahead of the cursor — the latter also finds a lost *last* event.
#[derive(Debug, Default)]
pub struct EventFollower {
    cursors: HashMap<(String, String, String), u64>,
    /// Events fetched from history.
    pub recovered: u64,
    /// Live events dropped as repeats.
    pub repeats: u64,
}

fn cursor_key(instance: &str, vehicle: &str, thruster: &str) -> (String, String, String) {
    (
        instance.to_string(),
        vehicle.to_string(),
        thruster.to_string(),
    )
}

impl EventFollower {
    /// The last sequence number delivered for a thruster of an instance.
    pub fn cursor(&self, instance: &str, vehicle: &str, thruster: &str) -> Option<u64> {
        self.cursors
            .get(&cursor_key(instance, vehicle, thruster))
            .copied()
    }

    /// Events of `id` from `instance` after `after`, before `before`, from history.
    async fn fetch(
        &mut self,
        session: &zenoh::Session,
        instance: &str,
        id: &ThrusterId,
        after: u64,
        before: u64,
    ) -> Result<Vec<v1::FaultEvent>, WatchError> {
        let selector = format!("{}?after_seq={after}", id.history_key());
        let mut events = Vec::new();
        // An event published a moment ago may not be stored yet (with an
        // in-memory store the service publishes first): when a gap before a
        // live event is not filled, ask again shortly.
        for attempt in 0..5 {
            if attempt > 0 {
                tokio::time::sleep(std::time::Duration::from_millis(20 << attempt)).await;
            }
            events = query_history(session, &selector).await?;
            events.retain(|e| e.instance_id == instance && e.event_sequence < before);
            let filled = before == u64::MAX
                || events.len() as u64 == before - after - 1
                    && events
                        .iter()
                        .zip(after + 1..)
                        .all(|(e, s)| e.event_sequence == s);
            if filled {
                break;
            }
        }
        self.recovered += events.len() as u64;
        Ok(events)
    }

    /// One live event: the events to deliver, in order (what a gap before it
    /// lost, fetched from history, then the event itself); empty for a repeat.
    /// A thruster seen for the first time starts its cursor here.
    pub async fn on_event(
        &mut self,
        session: &zenoh::Session,
        event: v1::FaultEvent,
    ) -> Result<Vec<(v1::FaultEvent, Delivery)>, WatchError> {
        let key = cursor_key(&event.instance_id, &event.vehicle_id, &event.thruster_id);
        let seq = event.event_sequence;
        let mut out = Vec::new();
        match self.cursors.get(&key).copied() {
            Some(last) if seq <= last => {
                self.repeats += 1;
                return Ok(out);
            }
            Some(last) if seq > last + 1 => {
                let id = ThrusterId::new(&event.vehicle_id, &event.thruster_id)?;
                for e in self
                    .fetch(session, &event.instance_id, &id, last, seq)
                    .await?
                {
                    out.push((e, Delivery::Recovered));
                }
            }
            _ => {}
        }
        self.cursors.insert(key, seq);
        out.push((event, Delivery::Live));
        Ok(out)
    }

    /// Compares statuses with the cursors: known thrusters that are behind
    /// get their missed events from history (returned in order); thrusters
    /// not known yet start their cursor at the status (their past is the
    /// status itself, not a replay).
    pub async fn resync(
        &mut self,
        session: &zenoh::Session,
        statuses: &[v1::ThrusterStatus],
    ) -> Result<Vec<v1::FaultEvent>, WatchError> {
        let mut out = Vec::new();
        for s in statuses {
            let key = cursor_key(&s.instance_id, &s.vehicle_id, &s.thruster_id);
            match self.cursors.get(&key).copied() {
                Some(last) if s.last_event_sequence > last => {
                    let id = ThrusterId::new(&s.vehicle_id, &s.thruster_id)?;
                    let events = self
                        .fetch(session, &s.instance_id, &id, last, u64::MAX)
                        .await?;
                    if let Some(e) = events.last() {
                        self.cursors.insert(key, e.event_sequence);
                    }
                    out.extend(events);
                }
                Some(_) => {}
                None => {
                    self.cursors.insert(key, s.last_event_sequence);
                }
            }
        }
        Ok(out)
    }
}

/// Follows every event on `key` until `stop` resolves: subscribes, takes
/// the current statuses (`on_status` sees them; cursors start there), then
/// hands every event to `on_event` exactly once and in order per thruster,
/// recovering gaps from history. Whenever an instance's liveliness token
/// appears (a service started, or this consumer reconnected), statuses are
/// queried again and what was missed is recovered.
pub async fn follow(
    session: &zenoh::Session,
    key: &str,
    stop: impl std::future::Future<Output = ()>,
    mut on_status: impl FnMut(&[v1::ThrusterStatus]) -> Result<(), WatchError>,
    mut on_event: impl FnMut(&v1::FaultEvent, Delivery) -> Result<(), WatchError>,
) -> Result<EventFollower, WatchError> {
    let subscriber =
        session
            .declare_subscriber(key)
            .await
            .map_err(|source| WatchError::Subscribe {
                key: key.to_string(),
                source,
            })?;
    let instances = session
        .liveliness()
        .declare_subscriber(keys::ALL_INSTANCES)
        .history(true)
        .await
        .map_err(|source| WatchError::Subscribe {
            key: keys::ALL_INSTANCES.to_string(),
            source,
        })?;
    let mut follower = EventFollower::default();
    let statuses = query_status(session, keys::ALL_STATUS).await?;
    follower.resync(session, &statuses).await?;
    on_status(&statuses)?;
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            token = instances.recv_async() => {
                let Ok(token) = token else { break };
                if token.kind() == zenoh::sample::SampleKind::Put {
                    let statuses = query_status(session, keys::ALL_STATUS).await?;
                    for e in follower.resync(session, &statuses).await? {
                        on_event(&e, Delivery::Recovered)?;
                    }
                }
            }
            sample = subscriber.recv_async() => {
                let Ok(sample) = sample else { break };
                match codec::decode_event(&sample.payload().to_bytes()) {
                    Ok(e) => {
                        for (e, how) in follower.on_event(session, e).await? {
                            on_event(&e, how)?;
                        }
                    }
                    Err(e) => tracing::warn!(key = %sample.key_expr(), error = %e, "undecodable event"),
                }
            }
        }
    }
    Ok(follower)
}

/// Prints active faults, then every event on `key` until `stop` resolves,
/// with events recovered after a gap or a reconnection marked as such.
pub async fn watch(
    session: &zenoh::Session,
    key: &str,
    stop: impl std::future::Future<Output = ()>,
    out: &mut (dyn Write + Send),
) -> Result<(), WatchError> {
    let out = std::sync::Mutex::new(out);
    let print = |line: &str| -> Result<(), WatchError> {
        let mut o = out.lock().unwrap_or_else(|p| p.into_inner());
        writeln!(o, "{line}")?;
        o.flush()?;
        Ok(())
    };
    let follower = follow(
        session,
        key,
        stop,
        |statuses| {
            let active: Vec<_> = statuses
                .iter()
                .filter(|s| fleetdiag_proto::convert::is_active_state(s.state))
                .collect();
            print(&format!(
                "{} thrusters known, {} with an active fault",
                statuses.len(),
                active.len()
            ))?;
            for s in active {
                print(&format!("  {}", status_row(s)))?;
            }
            print(HEADER)
        },
        |e, how| match how {
            Delivery::Live => print(&event_row(e)),
            Delivery::Recovered => print(&format!("{}  (recovered)", event_row(e))),
        },
    )
    .await?;
    if follower.recovered > 0 || follower.repeats > 0 {
        print(&format!(
            "{} events recovered from history, {} repeats dropped",
            follower.recovered, follower.repeats
        ))?;
    }
    Ok(())
}
