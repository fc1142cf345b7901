//! Bank quotas (issue 22): one vehicle naming new thruster ids gets at most
//! `max_thrusters_per_vehicle` banks, the service at most `max_banks`; a
//! refused thruster creates nothing, and a retired one frees its slot.

use std::time::Duration;

use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::ThrusterRun;
use fleetdiag_testkit::{Service, poll_until_async, wait_accepted};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

fn fleet(vehicle: &str, n: usize, epoch_ns: i64) -> Vec<SimThruster> {
    (0..n)
        .map(|i| {
            let mut run = ThrusterRun::paper(vec![], 1000.0);
            run.epoch_ns = epoch_ns;
            run.duration_s = 0.3;
            SimThruster {
                id: ThrusterId::new(vehicle, &format!("t{i}")).expect("id"),
                run,
            }
        })
        .collect()
}

async fn count(session: &zenoh::Session, selector: &str) -> usize {
    fleetdiag::watch::query_status(session, selector)
        .await
        .expect("query")
        .iter()
        .filter(|s| !s.stale)
        .count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thrusters_beyond_the_quotas_create_nothing_and_a_retired_one_frees_its_slot() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"quota\"\nworkers = 2\nmax_thrusters_per_vehicle = 3\nmax_banks = 5\nidle_timeout_s = 1.0\n",
    )
    .await;
    let session = service.peer().await;
    // auv-q names 10 thrusters: 3 get banks.
    let q = fleet("auv-q", 10, EPOCH_NS);
    let sent_q = publish_fleet(&session, &q, 100, None)
        .await
        .expect("published");
    let per_thruster = sent_q.samples / 10;
    let st = wait_accepted(&session, "diag/auv-q/thruster/*/status", 3 * per_thruster).await;
    assert_eq!(st.len(), 3, "{st:?}");
    assert!(st.iter().all(|s| s.samples_accepted == per_thruster));
    // auv-r names 4: the service has room for 2 more.
    let r = fleet("auv-r", 4, EPOCH_NS);
    publish_fleet(&session, &r, 100, None)
        .await
        .expect("published");
    wait_accepted(&session, "diag/auv-r/thruster/*/status", 2 * per_thruster).await;
    assert_eq!(count(&session, "diag/auv-r/thruster/*/status").await, 2);
    assert_eq!(
        count(&session, "diag/**").await,
        5,
        "the status stays bounded"
    );

    // Once they retire (1 s idle), the slots are free again.
    let retired = poll_until_async(Duration::from_secs(10), || async {
        (count(&session, "diag/**").await == 0).then_some(())
    })
    .await;
    assert!(retired.is_some(), "banks not retired");
    let later = fleet("auv-q", 10, EPOCH_NS + 10_000_000_000);
    publish_fleet(&session, &later[7..], 100, None)
        .await
        .expect("published");
    let st = wait_accepted(&session, "diag/auv-q/thruster/*/status", 3 * per_thruster).await;
    let live: Vec<_> = st
        .iter()
        .filter(|s| !s.stale)
        .map(|s| s.thruster_id.clone())
        .collect();
    assert_eq!(live, ["t7", "t8", "t9"], "{st:?}");
    service.stop().await;
}
