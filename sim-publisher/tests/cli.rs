//! The `fleetdiag-sim` binary: `run` publishing over real Zenoh, `score`
//! gating on a recording.

use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys;
use fleetdiag_proto::v1;
use fleetdiag_sim::fleet::Scenario;
use fleetdiag_sim::truth::ground_truth;
use fleetdiag_testkit::loopback;

fn endpoint() -> String {
    loopback::endpoint().expect("free port")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_publishes_every_batch_and_the_ground_truth() {
    let endpoint = endpoint();
    let c = loopback::config("peer", Some(&endpoint), None).expect("config");
    let session = zenoh::open(c).await.expect("open");
    let batches: Arc<Mutex<Vec<v1::MeasurementBatch>>> = Arc::default();
    let truths: Arc<Mutex<Vec<v1::GroundTruth>>> = Arc::default();
    let b = batches.clone();
    let _m = session
        .declare_subscriber(keys::ALL_MEASUREMENTS)
        .callback(move |s| {
            if let Ok(x) = codec::decode_batch(&s.payload().to_bytes()) {
                b.lock().unwrap_or_else(|p| p.into_inner()).push(x);
            }
        })
        .await
        .expect("sub");
    let t = truths.clone();
    let _t = session
        .declare_subscriber(keys::ALL_TRUTH)
        .callback(move |s| {
            if let Ok(x) = codec::decode_truth(&s.payload().to_bytes()) {
                t.lock().unwrap_or_else(|p| p.into_inner()).push(x);
            }
        })
        .await
        .expect("sub");
    let out = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_fleetdiag-sim"))
            .args([
                "run",
                "--scenario",
                "paper",
                "--vehicles",
                "2",
                "--thrusters",
                "3",
                "--duration",
                "2s",
                "--rate-hz",
                "500",
                "--batch",
                "50",
                "--max-rate",
                "--mode",
                "peer",
                "--connect",
                &endpoint,
            ])
            .output()
            .expect("runs")
    })
    .await
    .expect("joined");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 6 thrusters × 1001 samples in batches of 50: 21 batches each.
    let batches = fleetdiag_testkit::wait_len(&batches, 6 * 21).await;
    assert_eq!(batches.len(), 6 * 21, "{stdout}");
    assert!(batches.iter().all(|b| b.t_ns.len() <= 50));
    assert_eq!(
        batches.iter().map(|b| b.t_ns.len()).sum::<usize>(),
        6 * 1001
    );
    assert!(
        stdout.contains("sent 6006 samples in 126 batches"),
        "{stdout}"
    );
    let truths = truths.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let faulty: Vec<&v1::GroundTruth> = truths.iter().filter(|t| !t.faults.is_empty()).collect();
    assert!(truths.len() >= 6, "one truth per thruster");
    assert!(
        faulty
            .iter()
            .any(|t| t.vehicle_id == "auv-1" && t.thruster_id == "t1")
    );
    session.close().await.expect("close");
}

#[test]
fn score_gates_on_a_recording_and_writes_json() {
    let dir = tempfile::tempdir().expect("dir");
    let s = Scenario::paper(1, 2);
    let fleet = s.thrusters().expect("fleet");
    let at = |t: f64| s.epoch_ns + (t * 1e9) as i64;
    let event = |t: f64, to: v1::DiagnosisState, kind: v1::FaultKind| v1::FaultEvent {
        vehicle_id: "auv-1".into(),
        thruster_id: "t1".into(),
        detection_ns: at(t),
        to_state: to as i32,
        kind: kind as i32,
        ..Default::default()
    };
    let good = v1::Recording {
        truths: fleet.iter().map(ground_truth).collect(),
        events: vec![
            event(3.1, v1::DiagnosisState::Detected, v1::FaultKind::None),
            event(3.2, v1::DiagnosisState::Isolated, v1::FaultKind::Torque),
            event(7.4, v1::DiagnosisState::Cleared, v1::FaultKind::None),
        ],
        estimates: Vec::new(),
    };
    let path = dir.path().join("good.pb");
    std::fs::write(&path, codec::encode(&good)).expect("write");
    let json = dir.path().join("report.json");
    let sim = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_fleetdiag-sim"))
            .args(args)
            .output()
            .expect("runs")
    };
    let ok = sim(&[
        "score",
        "--input",
        path.to_str().expect("p"),
        "--json",
        json.to_str().expect("p"),
        "--min-isolation",
        "1.0",
        "--max-false-alarms",
        "0",
    ]);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("valid json");
    assert_eq!(report["isolation_rate"], 1.0);
    assert_eq!(report["faults"][0]["kind"], "torque");

    let mut bad = good.clone();
    bad.events.push(event(
        1.0,
        v1::DiagnosisState::Detected,
        v1::FaultKind::None,
    ));
    std::fs::write(&path, codec::encode(&bad)).expect("write");
    let fails = sim(&[
        "score",
        "--input",
        path.to_str().expect("p"),
        "--max-false-alarms",
        "0",
    ]);
    assert!(!fails.status.success(), "a false alarm must fail the gate");
    assert!(String::from_utf8_lossy(&fails.stderr).contains("1 false alarms > 0"));
    // Without gates the same recording passes.
    assert!(
        sim(&["score", "--input", path.to_str().expect("p")])
            .status
            .success()
    );
}

async fn router(
    endpoint: &str,
    batches: Arc<Mutex<u64>>,
) -> (zenoh::Session, zenoh::pubsub::Subscriber<()>) {
    let c = loopback::config("router", Some(endpoint), None).expect("config");
    let session = zenoh::open(c).await.expect("router opens");
    let sub = session
        .declare_subscriber(keys::ALL_MEASUREMENTS)
        .callback(move |s| {
            if codec::decode_batch(&s.payload().to_bytes()).is_ok() {
                *batches.lock().unwrap_or_else(|p| p.into_inner()) += 1;
            }
        })
        .await
        .expect("sub");
    (session, sub)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_survives_a_router_restart_and_counts_what_it_could_not_deliver() {
    let endpoint = endpoint();
    let before: Arc<Mutex<u64>> = Arc::default();
    let after: Arc<Mutex<u64>> = Arc::default();
    let (r1, s1) = router(&endpoint, before.clone()).await;
    let ep = endpoint.clone();
    let sim = tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_fleetdiag-sim"))
            .args([
                "run",
                "--scenario",
                "paper",
                "--vehicles",
                "1",
                "--thrusters",
                "2",
                "--duration",
                "7s",
                "--rate-hz",
                "200",
                "--batch",
                "20",
                "--mode",
                "client",
                "--connect",
                &ep,
            ])
            .output()
            .expect("runs")
    });
    tokio::time::sleep(Duration::from_secs(2)).await;
    drop(s1);
    r1.close().await.expect("router stops");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (r2, _s2) = router(&endpoint, after.clone()).await;
    let out = sim.await.expect("joined");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (b, a) = (*before.lock().expect("lock"), *after.lock().expect("lock"));
    // 2 thrusters × 10 batches/s: some before the outage, some after the restart.
    assert!(b > 10, "before the restart: {b}");
    assert!(a > 10, "after the restart: {a} ({stdout})");
    let unmatched: u64 = stdout
        .split(", ")
        .find_map(|part| {
            part.trim()
                .strip_suffix(" put with no subscriber")
                .and_then(|n| n.trim().parse().ok())
        })
        .expect("summary line");
    println!("router restart: {b} batches before, {a} after, {unmatched} put unmatched; {stdout}");
    assert!(unmatched > 0, "the outage was not counted: {stdout}");
    assert!(
        b + a + unmatched >= 2 * 71 - 4,
        "delivered {b} + {a}, unmatched {unmatched}: {stdout}"
    );
    r2.close().await.expect("close");
}

#[test]
fn demo_runs_the_whole_product_and_exits_zero() {
    let out = Command::new(env!("CARGO_BIN_EXE_fleetdiag-sim"))
        .args(["demo"])
        .output()
        .expect("demo runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(
            "12 thrusters, 3 faults: detected 100%, isolated correctly 100%, 0 false alarms"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("detected → isolated     torque"),
        "{stdout}"
    );
}
