//! The service over real Zenoh sessions on loopback.

use std::time::Duration;

use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, batch, publish_fleet};
use fleetdiag_sim::scenario::{FaultSpec, Record, ThrusterRun, paper_fault};
use fleetdiag_testkit::{
    Collected, Service, TIMEOUT, collect, logs_from_env, snapshot, wait_accepted, wait_events,
};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

/// Bad input and stream resets, beside healthy streams.
#[path = "service/input.rs"]
mod input;

fn thruster(vehicle: &str, thruster: &str, faults: Vec<FaultSpec>) -> SimThruster {
    let mut run = ThrusterRun::paper(faults, 1000.0);
    run.epoch_ns = EPOCH_NS;
    SimThruster {
        id: ThrusterId::new(vehicle, thruster).expect("id"),
        run,
    }
}

/// The final (stale) statuses of `vehicle`'s thrusters collected so far,
/// once there are `n` of them or `within` has passed.
async fn wait_finals(
    statuses: &Collected<v1::ThrusterStatus>,
    n: usize,
    vehicle: &str,
    within: Duration,
) -> Vec<v1::ThrusterStatus> {
    let deadline = tokio::time::Instant::now() + within;
    loop {
        let finals: Vec<v1::ThrusterStatus> = snapshot(statuses)
            .into_iter()
            .filter(|s| s.stale && s.vehicle_id == vehicle)
            .collect();
        if finals.len() >= n || tokio::time::Instant::now() > deadline {
            return finals;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn t_s(ns: i64) -> f64 {
    (ns - EPOCH_NS) as f64 * 1e-9
}

fn kind_of(e: &v1::FaultEvent) -> Option<FaultKind> {
    fleetdiag::wire::kind_from_wire(v1::FaultKind::try_from(e.kind).ok()?)
}

/// The estimate of `kind` closest in time to `at_s`.
fn estimate_near(
    estimates: &[v1::EstimateUpdate],
    id: &ThrusterId,
    kind: FaultKind,
    at_s: f64,
) -> f64 {
    let e = estimates
        .iter()
        .filter(|e| e.vehicle_id == id.vehicle && e.thruster_id == id.thruster)
        .min_by(|a, b| {
            (t_s(a.t_ns) - at_s)
                .abs()
                .total_cmp(&(t_s(b.t_ns) - at_s).abs())
        })
        .expect("estimates published");
    assert!(
        (t_s(e.t_ns) - at_s).abs() < 0.2,
        "nearest estimate at {}",
        t_s(e.t_ns)
    );
    match kind {
        FaultKind::Torque => e.torque_nm,
        FaultKind::Resistance => e.resistance_ohm,
        FaultKind::SpeedSensor => e.speed_bias_rad_s,
    }
}

/// The resistance fault lasts to the end: its residual tests are flagged
/// and not released; the healthy thruster's are below their thresholds,
/// and its status gives the interval and the shaft's time constant.
fn assert_test_levels_and_timing(statuses: &[v1::ThrusterStatus], fleet: &[SimThruster]) {
    let status_of = |id: &ThrusterId| {
        statuses
            .iter()
            .find(|s| s.vehicle_id == id.vehicle && s.thruster_id == id.thruster)
            .expect("status")
    };
    let faulty = status_of(&fleet[1].id);
    let flagged: Vec<(f64, f64)> = [
        (faulty.r1_test_level, faulty.r1_release_level),
        (faulty.r2_test_level, faulty.r2_release_level),
    ]
    .into_iter()
    .filter(|(test, _)| *test >= 1.0)
    .collect();
    assert!(
        !flagged.is_empty() && flagged.iter().all(|(_, r)| (0.0..1.0).contains(r)),
        "{faulty:?}"
    );
    let quiet = status_of(&fleet[3].id);
    assert!(
        quiet.r1_test_level < 1.0 && quiet.r2_test_level < 1.0,
        "{quiet:?}"
    );
    assert_eq!((quiet.r1_release_level, quiet.r2_release_level), (0.0, 0.0));
    // The interval against the shaft's time constant, the guarantee's limit.
    let paper = fleetdiag_fdi::ThrusterParams::PAPER;
    let nominal_v = fleetdiag_fdi::BankConfig::default()
        .detection
        .nominal_input_v;
    let (omega, _) = paper.steady_state(nominal_v, 0.0);
    let tau = paper.j / (paper.kv + paper.load_slope(omega, 0.0) + paper.km * paper.kw / paper.rm);
    assert!((quiet.sample_interval_s - 1e-3).abs() < 1e-9, "{quiet:?}");
    assert!(
        (quiet.shaft_time_constant_s - tau).abs() < 1e-9 * tau,
        "{} against {tau}",
        quiet.shaft_time_constant_s
    );
}

/// `id`'s events: one isolation, as `kind`, none before the onset, numbered
/// from 1 without a gap; its estimate near `at` s within 2% of `truth`.
fn assert_isolated_once_and_sized(
    events: &[v1::FaultEvent],
    estimates: &[v1::EstimateUpdate],
    id: &ThrusterId,
    kind: FaultKind,
    at: f64,
    truth: f64,
) {
    let mine: Vec<&v1::FaultEvent> = events
        .iter()
        .filter(|e| e.vehicle_id == id.vehicle && e.thruster_id == id.thruster)
        .collect();
    let isolated: Vec<FaultKind> = mine
        .iter()
        .filter(|e| e.to_state == v1::DiagnosisState::Isolated as i32)
        .filter_map(|e| kind_of(e))
        .collect();
    assert_eq!(isolated, vec![kind], "{id}: events {mine:?}");
    let onset = paper_fault(kind).start_s;
    assert!(
        mine.iter().all(|e| t_s(e.detection_ns) >= onset),
        "{id}: event before onset"
    );
    // Sequence numbers start at 1 and are gapless.
    let seqs: Vec<u64> = mine.iter().map(|e| e.event_sequence).collect();
    assert_eq!(seqs, (1..=seqs.len() as u64).collect::<Vec<_>>(), "{id}");
    assert!(mine.iter().all(|e| e.instance_id == "e2e-faults"));
    let est = estimate_near(estimates, id, kind, at);
    assert!(
        (est - truth).abs() <= 0.02 * truth,
        "{id}: {kind:?} estimate {est} vs {truth}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_fault_is_isolated_and_sized_and_a_healthy_thruster_is_silent() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"e2e-faults\"\nworkers = 2\n",
    )
    .await;
    let consumer = service.peer().await;
    let (_ev, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let (_es, estimates) = collect(&consumer, keys::ALL_ESTIMATES, codec::decode_estimate).await;
    let fleet = vec![
        thruster("auv-1", "t0", vec![paper_fault(FaultKind::Torque)]),
        thruster("auv-1", "t1", vec![paper_fault(FaultKind::Resistance)]),
        thruster("auv-2", "t0", vec![paper_fault(FaultKind::SpeedSensor)]),
        thruster("auv-2", "t1", vec![]),
    ];
    let sim = service.peer().await;
    let report = tokio::time::timeout(TIMEOUT, publish_fleet(&sim, &fleet, 100, None))
        .await
        .expect("in time")
        .expect("published");
    assert_eq!(report.failed, 0);
    let statuses = wait_accepted(&consumer, keys::ALL_STATUS, report.samples).await;
    assert_eq!(
        statuses.iter().map(|s| s.samples_accepted).sum::<u64>(),
        report.samples,
        "loss"
    );
    let events = wait_events(&events, &statuses).await;
    let estimates = snapshot(&estimates);
    assert_test_levels_and_timing(&statuses, &fleet);

    // (thruster, kind, time of a known truth value, the value).
    let checks = [
        (&fleet[0].id, FaultKind::Torque, 5.0, 0.2),
        (&fleet[1].id, FaultKind::Resistance, 11.5, 0.1),
        (&fleet[2].id, FaultKind::SpeedSensor, 7.0, 0.2),
    ];
    for (id, kind, at, truth) in checks {
        assert_isolated_once_and_sized(&events, &estimates, id, kind, at, truth);
    }
    // The speed-sensor step's size, once converged, is published once.
    let sensor = &fleet[2].id;
    let converged: Vec<&v1::EstimateUpdate> = estimates
        .iter()
        .filter(|e| {
            e.converged && e.vehicle_id == sensor.vehicle && e.thruster_id == sensor.thruster
        })
        .collect();
    assert_eq!(converged.len(), 1, "{converged:?}");
    let c = converged[0];
    assert!((c.speed_bias_rad_s - 0.2).abs() <= 0.02, "{c:?}");
    assert!(
        c.speed_bias_std_error_rad_s > 0.0 && c.speed_bias_std_error_rad_s <= 0.02,
        "{c:?}"
    );
    assert_eq!(c.kind, v1::FaultKind::SpeedSensor as i32);
    let healthy = &fleet[3].id;
    assert!(
        !events
            .iter()
            .any(|e| e.vehicle_id == healthy.vehicle && e.thruster_id == healthy.thruster),
        "healthy thruster raised an event"
    );
    let report = service.stop().await;
    assert!(report.drained);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_queries_answer_with_wildcards() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(dir.path(), "[service]\ninstance_id = \"e2e-status\"\n").await;
    let session = service.peer().await;
    let mut fleet = Vec::new();
    for v in ["auv-7", "auv-8"] {
        for t in ["t0", "t1", "t2"] {
            let mut th = thruster(v, t, vec![]);
            th.run.duration_s = 0.5;
            fleet.push(th);
        }
    }
    let report = publish_fleet(&session, &fleet, 100, None)
        .await
        .expect("published");
    wait_accepted(&session, keys::ALL_STATUS, report.samples).await;
    let q = |sel: &'static str| {
        let s = session.clone();
        async move {
            fleetdiag::watch::query_status(&s, sel)
                .await
                .expect("query")
        }
    };
    let auv7 = q("diag/auv-7/thruster/*/status").await;
    assert_eq!(
        auv7.iter()
            .map(|s| (s.vehicle_id.as_str(), s.thruster_id.as_str()))
            .collect::<Vec<_>>(),
        [("auv-7", "t0"), ("auv-7", "t1"), ("auv-7", "t2")]
    );
    let t0s = q("diag/*/thruster/t0/status").await;
    assert_eq!(
        t0s.iter()
            .map(|s| s.vehicle_id.as_str())
            .collect::<Vec<_>>(),
        ["auv-7", "auv-8"]
    );
    let one = q("diag/auv-8/thruster/t2/status").await;
    assert_eq!(one.len(), 1);
    assert_eq!(one[0].samples_accepted, report.samples / 6);
    assert_eq!(one[0].state, v1::DiagnosisState::Healthy as i32);
    assert!(!one[0].stale && one[0].rejected.is_empty());
    assert!(q("diag/auv-9/thruster/*/status").await.is_empty());
    assert_eq!(q("diag/**").await.len(), 6);
    service.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_bank_is_retired_with_a_final_stale_status() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"e2e-idle\"\nidle_timeout_s = 0.5\n",
    )
    .await;
    let session = service.peer().await;
    let (_st, finals) = collect(&session, keys::ALL_STATUS, codec::decode_status).await;
    let mut th = thruster("auv-3", "t4", vec![]);
    th.run.duration_s = 0.2;
    let report = publish_fleet(&session, std::slice::from_ref(&th), 50, None)
        .await
        .expect("published");
    let live = wait_accepted(&session, &th.id.status_key(), report.samples).await;
    assert_eq!(live.len(), 1);
    assert!(!live[0].stale);
    // Final statuses only: the gateway's presence also went (publish_fleet
    // withdrew its token), which puts an offline, not a stale, status.
    let stale = |c: &Collected<v1::ThrusterStatus>| -> Vec<v1::ThrusterStatus> {
        snapshot(c).into_iter().filter(|s| s.stale).collect()
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while stale(&finals).is_empty() && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let finals = stale(&finals);
    assert_eq!(finals.len(), 1, "{finals:?}");
    assert!(finals[0].stale);
    assert_eq!(finals[0].samples_accepted, report.samples);
    assert!(
        fleetdiag::watch::query_status(&session, keys::ALL_STATUS)
            .await
            .expect("q")
            .is_empty()
    );
    service.stop().await;
}

/// Streams beyond the budget of declared measurement keys, and streams
/// whose bank was retired (its key undeclared) and made anew, are served
/// like any other.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_are_served_alike_with_and_without_a_declared_key() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start_with_zenoh(
        dir.path(),
        "declared_streams = 1",
        "[service]\ninstance_id = \"e2e-declared\"\nworkers = 1\nidle_timeout_s = 0.5\n",
    )
    .await;
    let session = service.peer().await;
    let (_st, statuses) = collect(&session, keys::ALL_STATUS, codec::decode_status).await;
    for round in 0..3 {
        let fleet: Vec<SimThruster> = (0..3)
            .map(|i| {
                let mut t = thruster("auv-8", &format!("t{i}"), vec![]);
                t.run.duration_s = 0.3;
                t
            })
            .collect();
        let report = publish_fleet(&session, &fleet, 50, None)
            .await
            .expect("published");
        let live = wait_accepted(&session, "diag/auv-8/thruster/*/status", report.samples).await;
        assert_eq!(live.len(), 3, "round {round}: {live:?}");
        assert_eq!(
            live.iter().map(|s| s.samples_accepted).sum::<u64>(),
            report.samples,
            "round {round}"
        );
        // Retired: one final status per thruster per round, each with
        // exactly its own samples.
        let finals = wait_finals(&statuses, 3 * (round + 1), "auv-8", Duration::from_secs(5)).await;
        assert_eq!(finals.len(), 3 * (round + 1), "round {round}");
        assert!(
            finals[3 * round..]
                .iter()
                .all(|s| s.samples_accepted == report.samples / 3),
            "round {round}: {finals:?}"
        );
    }
    service.stop().await;
}

/// A worker over its share undeclares the keys of streams that are
/// running. Here 64 streams, as fast as the publisher paces them (up to
/// 1,000 batches/s each), have their keys undeclared about 15 times (a 65th
/// stream comes, bursts and retires, and the 64 are declared again once it
/// has gone): no batch may be lost. When the worker dropped the keys
/// itself, zenoh dropped a batch routed with a key's id in between
/// ("Received Data for unknown expr_id"): 3 batches in 48 such rounds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn undeclaring_the_keys_of_running_streams_loses_nothing() {
    const STREAMS: usize = 64;
    logs_from_env();
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start_with_zenoh(
        dir.path(),
        &format!("declared_streams = {STREAMS}"),
        "[service]\ninstance_id = \"e2e-undeclare\"\nworkers = 1\nidle_timeout_s = 0.4\nmax_thrusters_per_vehicle = 100\n",
    )
    .await;
    let residents = service.peer().await;
    let (_st, statuses) = collect(&residents, keys::ALL_STATUS, codec::decode_status).await;
    let visitors = service.peer().await;
    // 60 s of samples at up to 10× real time (the publisher sets the pace,
    // ~25 s here), batches of 10.
    let fleet: Vec<SimThruster> = (0..STREAMS)
        .map(|i| {
            let mut t = thruster("auv-r", &format!("t{i}"), vec![]);
            t.run.duration_s = 60.0;
            t
        })
        .collect();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let visiting = {
        let done = done.clone();
        tokio::spawn(async move {
            let mut rounds = 0;
            // Let the residents' keys be declared first.
            tokio::time::sleep(Duration::from_millis(1500)).await;
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                let mut t = thruster("auv-v", &format!("t{rounds}"), vec![]);
                t.run.duration_s = 0.2;
                publish_fleet(&visitors, std::slice::from_ref(&t), 10, None)
                    .await
                    .expect("published");
                rounds += 1;
                tokio::time::sleep(Duration::from_millis(1200)).await;
            }
            rounds
        })
    };
    let report = publish_fleet(&residents, &fleet, 10, Some(10.0))
        .await
        .expect("published");
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let rounds = visiting.await.expect("visitors");
    assert!(rounds >= 5, "only {rounds} visits by a 65th stream");
    let finals = wait_finals(&statuses, STREAMS, "auv-r", TIMEOUT).await;
    assert_eq!(finals.len(), STREAMS);
    assert_eq!(
        finals.iter().map(|s| s.samples_accepted).sum::<u64>(),
        report.samples,
        "{rounds} rounds; {report:?}"
    );
    service.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_the_queues_and_publishes_final_statuses() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"e2e-stop\"\nworkers = 1\n",
    )
    .await;
    let consumer = service.peer().await;
    let (_st, finals) = collect(&consumer, keys::ALL_STATUS, codec::decode_status).await;
    let fleet: Vec<SimThruster> = (0..8)
        .map(|i| {
            let mut t = thruster("auv-5", &format!("t{i}"), vec![]);
            t.run.duration_s = 2.0;
            t
        })
        .collect();
    let sim = service.peer().await;
    let report = publish_fleet(&sim, &fleet, 100, None)
        .await
        .expect("published");
    // Stop as soon as the last batch is on its way: what was queued must
    // still be processed and counted.
    tokio::time::sleep(Duration::from_millis(100)).await;
    let run = service.stop().await;
    assert!(run.drained);
    // Final statuses only: the gateway's presence also went (publish_fleet
    // withdrew its token), which puts offline, not stale, statuses.
    let finals = fleetdiag_testkit::poll_until_async(TIMEOUT, || async {
        let stale: Vec<v1::ThrusterStatus> =
            snapshot(&finals).into_iter().filter(|s| s.stale).collect();
        (stale.len() >= fleet.len()).then_some(stale)
    })
    .await
    .expect("final statuses");
    assert_eq!(finals.len(), fleet.len(), "one final status per bank");
    assert_eq!(
        finals.iter().map(|s| s.samples_accepted).sum::<u64>(),
        report.samples
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_announced_model_is_used_for_its_thruster() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(dir.path(), "[service]\ninstance_id = \"e2e-model\"\n").await;
    let session = service.peer().await;
    let (_ev, events) = collect(&session, keys::ALL_EVENTS, codec::decode_event).await;
    // A thruster far from the paper's: without its model the bank would
    // see a huge mismatch from the first sample.
    let params = fleetdiag_sim::scenario::small_thruster();
    let mut th = thruster(
        "rov-1",
        "port",
        vec![FaultSpec::step(FaultKind::Torque, 0.1, 3.0, Some(5.0))],
    );
    th.run.params = params;
    th.run.duration_s = 6.0;
    let announcement = fleetdiag::wire::model_to_wire(&th.id, &params, None);
    session
        .put(th.id.model_key(), codec::encode(&announcement))
        .await
        .expect("put model");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let report = publish_fleet(&session, std::slice::from_ref(&th), 100, None)
        .await
        .expect("published");
    let statuses = wait_accepted(&session, &th.id.status_key(), report.samples).await;
    let evs = wait_events(&events, &statuses).await;
    let isolated: Vec<Option<FaultKind>> = evs
        .iter()
        .filter(|e| e.to_state == v1::DiagnosisState::Isolated as i32)
        .map(kind_of)
        .collect();
    assert_eq!(isolated, vec![Some(FaultKind::Torque)], "{evs:?}");
    assert!(
        evs.iter().all(|e| t_s(e.detection_ns) >= 3.0),
        "declared before onset: {evs:?}"
    );
    service.stop().await;
}
