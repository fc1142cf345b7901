//! Issue 6, items 1 and 2: a router restart under the service and the
//! simulator, and a consumer cut off by a router restart recovering every
//! event it missed. Real Zenoh sessions on loopback; the router is a real
//! session in router mode, closed and opened again on the same port.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleetdiag::watch::{Delivery, rejected};
use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, ThrusterRun};
use fleetdiag_testkit::{Service, TIMEOUT, router};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

fn thruster(name: &str, faults: Vec<FaultSpec>, duration_s: f64) -> SimThruster {
    let mut run = ThrusterRun::paper(faults, 1000.0);
    run.epoch_ns = EPOCH_NS;
    run.duration_s = duration_s;
    SimThruster {
        id: ThrusterId::new("auv-1", name).expect("id"),
        run,
    }
}

fn endpoint() -> String {
    fleetdiag_testkit::loopback::endpoint().expect("endpoint")
}

async fn client(endpoint: &str) -> zenoh::Session {
    let c = fleetdiag_testkit::loopback::config("client", None, Some(endpoint)).expect("config");
    zenoh::open(c).await.expect("client opens")
}

async fn status_of(session: &zenoh::Session, id: &ThrusterId) -> Option<v1::ThrusterStatus> {
    fleetdiag::watch::query_status(session, &id.status_key())
        .await
        .ok()?
        .into_iter()
        .next()
}

/// How long after `reopened` the thruster `id` has accepted 100 samples
/// more than `accepted_before` (at most 10 s).
async fn resumed_after(
    consumer: &zenoh::Session,
    id: &ThrusterId,
    accepted_before: u64,
    reopened: Instant,
) -> Duration {
    loop {
        if let Some(s) = status_of(consumer, id).await
            && s.samples_accepted > accepted_before + 100
        {
            return reopened.elapsed();
        }
        assert!(
            reopened.elapsed() < Duration::from_secs(10),
            "no samples 10 s after the router came back"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The healthy thruster `h` and the faulty `f` after the outage: every
/// sample accepted or in a batch of `batch` counted lost, no false fault,
/// and the torque found and sized.
fn assert_accounted_and_diagnosed(
    h: &v1::ThrusterStatus,
    f: &v1::ThrusterStatus,
    per_thruster: u64,
    batch: u64,
) {
    let lost_batches = rejected(h, "sequence_gap");
    // Every sample is accounted for: accepted, or in a batch counted lost.
    assert!(lost_batches > 0, "the outage lost nothing? {h:?}");
    assert_eq!(
        h.samples_accepted + lost_batches * batch,
        per_thruster,
        "{h:?}"
    );
    assert_eq!(
        f.samples_accepted + rejected(f, "sequence_gap") * batch,
        per_thruster
    );
    // No false fault from the outage: the banks re-initialised across it.
    assert_eq!(h.events_published, 0, "{h:?}");
    assert_eq!(h.state, v1::DiagnosisState::Healthy as i32);
    // And the fault after it is found and sized.
    assert_eq!(f.state, v1::DiagnosisState::Isolated as i32, "{f:?}");
    assert_eq!(f.kind, v1::FaultKind::Torque as i32);
    assert!((f.torque_nm - 0.05).abs() < 0.05 * 0.05, "{f:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn service_and_simulator_ride_out_a_router_restart() {
    let dir = tempfile::tempdir().expect("dir");
    let router_ep = endpoint();
    let r1 = router(&router_ep, None).await;
    let service = Service::start_client(
        dir.path(),
        &router_ep,
        "[service]\ninstance_id = \"rr-1\"\nworkers = 2\n",
    )
    .await;
    let consumer = service.session("client").await;
    let publisher = service.session("client").await;

    // 9 s of sample time at real-time pace; the router is away for ~1.5 s
    // from 2.5 s; the torque fault starts after it is back.
    const BATCH: usize = 10;
    let healthy = thruster("t0", vec![], 9.0);
    let faulty = thruster(
        "t1",
        vec![FaultSpec::step(FaultKind::Torque, 0.05, 6.5, None)],
        9.0,
    );
    let fleet = vec![healthy.clone(), faulty.clone()];
    let publish = tokio::spawn(async move {
        let r = publish_fleet(&publisher, &fleet, BATCH, Some(1.0))
            .await
            .expect("published");
        (publisher, r)
    });
    tokio::time::sleep(Duration::from_millis(2500)).await;
    let before = status_of(&consumer, &healthy.id).await.expect("status");
    assert!(before.samples_accepted > 1000, "{before:?}");
    r1.close().await.expect("router stops");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let r2 = router(&router_ep, None).await;
    let reopened = Instant::now();

    // Diagnosis resumes on its own: the first new samples arrive within seconds.
    let resumed = resumed_after(&consumer, &healthy.id, before.samples_accepted, reopened).await;
    let (_publisher, report) = tokio::time::timeout(TIMEOUT, publish)
        .await
        .expect("published in time")
        .expect("publisher ran");
    let per_thruster = report.samples / 2;
    // Done once both thrusters account for every sample sent: accepted, or
    // in a batch counted lost.
    let accounted = |s: &v1::ThrusterStatus| {
        s.samples_accepted + rejected(s, "sequence_gap") * BATCH as u64 >= per_thruster
    };
    let (h, f) = fleetdiag_testkit::poll_until_async(TIMEOUT, || async {
        let h = status_of(&consumer, &healthy.id).await?;
        let f = status_of(&consumer, &faulty.id).await?;
        (accounted(&h) && accounted(&f)).then_some((h, f))
    })
    .await
    .expect("every sample accounted for");
    let lost_batches = rejected(&h, "sequence_gap");
    println!(
        "router restart: resumed {:.2} s after the router came back; healthy thruster {} of {} samples accepted, {} batches lost in the outage, {} puts unmatched",
        resumed.as_secs_f64(),
        h.samples_accepted,
        per_thruster,
        lost_batches,
        report.unmatched,
    );
    assert!(
        resumed < Duration::from_secs(5),
        "resumed after {resumed:?}"
    );
    assert_accounted_and_diagnosed(&h, &f, per_thruster, BATCH as u64);
    let events = fleetdiag::watch::query_history(&consumer, &faulty.id.history_key())
        .await
        .expect("history");
    assert_eq!(events.len(), 2, "detected, isolated: {events:?}");

    service.stop().await;
    r2.close().await.expect("router stops");
}

/// Events as `watch::follow` delivers them, with how.
type Delivered = Arc<Mutex<Vec<(v1::FaultEvent, Delivery)>>>;

/// `watch::follow` on every event, in a task until `stop` is sent: what it
/// delivers, the sender, and the task.
fn spawn_follower(
    consumer: &zenoh::Session,
) -> (
    Delivered,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<fleetdiag::watch::EventFollower, fleetdiag::watch::WatchError>>,
) {
    let delivered: Delivered = Arc::default();
    let d = delivered.clone();
    let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let follower_session = consumer.clone();
    let follower = tokio::spawn(async move {
        fleetdiag::watch::follow(
            &follower_session,
            keys::ALL_EVENTS,
            async {
                let _ = stop_rx.await;
            },
            |_| Ok(()),
            |e, how| {
                d.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push((e.clone(), how));
                Ok(())
            },
        )
        .await
    });
    (delivered, stop, follower)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_consumer_cut_off_by_a_router_restart_recovers_every_missed_event() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"follow-1\"\nworkers = 2\n",
    )
    .await;
    // The consumer reaches the service only through the router.
    let router_ep = endpoint();
    let r1 = router(&router_ep, Some(&service.endpoint)).await;
    let consumer = client(&router_ep).await;
    fleetdiag::watch::wait_for_instance(&consumer, &service.instance, TIMEOUT)
        .await
        .expect("visible through the router");

    let (delivered, stop, follower) = spawn_follower(&consumer);

    // An intermittent torque fault: DETECTED, ISOLATED, CLEARED every 1.4 s,
    // published at real-time pace; the router is away from 2.6 s to 5.4 s.
    let t = thruster(
        "t0",
        vec![FaultSpec {
            kind: FaultKind::Torque,
            shape: FaultShape::Intermittent {
                on_s: 0.4,
                off_s: 1.0,
            },
            magnitude: 0.05,
            start_s: 0.5,
            end_s: None,
        }],
        8.0,
    );
    let publisher = service.peer().await;
    let fleet = vec![t.clone()];
    let publish = tokio::spawn(async move {
        publish_fleet(&publisher, &fleet, 10, Some(1.0))
            .await
            .expect("published");
        publisher
    });
    tokio::time::sleep(Duration::from_millis(2600)).await;
    r1.close().await.expect("router stops");
    let live_before = delivered.lock().unwrap_or_else(|p| p.into_inner()).len();
    tokio::time::sleep(Duration::from_millis(2800)).await;
    let r2 = router(&router_ep, Some(&service.endpoint)).await;
    let _publisher = tokio::time::timeout(TIMEOUT, publish)
        .await
        .expect("published in time")
        .expect("publisher ran");
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let _ = stop.send(());
    let follower = tokio::time::timeout(TIMEOUT, follower)
        .await
        .expect("follower stops")
        .expect("joined")
        .expect("follower ran");

    let got = delivered.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let stored = fleetdiag::watch::query_history(&service.peer().await, &t.id.history_key())
        .await
        .expect("history");
    let recovered = got
        .iter()
        .filter(|(_, how)| *how == Delivery::Recovered)
        .count();
    println!(
        "consumer cut off: {live_before} events before the outage, {} delivered in all, {recovered} recovered from history, {} stored",
        got.len(),
        stored.len()
    );
    assert!(live_before >= 2, "events before the outage: {live_before}");
    assert!(recovered > 0, "the outage hid no event?");
    assert_eq!(follower.recovered as usize, recovered);
    // Exactly the stored log, in order, once each.
    let seqs: Vec<u64> = got.iter().map(|(e, _)| e.event_sequence).collect();
    let expected: Vec<u64> = (1..=stored.len() as u64).collect();
    assert_eq!(seqs, expected);
    for ((e, _), s) in got.iter().zip(&stored) {
        assert_eq!(e, s);
    }
    service.stop().await;
    r2.close().await.expect("router stops");
}
