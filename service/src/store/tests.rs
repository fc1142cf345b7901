use super::*;
use fleetdiag_proto::v1::DiagnosisState;
use std::collections::HashMap;

fn event(thruster: &str, seq: u64, to: DiagnosisState, t_ns: i64) -> v1::FaultEvent {
    v1::FaultEvent {
        vehicle_id: "auv-1".into(),
        thruster_id: thruster.into(),
        event_sequence: seq,
        to_state: to as i32,
        detection_ns: t_ns,
        ..Default::default()
    }
}

#[test]
fn a_vehicle_state_replaces_the_local_copy_and_leaves_other_vehicles_alone() {
    let owner = EventStore::open(None, 100).expect("store");
    owner
        .append(&[
            event("t1", 1, DiagnosisState::Detected, 10),
            event("t1", 2, DiagnosisState::Isolated, 20),
            event("t2", 1, DiagnosisState::Detected, 30),
            event("t2", 2, DiagnosisState::Cleared, 40),
        ])
        .expect("append");
    // A vehicle whose id extends auv-1's is another vehicle.
    let mut other = event("t1", 7, DiagnosisState::Isolated, 50);
    other.vehicle_id = "auv-10".into();
    owner.append(std::slice::from_ref(&other)).expect("append");
    let state = owner.vehicle_state("auv-1").expect("state");
    assert_eq!(state.events.len(), 4);
    assert_eq!(state.last_sequences.get("auv-1/thruster/t1"), Some(&2));
    assert!(!state.last_sequences.contains_key("auv-10/thruster/t1"));

    // The replica held an event the owner never stored (killed before
    // it was published): the owner's copy wins.
    let replica = EventStore::open(None, 100).expect("store");
    replica
        .append(&[
            event("t1", 1, DiagnosisState::Detected, 10),
            event("t1", 2, DiagnosisState::Isolated, 20),
            event("t1", 3, DiagnosisState::Cleared, 25),
        ])
        .expect("append");
    replica
        .append(std::slice::from_ref(&other))
        .expect("append");
    replica.replace_vehicle(&state, false).expect("replace");
    let sequences: HashMap<String, u64> = replica
        .last_sequences()
        .expect("read")
        .into_iter()
        .collect();
    assert_eq!(sequences["auv-1/thruster/t1"], 2);
    assert_eq!(sequences["auv-1/thruster/t2"], 2);
    assert_eq!(sequences["auv-10/thruster/t1"], 7);
    let mut active: Vec<(String, String, u64)> = replica
        .active()
        .expect("read")
        .into_iter()
        .map(|e| (e.vehicle_id, e.thruster_id, e.event_sequence))
        .collect();
    active.sort();
    assert_eq!(
        active,
        [
            ("auv-1".into(), "t1".into(), 2),
            ("auv-10".into(), "t1".into(), 7)
        ]
    );
    assert_eq!(
        replica
            .history("auv-1/thruster/t1", &HistoryRange::default())
            .expect("read")
            .len(),
        2
    );
}

#[test]
fn a_replica_keeps_the_events_it_heard_after_the_state_was_read() {
    let replica = EventStore::open(None, 100).expect("store");
    // Heard live: the owner's events 3 and 4, before its state (up to 2) arrives.
    replica
        .append(&[
            event("t1", 3, DiagnosisState::Cleared, 30),
            event("t1", 4, DiagnosisState::Detected, 40),
        ])
        .expect("append");
    let owner = EventStore::open(None, 100).expect("store");
    owner
        .append(&[
            event("t1", 1, DiagnosisState::Detected, 10),
            event("t1", 2, DiagnosisState::Isolated, 20),
        ])
        .expect("append");
    let state = owner.vehicle_state("auv-1").expect("state");
    replica.replace_vehicle(&state, true).expect("replace");
    let log: Vec<u64> = replica
        .history("auv-1/thruster/t1", &HistoryRange::default())
        .expect("read")
        .iter()
        .map(|e| e.event_sequence)
        .collect();
    assert_eq!(log, [1, 2, 3, 4]);
    let active = replica.active().expect("read");
    assert_eq!(active.len(), 1);
    assert_eq!(active[0].event_sequence, 4);
    // Authoritative (a handover): what the owner did not store goes.
    replica.replace_vehicle(&state, false).expect("replace");
    assert_eq!(
        replica.last_sequences().expect("read"),
        [("auv-1/thruster/t1".to_string(), 2)]
    );
    assert_eq!(replica.active().expect("read")[0].event_sequence, 2);
}

#[test]
fn events_survive_reopening_and_active_faults_follow_the_last_event() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("sub/events.redb");
    {
        let store = EventStore::open(Some(&path), 100).expect("open");
        assert!(store.is_durable());
        store
            .append(&[
                event("t0", 1, DiagnosisState::Detected, 10),
                event("t1", 1, DiagnosisState::Detected, 11),
                event("t0", 2, DiagnosisState::Isolated, 20),
            ])
            .expect("append");
        store
            .append(&[event("t1", 2, DiagnosisState::Cleared, 30)])
            .expect("append");
    }
    let store = EventStore::open(Some(&path), 100).expect("reopen");
    assert_eq!(
        store.last_sequences().expect("sequences"),
        vec![
            ("auv-1/thruster/t0".to_string(), 2),
            ("auv-1/thruster/t1".to_string(), 2)
        ]
    );
    let active = store.active().expect("active");
    assert_eq!(active.len(), 1);
    assert_eq!(
        (active[0].thruster_id.as_str(), active[0].event_sequence),
        ("t0", 2)
    );
}

#[test]
fn a_baseline_survives_reopening_is_replaced_and_removed() {
    let dir = tempfile::tempdir().expect("dir");
    let path = dir.path().join("events.redb");
    let baseline = |window_s| v1::Baseline {
        vehicle_id: "auv-1".into(),
        thruster_id: "t0".into(),
        state: v1::BaselineState::Commissioned as i32,
        window_s,
        ..Default::default()
    };
    {
        let store = EventStore::open(Some(&path), 100).expect("open");
        store.put_baseline(&baseline(10.0)).expect("put");
        store.put_baseline(&baseline(12.0)).expect("replace");
    }
    let store = EventStore::open(Some(&path), 100).expect("reopen");
    let stored = store.baselines().expect("baselines");
    assert_eq!(
        stored,
        vec![("auv-1/thruster/t0".to_string(), baseline(12.0))]
    );
    store.remove_baseline("auv-1/thruster/t0").expect("remove");
    assert!(store.baselines().expect("baselines").is_empty());
}

#[test]
fn history_selects_by_time_cursor_and_limit_and_retention_drops_the_oldest() {
    let store = EventStore::open(None, 5).expect("open");
    assert!(!store.is_durable());
    let all: Vec<_> = (1..=8)
        .map(|s| event("t0", s, DiagnosisState::Detected, s as i64 * 100))
        .collect();
    store.append(&all[..4]).expect("append");
    store.append(&all[4..]).expect("append");
    let seqs = |r: HistoryRange| -> Vec<u64> {
        store
            .history("auv-1/thruster/t0", &r)
            .expect("history")
            .iter()
            .map(|e| e.event_sequence)
            .collect()
    };
    assert_eq!(seqs(HistoryRange::default()), vec![4, 5, 6, 7, 8]);
    let r = HistoryRange {
        from_ns: 500,
        to_ns: 700,
        ..Default::default()
    };
    assert_eq!(seqs(r), vec![5, 6, 7]);
    let r = HistoryRange {
        after_sequence: 6,
        ..Default::default()
    };
    assert_eq!(seqs(r), vec![7, 8]);
    let r = HistoryRange {
        limit: 2,
        ..Default::default()
    };
    assert_eq!(seqs(r), vec![4, 5]);
    let r = HistoryRange {
        after_sequence: u64::MAX,
        ..Default::default()
    };
    assert!(seqs(r).is_empty());
}

#[test]
fn history_parameters_parse_and_bad_ones_are_refused() {
    let p = |s: &'static str| {
        move |k: &str| {
            s.split(';')
                .filter_map(|kv| kv.split_once('='))
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    };
    let r = HistoryRange::from_parameters(p("from_ns=5;after_seq=3")).expect("parses");
    assert_eq!((r.from_ns, r.to_ns, r.after_sequence), (5, i64::MAX, 3));
    assert!(HistoryRange::from_parameters(p("limit=-1")).is_err());
    assert!(HistoryRange::from_parameters(p("to_ns=soon")).is_err());
}
