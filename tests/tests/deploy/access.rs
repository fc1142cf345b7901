//! The shipped router's access control: each role's rights over TCP with
//! passwords and over QUIC with mutual TLS, and no rights for a client
//! whose password and certificate name different subjects.

use super::*;

async fn access_control_holds(quic: bool) {
    logs_from_env();
    let d = Deploy::new(quic);
    let router = d.router().await;
    let service = d.service().await;
    let consumer = d.client("consumer-client.json5").await;
    // Events are collected on a session of their own: a session delivers its
    // own puts to its own subscribers without the router, so forgeries must
    // come from other sessions to test the router's rules.
    let watcher = d.client("consumer-client.json5").await;
    let (_ev, events) = collect(&watcher, keys::ALL_EVENTS, codec::decode_event).await;

    // 1. A vehicle's own measurements reach the service and are diagnosed.
    let auv1 = d.client("vehicle-auv-1-client.json5").await;
    let own = vehicle_run("auv-1", "t0", Some(FaultKind::Torque));
    wait_subscribed(&auv1, &own.id.measurements_key()).await;
    // Paced like a vehicle (30× real time): this test is about who may
    // publish what; bursts are `bursts_through_the_shipped_router_lose_nothing`.
    let sent = publish_fleet(&auv1, std::slice::from_ref(&own), 100, Some(30.0))
        .await
        .expect("published");
    let st = wait_status(&consumer, &own.id, sent.samples).await;
    assert_eq!(st.len(), 1, "status of auv-1/t0 through the router");
    assert_eq!(st[0].samples_accepted, sent.samples, "{sent:?} {st:?}");

    // 2. auv-2's credentials cannot speak for auv-1; its own stream passes.
    let auv2 = d.client("vehicle-auv-2-client.json5").await;
    credentials_cannot_speak_for_another_vehicle(&auv2, &consumer).await;

    // 3. Nobody but the service writes diag/**; the log has the real event.
    only_the_service_writes_diag(&d, [&consumer, &auv1], &events, &own).await;

    // 4. Only an operator re-commissions: the consumer's query is refused by
    // the router (no reply), the operator's is answered.
    let commission = own.id.commission_key();
    assert!(
        recommission(&consumer, &commission, Duration::from_secs(2))
            .await
            .is_none(),
        "a consumer re-commissioned a thruster"
    );
    let st = wait_status(&consumer, &own.id, sent.samples).await;
    let baseline = st[0].baseline.as_ref().expect("baseline in the status");
    assert_eq!(baseline.state, v1::BaselineState::Commissioned as i32);
    let operator = d.client("operator-client.json5").await;
    let restarted = recommission(&operator, &commission, TIMEOUT)
        .await
        .expect("the operator's query is answered");
    assert_eq!(restarted.state, v1::BaselineState::Commissioning as i32);

    // 5. A wrong password is refused at connect; 6. over QUIC, a
    // certificate from another CA.
    strangers_are_refused(&d, quic).await;

    stop_all(service, [consumer, watcher, auv1, auv2, operator, router]).await;
}

/// auv-2's credentials: auv-1's key expressions are refused by the router
/// (the service never sees the samples), auv-2's own stream passes.
async fn credentials_cannot_speak_for_another_vehicle(
    auv2: &zenoh::Session,
    consumer: &zenoh::Session,
) {
    let forged_data = vehicle_run("auv-1", "t9", Some(FaultKind::Resistance));
    let control = vehicle_run("auv-2", "t0", None);
    publish_fleet(auv2, std::slice::from_ref(&forged_data), 100, Some(30.0))
        .await
        .expect("published");
    let control_sent = publish_fleet(auv2, std::slice::from_ref(&control), 100, Some(30.0))
        .await
        .expect("published");
    let st = wait_status(consumer, &control.id, control_sent.samples).await;
    assert_eq!(
        st.first().map(|s| s.samples_accepted),
        Some(control_sent.samples),
        "auv-2's own data"
    );
    let forged_status = fleetdiag::watch::query_status(consumer, &forged_data.id.status_key())
        .await
        .expect("query");
    assert!(
        forged_status.is_empty(),
        "the service saw auv-1/t9 samples sent with auv-2's credentials"
    );
}

/// Events put on `diag/**` by `sessions` (a consumer's first, a
/// vehicle's) never reach a subscriber: only the service's event for
/// `own`'s torque is seen, and the consumer reads it from the log.
async fn only_the_service_writes_diag(
    d: &Deploy,
    sessions: [&zenoh::Session; 2],
    events: &fleetdiag_testkit::Collected<v1::FaultEvent>,
    own: &SimThruster,
) {
    let forged_event = v1::FaultEvent {
        vehicle_id: "auv-1".into(),
        thruster_id: "t0".into(),
        to_state: v1::DiagnosisState::Isolated as i32,
        kind: v1::FaultKind::SpeedSensor as i32,
        instance_id: "forged".into(),
        ..Default::default()
    };
    let key = ThrusterId::new("auv-1", "t0").expect("id").events_key();
    for session in sessions {
        session
            .put(key.clone(), codec::encode(&forged_event))
            .await
            .expect("put is accepted locally");
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let seen = snapshot(events);
    assert!(
        !seen.iter().any(|e| e.instance_id == "forged"),
        "a forged event got through"
    );
    let isolated: Vec<&v1::FaultEvent> = seen
        .iter()
        .filter(|e| {
            e.to_state == v1::DiagnosisState::Isolated as i32
                && e.thruster_id == "t0"
                && e.vehicle_id == "auv-1"
        })
        .collect();
    assert_eq!(isolated.len(), 1, "{seen:?}");
    assert_eq!(isolated[0].kind, v1::FaultKind::Torque as i32);
    assert_eq!(isolated[0].instance_id, "shore-1");
    // The consumer role may read the event log (history) through the ACL,
    // and the durable store at the shipped path (under the state directory) has it.
    let log = fleetdiag::watch::query_history(sessions[0], &own.id.history_key())
        .await
        .expect("history through the router");
    assert!(log.contains(isolated[0]), "{log:?}");
    assert!(d.path("state/events.redb").exists());
}

/// A wrong password, and over QUIC a certificate from another CA, are
/// refused at connect.
async fn strangers_are_refused(d: &Deploy, quic: bool) {
    let mut wrong = d.client_config("vehicle-auv-1-client.json5");
    wrong
        .insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"")
        .expect("password");
    assert!(d.refused(wrong).await, "wrong password accepted");

    if quic {
        // 6. A certificate from another CA is refused.
        let mut other = d.client_config("vehicle-auv-1-client.json5");
        let p = |f: &str| format!("\"{}\"", d.path(&format!("other-ca/{f}")).display());
        other
            .insert_json5("transport/link/tls/connect_certificate", &p("auv-1.pem"))
            .expect("cert");
        other
            .insert_json5(
                "transport/link/tls/connect_private_key",
                &p("auv-1-key.pem"),
            )
            .expect("key");
        assert!(
            d.refused(other).await,
            "a certificate from another CA was accepted"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn access_control_and_passwords_over_tcp() {
    access_control_holds(false).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn access_control_passwords_and_mutual_tls_over_quic() {
    access_control_holds(true).await;
}

/// The roles' client configs, user names and certificate names.
const ROLES: [(&str, &str); 6] = [
    ("vehicle-auv-1-client.json5", "auv-1"),
    ("vehicle-auv-2-client.json5", "auv-2"),
    ("service-client.json5", "fleetdiag"),
    ("consumer-client.json5", "consumer"),
    ("scorer-client.json5", "scorer"),
    ("operator-client.json5", "operator"),
];

/// Issue 22, item 1: a client whose password and certificate name different
/// subjects has no rights at all, over QUIC with mutual TLS: every one of
/// the 30 mixes of the six roles' factors is tried for a vehicle's writes
/// (a bank would appear), a consumer's reads (a status query would be
/// answered) and the service's (a forged event would reach a consumer).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_password_and_a_certificate_of_different_subjects_get_no_rights() {
    logs_from_env();
    let d = Deploy::new(true);
    let router = d.router().await;
    let service = d.service().await;
    let consumer = d.client("consumer-client.json5").await;
    let (_ev, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    // Something to read: auv-1's own thruster, with its own credentials.
    let auv1 = d.client("vehicle-auv-1-client.json5").await;
    let own = vehicle_run("auv-1", "t0", None);
    wait_subscribed(&auv1, &own.id.measurements_key()).await;
    let sent = publish_fleet(&auv1, std::slice::from_ref(&own), 100, None)
        .await
        .expect("published");
    wait_status(&consumer, &own.id, sent.samples).await;
    let mut tried = 0;
    for (cert_file, cert_name) in ROLES {
        for (user_file, user_name) in ROLES {
            if cert_name == user_name {
                continue;
            }
            let mut mixed = d.client_config(cert_file);
            let user = d.client_config(user_file);
            let password = user
                .get_json("transport/auth/usrpwd/password")
                .expect("password");
            mixed
                .insert_json5("transport/auth/usrpwd/user", &format!("{user_name:?}"))
                .expect("user");
            mixed
                .insert_json5("transport/auth/usrpwd/password", &password)
                .expect("password");
            mixed
                .insert_json5("connect/exit_on_failure", "true")
                .expect("exit");
            let Ok(session) = zenoh::open(mixed).await else {
                tried += 1;
                continue; // refused at connect: as good
            };
            let thruster = format!("mix-{cert_name}-{user_name}");
            for vehicle in ["auv-1", "auv-2"] {
                let id = ThrusterId::new(vehicle, &thruster).expect("id");
                let run = vehicle_run(vehicle, &thruster, None);
                let batch = fleetdiag_sim::publish::batch(&id, 0, &first_records(&run));
                let _ = session
                    .put(id.measurements_key(), codec::encode(&batch))
                    .await;
            }
            let answered = fleetdiag::watch::query_status(&session, keys::ALL_STATUS)
                .await
                .unwrap_or_default();
            assert!(
                answered.is_empty(),
                "cert {cert_name} + password {user_name}: a status query was answered"
            );
            let forged = v1::FaultEvent {
                vehicle_id: "auv-1".into(),
                thruster_id: "t0".into(),
                instance_id: format!("forged-{thruster}"),
                ..Default::default()
            };
            let _ = session
                .put(own.id.events_key(), codec::encode(&forged))
                .await;
            let _ = session.close().await;
            tried += 1;
        }
    }
    assert_eq!(tried, 30);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let banks = fleetdiag::watch::query_status(&consumer, "diag/*/thruster/mix-$*/status")
        .await
        .expect("query");
    assert!(banks.is_empty(), "mixed factors created banks: {banks:?}");
    assert!(
        !snapshot(&events)
            .iter()
            .any(|e| e.instance_id.starts_with("forged")),
        "a forged event from mixed factors got through"
    );
    stop_all(service, [consumer, auv1, router]).await;
}
