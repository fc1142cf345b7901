use super::*;

#[test]
fn build_and_parse_round_trip() {
    let id = ThrusterId::new("auv-7", "t3").expect("valid");
    assert_eq!(
        id.measurements_key(),
        "fleet/auv-7/thruster/t3/measurements"
    );
    assert_eq!(
        parse_fleet_key(&id.measurements_key()),
        Ok((id.clone(), FleetChannel::Measurements))
    );
    assert_eq!(
        parse_fleet_key(&id.model_key()),
        Ok((id.clone(), FleetChannel::Model))
    );
    assert_eq!(
        parse_diag_key(&id.status_key()),
        Ok((id.clone(), DiagChannel::Status))
    );
    assert_eq!(
        parse_diag_key(&id.history_key()),
        Ok((id.clone(), DiagChannel::History))
    );
    assert_eq!(
        split_fleet_key(&id.measurements_key()).map(|k| k.stream.to_string()),
        Ok(id.stream())
    );
    assert_eq!(ThrusterId::from_stream(&id.stream()), Ok(id.clone()));
    assert!(ThrusterId::from_stream("auv-7/t3").is_err());
    assert_eq!(
        parse_diag_key(&id.events_key()),
        Ok((id, DiagChannel::Events))
    );
}

#[test]
fn bad_keys_are_refused() {
    for k in [
        "fleet/auv-7/thruster/measurements",
        "fleet/auv 7/thruster/t3/measurements",
        "fleet/auv-7/motor/t3/measurements",
        "diag/auv-7/thruster/t3/measurements",
        "fleet/auv-7/thruster/t3/measurements/extra",
        "fleet//thruster/t3/measurements",
    ] {
        assert!(parse_fleet_key(k).is_err(), "{k}");
    }
    assert!(instance_key("a/b").is_err());
    let k = split_fleet_key("fleet/auv-7/thruster/t3/measurements").expect("splits");
    assert_eq!(
        (k.vehicle, k.thruster, k.stream),
        ("auv-7", "t3", "auv-7/thruster/t3")
    );
    // The spans rebuild the same split from the same key, at any id length.
    let long = "v".repeat(64);
    for key in [
        "fleet/auv-7/thruster/t3/measurements".to_string(),
        format!("fleet/{long}/thruster/{long}/model"),
    ] {
        let k = split_fleet_key(&key).expect("splits");
        assert_eq!(k.spans().apply(&key), Some(k));
    }
    assert_eq!(k.spans().apply("fleet/auv"), None);
    assert_eq!(instance_key("svc-1").as_deref(), Ok("diag/instances/svc-1"));
}

#[test]
fn cluster_and_presence_keys_round_trip() {
    let online = online_key("auv-7").expect("valid");
    assert_eq!(online, "fleet/auv-7/online");
    assert_eq!(vehicle_of_online_key(&online), Ok("auv-7"));
    assert!(vehicle_of_online_key("fleet/auv-7/thruster/t1/online").is_err());
    assert!(online_key("a*").is_err());
    let m = member_key("g1", "svc-2").expect("valid");
    assert_eq!(m, "diag/cluster/g1/members/svc-2");
    assert_eq!(instance_of_member_key("g1", &m), Ok("svc-2"));
    assert!(instance_of_member_key("g2", &m).is_err());
    let h = handover_key("g1", "auv-7").expect("valid");
    assert_eq!(vehicle_of_cluster_key(&h), Ok("auv-7"));
    assert_eq!(
        vehicle_of_cluster_key(&state_key("g1", "auv-8").expect("valid")),
        Ok("auv-8")
    );
}

#[test]
fn vehicle_patterns_become_chunk_wildcards() {
    let subs = |p: &str| vehicle_subscriptions(p).map(|[m, _]| m);
    assert_eq!(
        subs("auv-1").as_deref(),
        Ok("fleet/auv-1/thruster/*/measurements")
    );
    assert_eq!(
        subs("auv-1*").as_deref(),
        Ok("fleet/auv-1$*/thruster/*/measurements")
    );
    assert_eq!(
        subs("*-site**b").as_deref(),
        Ok("fleet/$*-site$*b/thruster/*/measurements")
    );
    assert_eq!(subs("**").as_deref(), Ok("fleet/*/thruster/*/measurements"));
    for bad in ["", "a/b", "a b*", "$*"] {
        assert!(vehicle_subscriptions(bad).is_err(), "{bad}");
    }
}
