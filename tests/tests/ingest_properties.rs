//! Issue 6, item 4, at the ingest path: proptest-generated payloads —
//! arbitrary bytes, and batches with NaN, ±Inf, huge values, zero, negative
//! and huge time steps, duplicated and reversed timestamps, wrong sizes,
//! contradicting ids and wild sequence numbers — published over real Zenoh
//! to a running service. The service never falls over, no non-finite number
//! reaches an event, every undecodable payload is counted as such, and
//! afterwards valid data on every thruster is accepted in full with no
//! false fault (nothing corrupted a bank, or a neighbour).

use std::time::Duration;

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::ThrusterRun;
use fleetdiag_testkit::{Service, collect, snapshot, wait_accepted, wait_events};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::TestRunner;
use prost::Message;

const CASES: usize = 512;
const THRUSTERS: usize = 4;
const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

#[derive(Debug, Clone)]
enum Payload {
    Bytes(Vec<u8>),
    Batch((v1::MeasurementBatch, Option<u64>)),
}

fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => -50.0f64..50.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => any::<f64>(),
        1 => Just(1e300),
    ]
}

fn time_step_ns() -> impl Strategy<Value = i64> {
    prop_oneof![
        6 => Just(1_000_000i64),
        1 => Just(0i64),
        1 => -5_000_000i64..0,
        1 => 1i64..1_000,
        1 => Just(3_600_000_000_000i64),
        1 => 100_000i64..50_000_000,
    ]
}

/// A batch whose sample times start at 0 (shifted onto the thruster's
/// timeline when published) and whose sequence is `None` for "the next one".
fn batch() -> impl Strategy<Value = (v1::MeasurementBatch, Option<u64>)> {
    // Mostly plausible (but inconsistent: residuals jump, faults get
    // declared), sometimes wild.
    let plausible = (4.0f64..6.0, 20.0f64..40.0, 0.0f64..10.0, 0.0f64..1.0);
    let wild = (wild_f64(), wild_f64(), wild_f64(), wild_f64());
    let values = prop_oneof![19 => plausible, 1 => wild];
    let sample = (time_step_ns(), values);
    (
        prop::collection::vec(sample, 0..1100),
        prop_oneof![
            8 => Just(None),
            1 => (0u64..40).prop_map(Some),
            1 => Just(Some(u64::MAX)),
        ],
        prop_oneof![8 => Just(""), 1 => Just("auv-1"), 1 => Just("auv-2")],
        prop_oneof![8 => Just(""), 1 => Just("t0"), 1 => Just("x")],
        0usize..8,
    )
        .prop_map(|(samples, sequence, vehicle, thruster, ragged)| {
            let mut t = 0i64;
            let mut b = v1::MeasurementBatch {
                vehicle_id: vehicle.into(),
                thruster_id: thruster.into(),
                ..Default::default()
            };
            for (dt, (u, w, i, eta)) in samples {
                t = t.saturating_add(dt);
                b.t_ns.push(t);
                b.input_v.push(u);
                b.omega_rad_s.push(w);
                b.current_a.push(i);
                b.eta_m_s.push(eta);
            }
            if ragged == 0 {
                b.current_a.pop();
            }
            (b, sequence)
        })
}

fn payload() -> impl Strategy<Value = (usize, Payload)> {
    (
        0..THRUSTERS,
        prop_oneof![
            1 => prop::collection::vec(any::<u8>(), 0..512).prop_map(Payload::Bytes),
            3 => batch().prop_map(Payload::Batch),
        ],
    )
}

fn finite_event(e: &v1::FaultEvent) -> bool {
    [
        e.r1_a,
        e.r2_rad_s,
        e.r1_threshold_a,
        e.r2_threshold_rad_s,
        e.magnitude,
    ]
    .iter()
    .all(|x| x.is_finite())
}

/// Puts every case on its thruster's key, a batch renumbered and its
/// sample times moved on from the thruster's clock; returns, per thruster,
/// how many payloads were undecodable and the last sample time.
async fn publish_cases(
    publisher: &zenoh::Session,
    ids: &[ThrusterId],
    cases: &[(usize, Payload)],
) -> ([u64; THRUSTERS], [i64; THRUSTERS]) {
    let mut undecodable = [0u64; THRUSTERS];
    let mut next_sequence = [0u64; THRUSTERS];
    let mut clock = [EPOCH_NS; THRUSTERS];
    for (i, p) in cases {
        let bytes = match p {
            Payload::Bytes(b) => b.clone(),
            Payload::Batch((b, sequence)) => {
                let mut b = b.clone();
                b.sequence = sequence.unwrap_or(next_sequence[*i]);
                next_sequence[*i] = b.sequence.saturating_add(1);
                for t in &mut b.t_ns {
                    *t = t.saturating_add(clock[*i]);
                }
                clock[*i] = b.t_ns.last().copied().unwrap_or(clock[*i]);
                b.encode_to_vec()
            }
        };
        if v1::MeasurementBatch::decode(bytes.as_slice()).is_err() {
            undecodable[*i] += 1;
        }
        // Block, so that the publisher's own queue drops nothing.
        publisher
            .put(ids[*i].measurements_key(), bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .expect("put");
    }

    (undecodable, clock)
}

/// Each thruster's status counts exactly its undecodable payloads, and
/// every rejection reason it gives is a documented one.
fn assert_counted_by_documented_reasons(
    statuses: &[v1::ThrusterStatus],
    ids: &[ThrusterId],
    undecodable: &[u64; THRUSTERS],
) {
    for (i, id) in ids.iter().enumerate() {
        let s = statuses
            .iter()
            .find(|s| s.thruster_id == id.thruster)
            .expect("status");
        assert_eq!(
            fleetdiag::watch::rejected(s, "undecodable"),
            undecodable[i],
            "{s:?}"
        );
        for r in &s.rejected {
            assert!(
                [
                    "non_finite",
                    "out_of_range",
                    "duplicate_time",
                    "time_went_backwards",
                    "undecodable",
                    "ragged_columns",
                    "batch_size",
                    "sequence_gap",
                    "sequence_repeat",
                    "id_mismatch",
                ]
                .contains(&r.reason.as_str()),
                "undocumented reason {}",
                r.reason
            );
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn arbitrary_payloads_through_the_ingest_path() {
    let mut runner = TestRunner::deterministic();
    let strategy = payload();
    let cases: Vec<(usize, Payload)> = (0..CASES)
        .map(|_| strategy.new_tree(&mut runner).expect("case").current())
        .collect();

    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"ingest-props\"\nworkers = 2\nqueue_capacity = 4096\n",
    )
    .await;
    let consumer = service.peer().await;
    let (_ev, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let publisher = service.peer().await;
    let ids: Vec<ThrusterId> = (0..THRUSTERS)
        .map(|i| ThrusterId::new("auv-1", &format!("t{i}")).expect("id"))
        .collect();
    let (undecodable, clock) = publish_cases(&publisher, &ids, &cases).await;

    // Every thruster that got anything has a bank and a status that counts
    // it, once the service has worked through the flood (two equal answers).
    let mut statuses = Vec::new();
    for _ in 0..100 {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let now = fleetdiag::watch::query_status(&consumer, keys::ALL_STATUS)
            .await
            .expect("service still answers");
        if now == statuses {
            break;
        }
        statuses = now;
    }
    assert_counted_by_documented_reasons(&statuses, &ids, &undecodable);
    let flood_events = snapshot(&events);
    assert!(flood_events.iter().all(finite_event), "{flood_events:?}");

    // Afterwards: valid healthy data on every thruster, numbered from 0
    // again but with newer samples (as a restarted gateway would send it),
    // is accepted in full and raises no fault: at most a CLEARED for a bank
    // the garbage had set off.
    let before: u64 = statuses.iter().map(|s| s.samples_accepted).sum();
    let events_before = flood_events.len();
    let mut fleet = Vec::new();
    for id in &ids {
        let mut run = ThrusterRun::paper(vec![], 1000.0);
        run.duration_s = 2.0;
        // Later than any sample time of the flood.
        run.epoch_ns = clock.iter().copied().max().unwrap_or(EPOCH_NS) + 1_000_000_000;
        fleet.push(SimThruster {
            id: id.clone(),
            run,
        });
    }
    let report = publish_fleet(&publisher, &fleet, 100, None)
        .await
        .expect("published");
    let after = wait_accepted(&consumer, keys::ALL_STATUS, before + report.samples).await;
    let accepted: u64 = after.iter().map(|s| s.samples_accepted).sum();
    let clean_events: Vec<_> = wait_events(&events, &after).await[events_before..].to_vec();
    let resets: u64 = after.iter().map(|s| s.stream_resets).sum();
    println!(
        "ingest: {CASES} proptest cases ({} undecodable) over Zenoh, {events_before} events during the flood \
         (all finite), {} of {} clean samples accepted after, {resets} stream resets, {} events in the clean phase",
        undecodable.iter().sum::<u64>(),
        accepted - before,
        report.samples,
        clean_events.len()
    );
    assert_eq!(accepted - before, report.samples);
    assert!(clean_events.iter().all(finite_event));
    assert!(
        clean_events
            .iter()
            .all(|e| e.to_state == v1::DiagnosisState::Cleared as i32),
        "{clean_events:?}"
    );
    service.stop().await;
}
