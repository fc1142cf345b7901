//! Issue 21 without a group: a site instance restricted to some vehicles
//! (`[cluster] vehicles`) subscribes only to theirs, and a vehicle whose
//! gateway withdraws its presence token (`fleet/{vehicle}/online`) is
//! reported offline in its thrusters' statuses, at once and on query.

use std::time::Duration;

use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::{codec, v1};
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{Noise, ThrusterRun};
use fleetdiag_testkit::{Service, collect, poll_until_async, snapshot, wait_accepted};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;

fn vehicle(id: &str, thrusters: usize) -> Vec<SimThruster> {
    (0..thrusters)
        .map(|i| {
            let mut run = ThrusterRun::paper(vec![], 1000.0);
            run.params = fleetdiag_sim::scenario::small_thruster();
            run.noise = Noise::LIGHT;
            run.seed = i as u64;
            run.epoch_ns = EPOCH_NS;
            run.duration_s = 0.5;
            SimThruster {
                id: ThrusterId::new(id, &format!("t{i}")).expect("id"),
                run,
            }
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_site_instance_sees_only_its_vehicles_and_reports_a_gone_gateway_offline() {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"site\"\n\n[cluster]\nvehicles = [\"auv-1*\", \"rov-7\"]\n",
    )
    .await;
    let session = service.peer().await;
    let (_sub, puts) = collect(&session, keys::ALL_STATUS, codec::decode_status).await;
    let mine = vehicle("auv-12", 2);
    let other = vehicle("auv-2", 2);
    let sent = publish_fleet(&session, &mine, 100, None)
        .await
        .expect("published");
    publish_fleet(&session, &other, 100, None)
        .await
        .expect("published");
    let st = wait_accepted(&session, keys::ALL_STATUS, sent.samples).await;
    let vehicles: Vec<&str> = st.iter().map(|s| s.vehicle_id.as_str()).collect();
    assert_eq!(vehicles, ["auv-12", "auv-12"], "{st:?}");
    // No pattern, no announcement: the default model, named by its hash.
    assert!(
        st.iter()
            .all(|s| s.model_source == v1::ModelSource::Default as i32)
    );
    assert!(
        st.iter()
            .all(|s| s.model_hash.len() == 16 && s.model_hash == st[0].model_hash)
    );

    // publish_fleet withdrew the gateways' tokens when it returned.
    let offline = poll_until_async(Duration::from_secs(10), || async {
        let st = fleetdiag::watch::query_status(&session, keys::ALL_STATUS)
            .await
            .ok()?;
        (st.len() == 2 && st.iter().all(|s| s.vehicle_offline)).then_some(st)
    })
    .await
    .expect("statuses say offline");
    assert!(offline.iter().all(|s| !s.stale && s.samples_accepted > 0));
    let put: Vec<v1::ThrusterStatus> = snapshot(&puts)
        .into_iter()
        .filter(|s| s.vehicle_offline)
        .collect();
    assert_eq!(
        put.len(),
        2,
        "an offline status is put for each thruster: {put:?}"
    );

    // The gateway comes back: online again.
    let tokens = fleetdiag_sim::publish::declare_presence(&session, &mine).await;
    poll_until_async(Duration::from_secs(10), || async {
        let st = fleetdiag::watch::query_status(&session, keys::ALL_STATUS)
            .await
            .ok()?;
        (st.len() == 2 && st.iter().all(|s| !s.vehicle_offline)).then_some(())
    })
    .await
    .expect("statuses say online again");
    drop(tokens);
    service.stop().await;
}
