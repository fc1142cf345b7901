//! Latency from the put that completes a fault's isolation to its
//! `FaultEvent`, under background load.

use super::*;

/// One latency run: the isolation events' latency, and the load as it was
/// offered and taken.
pub(super) struct LatencyRun {
    pub(super) p50_ms: f64,
    pub(super) p99_ms: f64,
    pub(super) max_ms: f64,
    pub(super) events: usize,
    /// Samples put per second of the publishing loop, all streams.
    offered_samples_per_s: f64,
    /// Samples put but not accepted by the service.
    lost_samples: u64,
}

impl LatencyRun {
    pub(super) fn line(&self) -> String {
        format!(
            "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} events; {:.0} samples/s offered, {} lost)",
            self.p50_ms,
            self.p99_ms,
            self.max_ms,
            self.events,
            self.offered_samples_per_s,
            self.lost_samples
        )
    }
}

/// One put of the latency run: publisher (faulty thrusters first, then the
/// background), payload, and the faulty thruster whose isolating batch it
/// is, if any.
type Scheduled = (usize, Vec<u8>, Option<usize>);

/// Latency of isolation events: `faulty` thrusters with a torque step at
/// staggered onsets, plus `background_rate` healthy samples/s; the service's
/// event store in memory, or in a file under `store_dir` (every event then
/// waits for its commit).
pub(super) async fn latency(
    faulty: usize,
    background_rate: f64,
    store_dir: Option<&std::path::Path>,
    realtime_priority: u8,
) -> LatencyRun {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let store = store_dir.map(|d| d.join("events.redb").display().to_string());
    let mut args = vec!["service", endpoint.as_str()];
    if let Some(s) = &store {
        args.push(s);
    }
    let child = ChildProc::spawn_env(&args, &[(REALTIME_ENV, realtime_priority.to_string())]);
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    let arrivals: Arc<Mutex<Vec<(String, Instant)>>> = Arc::default();
    let a = arrivals.clone();
    let _sub = session
        .declare_subscriber(keys::ALL_EVENTS)
        .callback(move |s| {
            let now = Instant::now();
            if let Ok(e) = codec::decode_event(&s.payload().to_bytes())
                && e.to_state == v1::DiagnosisState::Isolated as i32
            {
                a.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .push((e.thruster_id.clone(), now));
            }
        })
        .await
        .expect("sub");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let batch = 100usize;
    let seconds = 3.0;
    let streams = faulty_streams(faulty, batch, seconds);
    // Background: healthy thrusters at the requested rate. Every thruster
    // sends a batch of 100 samples each 100 ms; their phases are spread, so
    // the batches of a round arrive evenly over it (not all at once), with
    // the faulty thrusters' batches among them. All payloads are encoded
    // before the clock starts, so that the publisher's CPU is the same as in
    // the capacity trials.
    let bg_thrusters = if background_rate > 0.0 { 1000 } else { 0 };
    let bg = Payloads::new(bg_thrusters.max(1), batch, "bg-");
    let rounds = (seconds * 10.0) as usize; // 10 batches of 100 per second at 1 kHz
    let bg_per_round = if bg_thrusters > 0 {
        ((background_rate / 10.0) / batch as f64).round() as usize
    } else {
        0
    };
    let mut keys: Vec<String> = streams.iter().map(|s| s.0.clone()).collect();
    keys.extend(bg.keys.iter().cloned());
    let pubs = publishers(&session, &keys).await;
    let schedule = schedule(&streams, &bg, rounds, bg_per_round);
    let sent_samples = schedule.iter().map(Vec::len).sum::<usize>() as u64 * batch as u64;
    let start = Instant::now();
    let sent_at = put_schedule(&pubs, schedule, faulty).await;
    let offered_samples_per_s = sent_samples as f64 / start.elapsed().as_secs_f64();
    let accepted = wait_accepted(&session, sent_samples, Duration::from_secs(5)).await;
    let arrivals = arrivals.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let lat = latencies_ms(&sent_at, &arrivals);
    let pct = |p: f64| {
        lat.get(((lat.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let result = LatencyRun {
        p50_ms: pct(0.5),
        p99_ms: pct(0.99),
        max_ms: lat.last().copied().unwrap_or(f64::NAN),
        events: lat.len(),
        offered_samples_per_s,
        lost_samples: sent_samples.saturating_sub(accepted),
    };
    let _ = session.close().await;
    child.finish();
    result
}

/// A faulty thruster's stream: its key, its encoded batches, and the index
/// of the batch that completes its isolation.
type FaultyStream = (String, Vec<Vec<u8>>, usize);

/// `faulty` thrusters with a torque step at staggered onsets, simulated
/// with the plant, and replayed offline through the same core to find the
/// batch that completes isolation.
fn faulty_streams(faulty: usize, batch: usize, seconds: f64) -> Vec<FaultyStream> {
    let mut streams = Vec::new();
    for k in 0..faulty {
        let onset = 1.0 + (k as f64 * 0.017) % 1.5;
        let mut run = ThrusterRun::paper(
            vec![FaultSpec::step(FaultKind::Torque, 0.1, onset, None)],
            1000.0,
        );
        run.input_v = Signal::constant(5.0);
        run.duration_s = seconds;
        run.epoch_ns = EPOCH_NS;
        let id = ThrusterId::new("lat", &format!("f{k}")).expect("id");
        let records: Vec<_> = run.sampler().collect();
        let mut bank =
            Bank::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("bank");
        let mut isolating = usize::MAX;
        for (i, r) in records.iter().enumerate() {
            let out = bank.step(&r.sample).expect("sample");
            if out
                .transition
                .is_some_and(|t| matches!(t.to, DiagnosisState::Isolated(_)))
            {
                isolating = i / batch;
                break;
            }
        }
        let batches: Vec<Vec<u8>> = records
            .chunks(batch)
            .enumerate()
            .map(|(j, c)| codec::encode(&fleetdiag_sim::publish::batch(&id, j as u64, c)))
            .collect();
        streams.push((id.measurements_key(), batches, isolating));
    }
    streams
}

/// The puts of every round (100 ms): `bg_per_round` background batches,
/// and each faulty stream's batch of the round spread evenly among them.
/// Publisher indices: the faulty streams first, then the background.
fn schedule(
    streams: &[FaultyStream],
    bg: &Payloads,
    rounds: usize,
    bg_per_round: usize,
) -> Vec<Vec<Scheduled>> {
    let faulty = streams.len();
    let mut schedule: Vec<Vec<Scheduled>> = Vec::with_capacity(rounds);
    let mut bg_j = vec![0u64; bg.ids.len()];
    let mut bg_k = 0usize;
    for round in 0..rounds {
        let mut msgs: Vec<Scheduled> = (0..bg_per_round)
            .map(|_| {
                let k = bg_k % bg.ids.len();
                bg_k += 1;
                bg_j[k] += 1;
                (faulty + k, bg.encode(k, bg_j[k] - 1), None)
            })
            .collect();
        let faulty_now: Vec<_> = streams
            .iter()
            .enumerate()
            .filter_map(|(f, (_, batches, isolating))| {
                batches
                    .get(round)
                    .map(|b| (f, b.clone(), (round == *isolating).then_some(f)))
            })
            .collect();
        let n = faulty_now.len();
        for (i, m) in faulty_now.into_iter().enumerate().rev() {
            let at = i * (msgs.len() + n) / n.max(1);
            msgs.insert(at.min(msgs.len()), m);
        }
        schedule.push(msgs);
    }
    schedule
}

/// Puts the rounds at 10 per second, each round's puts evenly over it;
/// returns when each faulty thruster's isolating batch was put.
async fn put_schedule(
    pubs: &[Publisher<'static>],
    schedule: Vec<Vec<Scheduled>>,
    faulty: usize,
) -> Vec<Option<Instant>> {
    let mut sent_at: Vec<Option<Instant>> = vec![None; faulty];
    let start = Instant::now();
    for (round, msgs) in schedule.into_iter().enumerate() {
        let per_msg = 0.1 / msgs.len().max(1) as f64;
        for (i, (key, payload, isolating)) in msgs.into_iter().enumerate() {
            if i % 16 == 0 {
                let due = Duration::from_secs_f64(round as f64 / 10.0 + i as f64 * per_msg);
                let now = start.elapsed();
                if due > now + Duration::from_micros(200) {
                    tokio::time::sleep(due - now).await;
                }
            }
            if let Some(f) = isolating {
                sent_at[f] = Some(Instant::now());
            }
            pubs[key].put(payload).await.expect("put");
        }
    }
    sent_at
}

/// Each faulty thruster's latency, ms, from the put of its isolating batch
/// to the arrival of its isolation event (`f{k}`), sorted.
fn latencies_ms(sent_at: &[Option<Instant>], arrivals: &[(String, Instant)]) -> Vec<f64> {
    let mut lat: Vec<f64> = Vec::new();
    for (f, t0) in sent_at.iter().enumerate() {
        let name = format!("f{f}");
        if let (Some(t0), Some((_, t1))) = (t0, arrivals.iter().find(|(n, _)| *n == name)) {
            lat.push(t1.duration_since(*t0).as_secs_f64() * 1e3);
        }
    }
    lat.sort_by(f64::total_cmp);
    lat
}
