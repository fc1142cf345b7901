//! Bad input on one stream (garbage, NaN, repeats, gaps, time going
//! backwards, a wrong id, a bad key) and streams that reset (a restarted
//! gateway, a clock set back), beside healthy streams.

use super::*;

fn records(run: &ThrusterRun, n: usize) -> Vec<Record> {
    run.sampler().take(n).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_counted_by_reason_and_does_not_disturb_other_thrusters() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"e2e-bad\"\nworkers = 1\n",
    )
    .await;
    let session = service.peer().await;
    let (_ev, events) = collect(&session, keys::ALL_EVENTS, codec::decode_event).await;
    let bad = ThrusterId::new("auv-1", "t0").expect("id");
    let key = bad.measurements_key();
    let run = thruster("auv-1", "t0", vec![]).run;
    let recs = records(&run, 1000);
    let put = |k: String, payload: Vec<u8>| {
        let s = session.clone();
        async move { s.put(k, payload).await.expect("put") }
    };
    // Garbage bytes, a ragged batch, an empty batch.
    put(key.clone(), vec![0xff, 0x13, 0x37, 0x00, 0x42]).await;
    let mut ragged = batch(&bad, 0, &recs[0..10]);
    ragged.current_a.pop();
    put(key.clone(), codec::encode(&ragged)).await;
    put(key.clone(), codec::encode(&batch(&bad, 0, &[]))).await;
    // Good batch 0, batch 1 with 3 NaN samples, batch 1 again (repeat),
    // then batch 4 (2 missing), then batch 5 with time going backwards.
    put(key.clone(), codec::encode(&batch(&bad, 0, &recs[0..100]))).await;
    let mut nan = batch(&bad, 1, &recs[100..200]);
    nan.omega_rad_s[5] = f64::NAN;
    nan.current_a[6] = f64::INFINITY;
    nan.eta_m_s[7] = f64::NAN;
    put(key.clone(), codec::encode(&nan)).await;
    put(key.clone(), codec::encode(&batch(&bad, 1, &recs[100..200]))).await;
    put(key.clone(), codec::encode(&batch(&bad, 4, &recs[400..500]))).await;
    put(key.clone(), codec::encode(&batch(&bad, 5, &recs[300..310]))).await;
    // A batch whose payload claims another vehicle, and keys that do not parse.
    put(
        key.clone(),
        codec::encode(&batch(
            &ThrusterId::new("auv-2", "t0").expect("id"),
            6,
            &recs[500..600],
        )),
    )
    .await;
    put(
        "fleet/auv~1/thruster/t0/measurements".into(),
        codec::encode(&batch(&bad, 0, &recs[0..10])),
    )
    .await;

    // Meanwhile a healthy neighbour with a torque fault on the same worker.
    let good = thruster("auv-1", "t1", vec![paper_fault(FaultKind::Torque)]);
    let report = publish_fleet(&session, std::slice::from_ref(&good), 100, None)
        .await
        .expect("published");
    let statuses = wait_accepted(&session, &good.id.status_key(), report.samples).await;
    assert_eq!(statuses.len(), 1);
    assert_eq!(statuses[0].samples_accepted, report.samples);
    assert!(
        statuses[0].rejected.is_empty(),
        "{:?}",
        statuses[0].rejected
    );
    let kinds: Vec<Option<FaultKind>> = wait_events(&events, &statuses)
        .await
        .iter()
        .filter(|e| e.thruster_id == "t1" && e.to_state == v1::DiagnosisState::Isolated as i32)
        .map(kind_of)
        .collect();
    assert_eq!(kinds, vec![Some(FaultKind::Torque)], "neighbour disturbed");
    assert!(
        snapshot(&events).iter().all(|e| e.thruster_id != "t0"),
        "bad input raised an event"
    );

    let st = fleetdiag::watch::query_status(&session, &bad.status_key())
        .await
        .expect("query");
    assert_eq!(st.len(), 1);
    let count = |reason: &str| fleetdiag::watch::rejected(&st[0], reason);
    assert_eq!(count("undecodable"), 1);
    assert_eq!(count("ragged_columns"), 1);
    assert_eq!(count("batch_size"), 1);
    assert_eq!(count("non_finite"), 3);
    assert_eq!(count("sequence_repeat"), 1);
    assert_eq!(count("sequence_gap"), 2);
    assert_eq!(count("time_went_backwards"), 10);
    assert_eq!(count("id_mismatch"), 1);
    // 100 + 97 + 100 accepted.
    assert_eq!(st[0].samples_accepted, 297);
    assert!(
        fleetdiag::watch::query_status(&session, "diag/**")
            .await
            .expect("q")
            .len()
            == 2,
        "bad key made a bank"
    );
    service.stop().await;
}

/// A gateway that restarts numbers its batches from 0 again, and a vehicle
/// whose clock is set back sends older sample times: both streams are
/// followed (a stream reset), not locked out as repeats or as time going
/// backwards.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_gateway_and_a_clock_set_back_are_followed_not_locked_out() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(dir.path(), "[service]\ninstance_id = \"e2e-resets\"\n").await;
    let session = service.peer().await;
    let run = |epoch_ns: i64| {
        let mut t = thruster("auv-5", "t0", vec![]);
        t.run.epoch_ns = epoch_ns;
        t.run.duration_s = 1.0;
        t
    };
    let status = |expected: u64| {
        let session = &session;
        async move {
            wait_accepted(session, "diag/auv-5/thruster/t0/status", expected)
                .await
                .into_iter()
                .next()
                .expect("status")
        }
    };
    let rejected = fleetdiag::watch::rejected;
    // First life of the gateway.
    let first = publish_fleet(&session, &[run(EPOCH_NS)], 100, None)
        .await
        .expect("published");
    let s = status(first.samples).await;
    assert_eq!((s.samples_accepted, s.stream_resets), (first.samples, 0));
    // Restarted: batch numbers from 0 again, samples newer. All accepted.
    let second = publish_fleet(&session, &[run(EPOCH_NS + 10_000_000_000)], 100, None)
        .await
        .expect("published");
    let s = status(first.samples + second.samples).await;
    assert_eq!(s.samples_accepted, first.samples + second.samples, "{s:?}");
    assert_eq!(s.stream_resets, 1);
    assert_eq!(rejected(&s, "sequence_repeat"), 0);
    // Restarted again with its clock set back by an hour: numbered from 0
    // and older, the first 3 batches are rejected as repeats, then the
    // stream is followed.
    let third = publish_fleet(&session, &[run(EPOCH_NS - 3_600_000_000_000)], 100, None)
        .await
        .expect("published");
    let expected = first.samples + second.samples + third.samples - 300;
    let s = status(expected).await;
    assert_eq!(s.samples_accepted, expected, "{s:?}");
    assert_eq!(s.stream_resets, 2, "{s:?}");
    assert_eq!(rejected(&s, "sequence_repeat"), 3);
    let events = fleetdiag::watch::query_history(&session, "diag/auv-5/thruster/t0/history")
        .await
        .expect("history");
    assert!(events.is_empty(), "no false fault from a reset: {events:?}");
    service.stop().await;
}
