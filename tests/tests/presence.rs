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

/// In a group, a vehicle's banks restart when it comes back from the far
/// side of a split (docs/cluster.md); a gateway that merely reconnects
/// (no member vanished) keeps them: its active fault is not reported anew.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn in_a_group_a_reconnecting_gateway_keeps_its_thrusters_diagnosis() {
    use fleetdiag_fdi::FaultKind;
    use fleetdiag_proto::convert::is_active_state;
    use fleetdiag_sim::publish::{Generator, declare_presence, measurement_publisher};
    use fleetdiag_sim::scenario::FaultSpec;

    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        "[service]\ninstance_id = \"solo\"\n\n[cluster]\ngroup = \"g-reconnect\"\n\n\
         [commissioning]\ncommission = \"off\"\n",
    )
    .await;
    let session = service.peer().await;
    let (_events_sub, events) = collect(&session, keys::ALL_EVENTS, codec::decode_event).await;
    let torque = FaultSpec::step(FaultKind::Torque, 0.03, 3.0, None);
    let mut run = ThrusterRun::small_moving(vec![torque], 1000.0, 5);
    run.duration_s = 9.0;
    let fleet = vec![SimThruster {
        id: ThrusterId::new("auv-44", "t0").expect("id"),
        run,
    }];
    let publisher = measurement_publisher(&session, fleet[0].id.measurements_key())
        .await
        .expect("publisher");
    let mut tokens = declare_presence(&session, &fleet).await;
    poll_until_async(Duration::from_secs(10), || async {
        publisher
            .matching_status()
            .await
            .is_ok_and(|m| m.matching())
            .then_some(())
    })
    .await
    .expect("the service subscribed to the vehicle");
    // The gateway announces its thruster's model (not the default one).
    let model = codec::encode(&fleetdiag_sim::truth::model_announcement(&fleet[0]));
    session
        .put(fleet[0].id.model_key(), model)
        .await
        .expect("model put");

    // Sample time 0–5 s, the fault isolated; then 0.5 s lost while the
    // gateway is away; then the rest.
    let mut generator = Generator::new(&fleet, 100, 0);
    let mut sent = 0u64;
    let mut reconnected = false;
    loop {
        let block = generator.next_block().expect("generated");
        let Some(t_s) = block.iter().map(|e| e.last_t_s).reduce(f64::max) else {
            break;
        };
        if t_s > 5.0 && !reconnected {
            let isolated = poll_until_async(Duration::from_secs(20), || async {
                snapshot(&events)
                    .iter()
                    .any(|e| e.to_state == v1::DiagnosisState::Isolated as i32)
                    .then_some(())
            })
            .await;
            assert!(isolated.is_some(), "not isolated before the reconnect");
            tokens.clear();
            wait_vehicle_offline(&session, true).await;
            tokens = declare_presence(&session, &fleet).await;
            wait_vehicle_offline(&session, false).await;
            reconnected = true;
        }
        if reconnected || t_s <= 5.0 {
            for e in block {
                if t_s > 5.0 && t_s <= 5.5 {
                    continue; // lost while away
                }
                sent += e.samples as u64;
                publisher.put(e.payload).await.expect("put");
            }
        }
    }
    let st = wait_accepted(&session, keys::ALL_STATUS, sent).await;
    let states: Vec<i32> = snapshot(&events).iter().map(|e| e.to_state).collect();
    assert_eq!(
        states,
        [
            v1::DiagnosisState::Detected as i32,
            v1::DiagnosisState::Isolated as i32
        ],
        "the fault was reported anew after the reconnect"
    );
    assert_eq!(st.len(), 1);
    assert!(!st[0].restored, "the fault was restored: {:?}", st[0]);
    assert!(is_active_state(st[0].state), "{:?}", st[0]);
    assert_eq!(st[0].model_source, v1::ModelSource::Announced as i32);
    assert_eq!(st[0].samples_accepted, sent);
    drop(tokens);
    service.stop().await;
}

/// Waits until the one thruster's status says `offline`.
async fn wait_vehicle_offline(session: &zenoh::Session, offline: bool) {
    poll_until_async(Duration::from_secs(10), || async {
        let st = fleetdiag::watch::query_status(session, keys::ALL_STATUS)
            .await
            .ok()?;
        st.iter()
            .all(|s| s.vehicle_offline == offline)
            .then_some(())
    })
    .await
    .unwrap_or_else(|| panic!("status never said vehicle_offline = {offline}"));
}
