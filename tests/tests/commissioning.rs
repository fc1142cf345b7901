//! Commissioning over the wire: a thruster off its datasheet is commissioned
//! (events, `Baseline` on its key, the status), a restarted service resumes
//! on the stored baseline without commissioning again, and an operator's
//! query on the commission key starts it over.

use std::time::Duration;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{Noise, ThrusterRun};
use fleetdiag_testkit::{
    Collected, Service, TIMEOUT, collect, logs_from_env, recommission, snapshot, wait_accepted,
};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

/// The paper's thruster with its Rm 5 % above the datasheet the service
/// knows, light noise, `seconds` from `offset_s` on.
fn off_datasheet(id: &ThrusterId, offset_s: f64, seconds: f64) -> SimThruster {
    let mut run = ThrusterRun::paper(vec![], 1000.0);
    run.params.rm *= 1.05;
    run.noise = Noise::LIGHT;
    run.seed = 3;
    run.duration_s = seconds;
    run.epoch_ns = EPOCH_NS + (offset_s * 1e9) as i64;
    SimThruster {
        id: id.clone(),
        run,
    }
}

const CONFIG: &str = "[service]\ninstance_id = \"e2e-commission\"\nworkers = 1\n\n\
                      [store]\npath = \"events.redb\"\n\n[commissioning]\ncommission = \"auto\"\n";

/// Waits until a collected baseline satisfies `done`.
async fn wait_baseline(
    baselines: &Collected<v1::Baseline>,
    done: impl Fn(&v1::Baseline) -> bool,
) -> v1::Baseline {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        if let Some(b) = snapshot(baselines).into_iter().find(|b| done(b)) {
            return b;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "no such baseline: {:?}",
            snapshot(baselines).last()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn commissioned(b: &v1::Baseline) -> bool {
    b.state == v1::BaselineState::Commissioned as i32
}

fn learned_rm(b: &v1::Baseline) -> &v1::LearnedParameter {
    b.parameters
        .iter()
        .find(|p| p.name == "rm_ohm")
        .expect("rm is reported")
}

/// A fresh service commissions `id` on 14 s of data from a plant whose Rm
/// is `plant_rm`: progress on the way, Rm learned within 1%, healthy after,
/// and only the two commissioning events. Returns the learned Rm, Ω.
async fn commission_on_fresh_data(dir: &std::path::Path, id: &ThrusterId, plant_rm: f64) -> f64 {
    let service = Service::start(dir, CONFIG).await;
    let consumer = service.peer().await;
    let (_b, baselines) = collect(&consumer, keys::ALL_BASELINES, codec::decode_baseline).await;
    let (_e, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let sim = service.peer().await;
    let report = tokio::time::timeout(
        TIMEOUT,
        publish_fleet(&sim, &[off_datasheet(id, 0.0, 14.0)], 100, None),
    )
    .await
    .expect("in time")
    .expect("published");
    wait_accepted(&consumer, keys::ALL_STATUS, report.samples).await;
    let learned = wait_baseline(&baselines, commissioned).await;
    let rm = learned_rm(&learned);
    assert!(rm.determined && !rm.beyond_tolerance, "{rm:?}");
    assert!((rm.learned - plant_rm).abs() < 0.01 * plant_rm, "{rm:?}");
    assert!((rm.deviation - 0.05).abs() < 0.01, "{rm:?}");
    assert_eq!(rm.in_use, rm.learned);
    assert!(
        learned
            .commissioned
            .as_ref()
            .is_some_and(|m| m.rm_ohm == rm.learned)
    );
    // Progress was reported on the way.
    assert!(snapshot(&baselines).iter().any(|b| {
        b.state == v1::BaselineState::Commissioning as i32 && b.progress > 0.0 && b.progress < 1.0
    }));
    let statuses = fleetdiag::watch::query_status(&consumer, &id.status_key())
        .await
        .expect("status");
    let status = statuses.first().expect("a status");
    assert_eq!(status.state, v1::DiagnosisState::Healthy as i32);
    assert!(status.baseline.as_ref().is_some_and(commissioned));
    // The events: into commissioning, out of it, and nothing else.
    let states: Vec<(i32, i32)> = snapshot(&events)
        .iter()
        .map(|e| (e.from_state, e.to_state))
        .collect();
    use v1::DiagnosisState::{Commissioning, Healthy};
    assert_eq!(
        states,
        vec![
            (Healthy as i32, Commissioning as i32),
            (Commissioning as i32, Healthy as i32)
        ]
    );
    drop(sim);
    drop(consumer);
    service.stop().await;

    rm.learned
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_thruster_is_commissioned_restored_from_the_store_and_recommissioned_on_request() {
    logs_from_env();
    let dir = tempfile::tempdir().expect("dir");
    let id = ThrusterId::new("auv-1", "t0").expect("id");
    let plant_rm = fleetdiag_fdi::ThrusterParams::PAPER.rm * 1.05;

    // 1. Commissioning on 14 s of data.
    let learned_rm_ohm = commission_on_fresh_data(dir.path(), &id, plant_rm).await;

    // 2. A restart resumes on the stored baseline: no commissioning.
    let service = Service::start(dir.path(), CONFIG).await;
    let consumer = service.peer().await;
    let (_e, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let sim = service.peer().await;
    let report = tokio::time::timeout(
        TIMEOUT,
        publish_fleet(&sim, &[off_datasheet(&id, 20.0, 3.0)], 100, None),
    )
    .await
    .expect("in time")
    .expect("published");
    let statuses = wait_accepted(&consumer, &id.status_key(), report.samples).await;
    let status = statuses.first().expect("a status");
    assert_eq!(status.state, v1::DiagnosisState::Healthy as i32);
    let restored = status.baseline.as_ref().expect("baseline");
    assert!(commissioned(restored), "{restored:?}");
    assert_eq!(learned_rm(restored).learned, learned_rm_ohm);
    assert!(snapshot(&events).is_empty(), "{:?}", snapshot(&events));

    // 3. An operator's query starts commissioning over.
    let restarted = recommission(&consumer, &id.commission_key(), TIMEOUT)
        .await
        .expect("answered");
    assert_eq!(restarted.state, v1::BaselineState::Commissioning as i32);
    assert_eq!(restarted.progress, 0.0);
    let report2 = tokio::time::timeout(
        TIMEOUT,
        publish_fleet(&sim, &[off_datasheet(&id, 30.0, 1.0)], 100, None),
    )
    .await
    .expect("in time")
    .expect("published");
    let statuses = wait_accepted(
        &consumer,
        &id.status_key(),
        report.samples + report2.samples,
    )
    .await;
    let status = statuses.first().expect("a status");
    assert_eq!(
        status.samples_accepted,
        report.samples + report2.samples,
        "{status:?}"
    );
    assert_eq!(status.state, v1::DiagnosisState::Commissioning as i32);
    service.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unchanged_model_announced_again_keeps_the_baseline_and_a_changed_one_commissions_anew()
{
    logs_from_env();
    let dir = tempfile::tempdir().expect("dir");
    let id = ThrusterId::new("auv-2", "t0").expect("id");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"e2e-announce\"\nworkers = 1\n\n[commissioning]\ncommission = \"auto\"\n",
    )
    .await;
    let session = service.peer().await;
    let (_b, baselines) = collect(&session, keys::ALL_BASELINES, codec::decode_baseline).await;
    let (_e, events) = collect(&session, keys::ALL_EVENTS, codec::decode_event).await;
    let datasheet = fleetdiag_fdi::ThrusterParams::PAPER;
    let announce = |params: fleetdiag_fdi::ThrusterParams| {
        let session = session.clone();
        let id = id.clone();
        async move {
            let model = fleetdiag::wire::model_to_wire(&id, &params, None);
            session
                .put(id.model_key(), codec::encode(&model))
                .await
                .expect("put model");
        }
    };
    announce(datasheet).await;
    let mut sent = publish_fleet(&session, &[off_datasheet(&id, 0.0, 14.0)], 100, None)
        .await
        .expect("published")
        .samples;
    let first = wait_accepted(&session, &id.status_key(), sent).await;
    let first_hash = first.first().expect("status").model_hash.clone();
    assert_eq!(first_hash.len(), 16, "{first_hash:?}");
    assert_eq!(
        first[0].model_source,
        v1::ModelSource::Announced as i32,
        "{:?}",
        first[0]
    );
    wait_baseline(&baselines, commissioned).await;

    // The same model again (gateways re-announce it periodically).
    announce(datasheet).await;
    sent += publish_fleet(&session, &[off_datasheet(&id, 20.0, 1.0)], 100, None)
        .await
        .expect("published")
        .samples;
    let statuses = wait_accepted(&session, &id.status_key(), sent).await;
    let status = statuses.first().expect("status");
    assert_eq!(status.samples_accepted, sent, "the bank was replaced");
    assert!(status.baseline.as_ref().is_some_and(commissioned));
    assert_eq!(status.model_hash, first_hash);
    assert!(!snapshot(&events).iter().any(|e| e.model_changed));
    let into_commissioning = |events: &[v1::FaultEvent]| {
        events
            .iter()
            .filter(|e| e.to_state == v1::DiagnosisState::Commissioning as i32)
            .count()
    };
    assert_eq!(into_commissioning(&snapshot(&events)), 1);

    // Another model: a new bank, which commissions on it.
    let changed = fleetdiag_fdi::ThrusterParams {
        rm: datasheet.rm * 1.02,
        ..datasheet
    };
    announce(changed).await;
    let more = publish_fleet(&session, &[off_datasheet(&id, 30.0, 1.0)], 100, None)
        .await
        .expect("published")
        .samples;
    let statuses = wait_accepted(&session, &id.status_key(), more).await;
    let status = statuses.first().expect("status");
    assert_eq!(status.state, v1::DiagnosisState::Commissioning as i32);
    let b = status.baseline.as_ref().expect("baseline");
    assert_eq!(b.datasheet.as_ref().map(|d| d.rm_ohm), Some(changed.rm));
    assert_eq!(into_commissioning(&snapshot(&events)), 2);
    assert_ne!(status.model_hash, first_hash);
    // One event says why the episode ended, and the numbering goes on.
    let all = snapshot(&events);
    let changed_events: Vec<&v1::FaultEvent> = all.iter().filter(|e| e.model_changed).collect();
    assert_eq!(changed_events.len(), 1, "{all:?}");
    assert_eq!(
        changed_events[0].to_state,
        v1::DiagnosisState::Healthy as i32
    );
    let sequences: Vec<u64> = all.iter().map(|e| e.event_sequence).collect();
    assert_eq!(sequences, (1..=all.len() as u64).collect::<Vec<_>>());
    service.stop().await;
}
