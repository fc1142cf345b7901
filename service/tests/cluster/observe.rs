//! What a consumer sees of a service group: its members, the thrusters'
//! statuses and owners, the active faults and each thruster's event
//! stream; and the members' logs kept for a failed run.

use super::*;

/// The members whose tokens `session` sees.
pub(crate) async fn members(session: &zenoh::Session) -> BTreeSet<String> {
    let key = keys::members_of(GROUP).expect("key");
    let mut out = BTreeSet::new();
    if let Ok(replies) = session.liveliness().get(&key).await {
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result()
                && let Ok(i) = keys::instance_of_member_key(GROUP, sample.key_expr().as_str())
            {
                out.insert(i.to_string());
            }
        }
    }
    out
}

pub(crate) async fn wait_members(session: &zenoh::Session, expected: &[&str]) {
    let want: BTreeSet<String> = expected.iter().map(|s| s.to_string()).collect();
    poll_until_async(Duration::from_secs(30), || async {
        (members(session).await == want).then_some(())
    })
    .await
    .unwrap_or_else(|| panic!("members never became {want:?}"));
}

/// Every thruster's live status, with the number of instances answering for it.
pub(crate) async fn statuses(
    session: &zenoh::Session,
) -> BTreeMap<String, (usize, v1::ThrusterStatus)> {
    let mut out: BTreeMap<String, (usize, v1::ThrusterStatus)> = BTreeMap::new();
    let replies = fleetdiag::watch::query_status(session, keys::ALL_STATUS)
        .await
        .expect("status query");
    for s in replies.into_iter().filter(|s| !s.stale) {
        let stream = keys::stream_of(&s.vehicle_id, &s.thruster_id);
        let slot = out.entry(stream).or_insert((0, s.clone()));
        slot.0 += 1;
        slot.1 = s;
    }
    out
}

/// The owner of every vehicle, once each of the `fleet`'s thrusters is
/// answered by exactly one instance among `live`, and each vehicle's
/// thrusters by the same one.
pub(crate) async fn owners(
    session: &zenoh::Session,
    fleet: &[SimThruster],
    live: &[&str],
    within: Duration,
) -> Option<BTreeMap<String, String>> {
    poll_until_async(within, || async {
        let st = statuses(session).await;
        let mut owners: BTreeMap<String, String> = BTreeMap::new();
        for t in fleet {
            let (n, s) = st.get(&t.id.stream())?;
            if *n != 1 || !live.contains(&s.instance_id.as_str()) {
                return None;
            }
            let o = owners
                .entry(t.id.vehicle.clone())
                .or_insert(s.instance_id.clone());
            if *o != s.instance_id {
                return None;
            }
        }
        Some(owners)
    })
    .await
}

/// Whether every thruster with a fault active in its truth at sample time
/// `t_s` (begun at least `settle_s` before, not yet ended) is listed active.
pub(crate) fn active_faults_listed(
    fleet: &[SimThruster],
    st: &BTreeMap<String, (usize, v1::ThrusterStatus)>,
    t_s: f64,
    settle_s: f64,
) -> Result<(), String> {
    for t in fleet {
        let Some(f) = t.run.faults.first() else {
            continue;
        };
        let end = f.end_s.unwrap_or(f64::INFINITY);
        if f.start_s + settle_s <= t_s && t_s + settle_s < end {
            let state = st.get(&t.id.stream()).map(|(_, s)| s.state);
            if !state.is_some_and(is_active_state) {
                return Err(format!("{} at {t_s:.1} s: {state:?}", t.id));
            }
        }
    }
    Ok(())
}

/// Checks that the consumer saw one gapless stream without a duplicate per
/// thruster, up to the last sequence in its status, and that history
/// serves the same events once; returns how many faulty thrusters had events.
pub(crate) async fn assert_one_gapless_stream_each(
    consumer: &zenoh::Session,
    fleet: &[SimThruster],
    events: &fleetdiag_testkit::Collected<v1::FaultEvent>,
) -> usize {
    // One gapless stream per thruster, no duplicate, every event in history once.
    let final_status = statuses(consumer).await;
    let missing = |seen: &[v1::FaultEvent]| -> Vec<String> {
        fleet
            .iter()
            .filter(|t| {
                let last = final_status[&t.id.stream()].1.last_event_sequence;
                last > 0
                    && !seen.iter().any(|e| {
                        e.vehicle_id == t.id.vehicle
                            && e.thruster_id == t.id.thruster
                            && e.event_sequence == last
                    })
            })
            .map(|t| {
                let (_, s) = &final_status[&t.id.stream()];
                format!(
                    "{} (last {} on {})",
                    t.id, s.last_event_sequence, s.instance_id
                )
            })
            .collect()
    };
    let seen = poll_until_async(Duration::from_secs(15), || async {
        let seen = snapshot(events);
        missing(&seen).is_empty().then_some(seen)
    })
    .await
    .unwrap_or_else(|| {
        panic!(
            "last events never arrived: {:?}",
            missing(&snapshot(events))
        )
    });
    let history = fleetdiag::watch::query_history(consumer, keys::ALL_HISTORY)
        .await
        .expect("history");
    let mut faulty_with_events = 0;
    for t in fleet {
        let mine =
            |e: &&v1::FaultEvent| e.vehicle_id == t.id.vehicle && e.thruster_id == t.id.thruster;
        let live: Vec<u64> = seen.iter().filter(mine).map(|e| e.event_sequence).collect();
        let last = final_status[&t.id.stream()].1.last_event_sequence;
        let mut sorted = live.clone();
        sorted.sort_unstable();
        let expected: Vec<u64> = (1..=last).collect();
        assert_eq!(sorted, expected, "{}: events seen {live:?}", t.id);
        // A bank that went on from a stale state (a member that held the
        // thruster without its data) would clear a fault already cleared.
        let mut states: Vec<(u64, i32)> = seen
            .iter()
            .filter(mine)
            .map(|e| (e.event_sequence, e.to_state))
            .collect();
        states.sort_unstable();
        let cleared = v1::DiagnosisState::Cleared as i32;
        assert!(
            !states
                .windows(2)
                .any(|w| w[0].1 == cleared && w[1].1 == cleared),
            "{}: cleared twice in a row: {states:?}",
            t.id
        );
        let stored: Vec<u64> = history
            .iter()
            .filter(mine)
            .map(|e| e.event_sequence)
            .collect();
        assert_eq!(stored, expected, "{}: history", t.id);
        if !t.run.faults.is_empty() && last > 0 {
            faulty_with_events += 1;
        }
    }
    faulty_with_events
}

/// Copies the members' logs to `$CARGO_TARGET_TMPDIR` for a failed run.
pub(crate) fn keep_logs(dir: &Path) -> std::io::Result<()> {
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cluster-logs");
    std::fs::create_dir_all(&out)?;
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "log") {
            std::fs::copy(&path, out.join(path.file_name().unwrap_or_default()))?;
        }
    }
    eprintln!("member logs kept in {}", out.display());
    Ok(())
}

/// Keeps the members' logs when the test fails (or `KEEP_CLUSTER_LOGS` is set).
pub(crate) struct LogsOnPanic(pub(crate) PathBuf);

impl Drop for LogsOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() || std::env::var_os("KEEP_CLUSTER_LOGS").is_some() {
            let _ = keep_logs(&self.0);
        }
    }
}

pub(crate) fn count_owned(owners: &BTreeMap<String, String>, member: &str) -> usize {
    owners.values().filter(|o| *o == member).count()
}

pub(crate) fn moved(
    before: &BTreeMap<String, String>,
    after: &BTreeMap<String, String>,
) -> Vec<String> {
    before
        .iter()
        .filter(|(v, o)| after.get(*v) != Some(*o))
        .map(|(v, _)| v.clone())
        .collect()
}
