//! Issue 6, item 3: a service killed with SIGKILL in the middle of a burst of
//! events loses none that were published; the restarted instance (same config,
//! same store file) republishes the active faults, continues the event
//! sequence numbers and serves the log through history queries.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleetdiag::proto::codec;
use fleetdiag::proto::keys::{self, ThrusterId};
use fleetdiag::proto::v1;
use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::convert::is_active_state as is_active;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, ThrusterRun};
use fleetdiag_testkit::{collect, loopback};

use fleetdiag_testkit::process::{Process, visible};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;
const THRUSTERS: usize = 40;

async fn open(mode: &str, listen: Option<&str>, connect: Option<&str>) -> zenoh::Session {
    let c = loopback::config(mode, listen, connect).expect("config");
    zenoh::open(c).await.expect("open")
}

fn len<T>(v: &Arc<Mutex<Vec<T>>>) -> usize {
    v.lock().unwrap_or_else(|p| p.into_inner()).len()
}

fn take<T: Clone>(v: &Arc<Mutex<Vec<T>>>) -> Vec<T> {
    v.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Every stored event, by thruster, via the history queryable.
async fn history(
    session: &zenoh::Session,
    selector: &str,
) -> BTreeMap<String, Vec<v1::FaultEvent>> {
    let mut out: BTreeMap<String, Vec<v1::FaultEvent>> = BTreeMap::new();
    for e in fleetdiag::watch::query_history(session, selector)
        .await
        .expect("history query")
    {
        out.entry(format!("{}/{}", e.vehicle_id, e.thruster_id))
            .or_default()
            .push(e);
    }
    out
}

fn fleet(faults: bool, epoch_ns: i64, duration_s: f64) -> Vec<SimThruster> {
    (0..THRUSTERS)
        .map(|i| {
            // Intermittent torque faults, staggered: a steady stream of
            // DETECTED / ISOLATED / CLEARED events from every thruster.
            let spec = FaultSpec {
                kind: FaultKind::Torque,
                // Off long enough for r2 to decay and the quiet time to pass.
                shape: FaultShape::Intermittent {
                    on_s: 0.4,
                    off_s: 1.0,
                },
                magnitude: 0.05,
                start_s: 0.5 + 0.01 * i as f64,
                end_s: None,
            };
            let mut run = ThrusterRun::paper(if faults { vec![spec] } else { vec![] }, 1000.0);
            run.epoch_ns = epoch_ns;
            run.duration_s = duration_s;
            SimThruster {
                id: ThrusterId::new("auv-1", &format!("t{i:02}")).expect("id"),
                run,
            }
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_in_a_burst_of_events_loses_none_that_were_published() {
    let dir = tempfile::tempdir().expect("dir");
    let service_ep = format!("tcp/127.0.0.1:{}", loopback::free_port().expect("port"));
    let consumer_ep = format!("tcp/127.0.0.1:{}", loopback::free_port().expect("port"));
    let config = write_config(dir.path(), &service_ep, &consumer_ep);

    // The consumer listens, so that each run of the service connects to it
    // before it declares anything (and so sees the restored statuses put at start).
    let consumer = open("peer", Some(&consumer_ep), None).await;
    let (_ev, received) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let (_st, statuses) = collect(&consumer, keys::ALL_STATUS, codec::decode_status).await;
    let mut child = Process::service(env!("CARGO_BIN_EXE_fleetdiag"), &config);
    visible(&consumer, "restart-1").await;

    let killed_with = burst_and_kill(&mut child, &service_ep, &received).await;
    let published = take(&received);

    // Restart on the same store.
    let status_puts_before = len(&statuses);
    let mut child = Process::service(env!("CARGO_BIN_EXE_fleetdiag"), &config);
    visible(&consumer, "restart-1").await;
    let stored = history(&consumer, keys::ALL_HISTORY).await;

    assert_published_are_stored(&stored, &published);
    let stored_total: usize = stored.values().map(Vec::len).sum();
    eprintln!(
        "SIGKILL after {killed_with} events received ({} with those in flight); {} stored",
        published.len(),
        stored_total
    );

    // Every stored thruster comes back at once, put at start and answered:
    // its last state and event sequence (issue 22, item 6), so a consumer
    // learns of events committed and never published.
    let active: BTreeMap<&String, &v1::FaultEvent> = stored
        .iter()
        .filter_map(|(s, ev)| ev.last().filter(|e| is_active(e.to_state)).map(|e| (s, e)))
        .collect();
    assert!(
        !active.is_empty(),
        "the kill hit while some faults were active"
    );
    let unpublished = assert_statuses_reveal(&consumer, &stored, &published).await;
    eprintln!(
        "{unpublished} events were committed and not published at the kill; the statuses reveal them"
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    while len(&statuses) < status_puts_before + stored.len() {
        assert!(
            Instant::now() < deadline,
            "restored statuses not put at start"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let put: Vec<_> = take(&statuses)[status_puts_before..].to_vec();
    assert!(put.iter().all(|s| s.restored && !s.stale));

    // Healthy data after the restart: each restored fault is cleared by one
    // event numbered right after the stored ones; nobody else says anything.
    restored_faults_clear(&consumer, &service_ep, &received, &active).await;

    child.kill();
}

/// A burst, 40 thrusters × 30 s at 1 kHz unpaced, and SIGKILL once 400
/// events have arrived; returns how many had. The publisher is stopped
/// for good (its session would otherwise reconnect to the next process).
async fn burst_and_kill(
    child: &mut Process,
    service_ep: &str,
    received: &Arc<Mutex<Vec<v1::FaultEvent>>>,
) -> usize {
    let publisher = open("peer", None, Some(service_ep)).await;
    let burst = fleet(true, EPOCH_NS, 30.0);
    let task = tokio::spawn(async move {
        publish_fleet(&publisher, &burst, 100, None)
            .await
            .expect("published");
        publisher
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    while len(received) < 400 {
        assert!(
            Instant::now() < deadline,
            "no burst of events: {}",
            len(received)
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    child.kill();
    let killed_with = len(received);
    task.abort();
    let _ = task.await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    killed_with
}

fn write_config(dir: &std::path::Path, service_ep: &str, consumer_ep: &str) -> std::path::PathBuf {
    let config = dir.join("fleetdiag.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nmode = \"peer\"\nlisten = [\"{service_ep}\"]\nconnect = [\"{consumer_ep}\"]\n\n\
             [service]\ninstance_id = \"restart-1\"\nworkers = 2\nmax_thrusters_per_vehicle = 64\n\n\
             [store]\npath = \"state/events.redb\"\nrestore_confirm_s = 0.5\n\n\
             [commissioning]\ncommission = \"off\"\n"
        ),
    )
    .expect("write config");
    config
}

/// Nothing published is missing from the log, byte for byte, and each
/// thruster's log is gapless.
fn assert_published_are_stored(
    stored: &BTreeMap<String, Vec<v1::FaultEvent>>,
    published: &[v1::FaultEvent],
) {
    let mut stored_by_key: HashMap<(String, u64), &v1::FaultEvent> = HashMap::new();
    for (stream, events) in stored {
        for (i, e) in events.iter().enumerate() {
            assert_eq!(e.event_sequence, i as u64 + 1, "gapless log of {stream}");
            stored_by_key.insert((stream.clone(), e.event_sequence), e);
        }
    }
    for e in published {
        let k = (
            format!("{}/{}", e.vehicle_id, e.thruster_id),
            e.event_sequence,
        );
        assert_eq!(
            stored_by_key.get(&k).copied(),
            Some(e),
            "published event {k:?} missing from the store"
        );
    }
}

/// Every stored thruster's status gives its last stored state and event
/// sequence; the statuses ahead of the events `published` reveal exactly
/// the events committed and not received (returned).
async fn assert_statuses_reveal(
    consumer: &zenoh::Session,
    stored: &BTreeMap<String, Vec<v1::FaultEvent>>,
    published: &[v1::FaultEvent],
) -> usize {
    let stored_total: usize = stored.values().map(Vec::len).sum();
    let now = fleetdiag::watch::query_status(consumer, keys::ALL_STATUS)
        .await
        .expect("status");
    assert_eq!(now.len(), stored.len(), "every stored thruster is known");
    for s in &now {
        let last = stored[&format!("{}/{}", s.vehicle_id, s.thruster_id)]
            .last()
            .expect("stored events");
        assert!(s.restored, "{s:?}");
        assert_eq!(s.state, last.to_state);
        if is_active(last.to_state) {
            assert_eq!(s.kind, last.kind);
        }
        assert_eq!(s.last_event_sequence, last.event_sequence);
    }
    // The consumer's rule: a status ahead of the last event seen means
    // events to fetch. Whatever the kill left unpublished is revealed.
    let mut last_seen: HashMap<String, u64> = HashMap::new();
    for e in published {
        let k = format!("{}/{}", e.vehicle_id, e.thruster_id);
        let seen = last_seen.entry(k).or_default();
        *seen = (*seen).max(e.event_sequence);
    }
    let unpublished: usize = now
        .iter()
        .map(|s| {
            let k = format!("{}/{}", s.vehicle_id, s.thruster_id);
            (s.last_event_sequence - last_seen.get(&k).copied().unwrap_or(0)) as usize
        })
        .sum();
    assert_eq!(
        unpublished,
        stored_total - published.len(),
        "the statuses reveal exactly the events committed and not received"
    );
    unpublished
}

/// Healthy data after the restart: each `active` restored fault is cleared
/// by one event numbered right after the stored ones, which is logged too;
/// nobody else says anything.
async fn restored_faults_clear(
    consumer: &zenoh::Session,
    service_ep: &str,
    received: &Arc<Mutex<Vec<v1::FaultEvent>>>,
    active: &BTreeMap<&String, &v1::FaultEvent>,
) {
    let before_resume = len(received);
    let publisher = open("peer", None, Some(service_ep)).await;
    publish_fleet(
        &publisher,
        &fleet(false, EPOCH_NS + 100_000_000_000, 3.0),
        100,
        None,
    )
    .await
    .expect("published");
    let deadline = Instant::now() + Duration::from_secs(20);
    while len(received) < before_resume + active.len() {
        assert!(Instant::now() < deadline, "restored faults not cleared");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after: Vec<_> = take(received)[before_resume..].to_vec();
    assert_eq!(after.len(), active.len(), "{after:?}");
    for e in &after {
        let restored = active[&format!("{}/{}", e.vehicle_id, e.thruster_id)];
        assert_eq!(e.event_sequence, restored.event_sequence + 1);
        assert_eq!(e.from_state, restored.to_state);
        assert_eq!(e.to_state, v1::DiagnosisState::Cleared as i32);
        assert_eq!(e.instance_id, "restart-1");
    }
    // And they are logged too: a time-range query returns exactly them.
    let from = EPOCH_NS + 100_000_000_000;
    let later = history(consumer, &format!("{}?from_ns={from}", keys::ALL_HISTORY)).await;
    assert_eq!(later.values().map(Vec::len).sum::<usize>(), active.len());
}
