//! Issue 6, item 5: a `fleetdiag run` process offered many times what it can
//! process. Memory stays bounded, the overflow is dropped and counted exactly
//! as documented (`queue_full`, and a sequence gap on the thruster), status
//! queries are answered throughout, and once the load is normal again nothing
//! is lost and a fault is diagnosed as usual. Under normal scheduling, and
//! again with `realtime_priority = 10` (the shipped deploy setting) where the
//! test may use it.

use std::time::{Duration, Instant};

use fleetdiag::proto::codec;
use fleetdiag::proto::keys::{self, ThrusterId};
use fleetdiag::proto::v1;
use fleetdiag_fdi::{FaultKind, ThrusterParams};
use fleetdiag_sim::publish::batch;
use fleetdiag_sim::scenario::{FaultSpec, Signal, ThrusterRun};
use fleetdiag_testkit::loopback;
use zenoh::qos::CongestionControl;

use fleetdiag_testkit::process::{Process, metric, metrics_service_config, rss_bytes, visible};

const THRUSTERS: usize = 100;
/// Samples per batch in the overload (the largest batch the schema allows).
const BATCH: usize = 1000;
const EPOCH_NS: i64 = 1_800_000_000_000_000_000;
const INPUT_V: f64 = 5.0;

/// One thruster's stream of steady-state samples with jittered sample times
/// (0.9 ms / 1.1 ms alternating, as a gateway's clock would give them): the
/// costliest valid input for the bank, which recomputes its interval
/// constants at every sample.
struct Stream {
    id: ThrusterId,
    template: v1::MeasurementBatch,
    sequence: u64,
    t_ns: i64,
    sent: u64,
}

impl Stream {
    fn new(i: usize) -> Self {
        let id = ThrusterId::new("auv-1", &format!("t{i:03}")).expect("id");
        let (omega, current) = ThrusterParams::PAPER.steady_state(INPUT_V, 0.0);
        let template = v1::MeasurementBatch {
            vehicle_id: id.vehicle.clone(),
            thruster_id: id.thruster.clone(),
            sequence: 0,
            t_ns: vec![0; BATCH],
            input_v: vec![INPUT_V; BATCH],
            omega_rad_s: vec![omega; BATCH],
            current_a: vec![current; BATCH],
            eta_m_s: vec![0.0; BATCH],
        };
        Self {
            id,
            template,
            sequence: 0,
            t_ns: EPOCH_NS,
            sent: 0,
        }
    }

    fn next_payload(&mut self) -> Vec<u8> {
        for (k, t) in self.template.t_ns.iter_mut().enumerate() {
            self.t_ns += if k % 2 == 0 { 900_000 } else { 1_100_000 };
            *t = self.t_ns;
        }
        self.template.sequence = self.sequence;
        self.sequence += 1;
        self.sent += 1;
        codec::encode(&self.template)
    }
}

async fn statuses(session: &zenoh::Session) -> Vec<v1::ThrusterStatus> {
    fleetdiag::watch::query_status(session, keys::ALL_STATUS)
        .await
        .expect("status query")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_drops_and_counts_stays_bounded_and_responsive_and_recovers() {
    overload(0).await;
    // The same guarantees with the shipped deploy setting, where this
    // process may use it (one after the other: two floods at once would
    // each get half the cores).
    if fleetdiag::scheduling::permitted(10) {
        overload(10).await;
    } else {
        println!("realtime_priority = 10 not permitted here: that case skipped");
    }
}

/// The service and the two client sessions of one case, with a publisher
/// per stream, every bank built.
///
/// Fields drop in order: the sessions before the service, the service
/// before its directory.
struct Rig {
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    streams: Vec<Stream>,
    consumer: zenoh::Session,
    /// The publishers' session.
    _publisher: zenoh::Session,
    metrics_addr: String,
    pid: u32,
    _service: Process,
    _dir: tempfile::TempDir,
}

/// What the flood showed, and where the counters stood once it drained.
struct Flood {
    /// Status query latencies and how many statuses each answered.
    latencies: Vec<(Duration, usize)>,
    /// The service's RSS at each query, bytes.
    rss: Vec<u64>,
    rss_base: u64,
    /// Batches sent in the flood, and the rates offered and processed.
    overload_sent: u64,
    offered: f64,
    processed: f64,
    /// Batches dropped (`queue_full`) and samples accepted once drained.
    dropped: f64,
    accepted: f64,
}

/// The whole case, the service at `realtime_priority`.
async fn overload(realtime_priority: u8) {
    let mut rig = rig(realtime_priority).await;
    let flood = flood(&mut rig).await;
    check_flood(&rig, &flood, realtime_priority);
    recover(&mut rig, &flood).await;
}

/// The service (one worker, 256-batch queue) with every stream's bank built.
async fn rig(realtime_priority: u8) -> Rig {
    let dir = tempfile::tempdir().expect("dir");
    let endpoint = loopback::endpoint().expect("endpoint");
    let (config, metrics_addr) = metrics_service_config(
        dir.path(),
        &endpoint,
        "overload-1",
        &format!(
            "workers = 1\nqueue_capacity = 256\nrealtime_priority = {realtime_priority}\nmax_thrusters_per_vehicle = {THRUSTERS}\n"
        ),
    );
    let service = Process::service(env!("CARGO_BIN_EXE_fleetdiag"), &config);
    let pid = service.pid();
    let open = |c| async move { zenoh::open(c).await.expect("open") };
    let publisher = open(loopback::config("peer", None, Some(&endpoint)).expect("config")).await;
    let consumer = open(loopback::config("peer", None, Some(&endpoint)).expect("config")).await;
    for session in [&publisher, &consumer] {
        visible(session, "overload-1").await;
    }
    let mut streams: Vec<Stream> = (0..THRUSTERS).map(Stream::new).collect();
    let mut publishers = Vec::new();
    for s in &streams {
        publishers.push(
            publisher
                .declare_publisher(s.id.measurements_key())
                .congestion_control(CongestionControl::Block)
                .await
                .expect("publisher"),
        );
    }

    // Warm: one batch each, every bank built (paced: building a bank is a
    // model synthesis, slow beside a step, and this is not the overload yet).
    for (s, p) in streams.iter_mut().zip(&publishers) {
        p.put(s.next_payload()).await.expect("put");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let deadline = Instant::now() + Duration::from_secs(20);
    while statuses(&consumer).await.len() < THRUSTERS {
        assert!(
            Instant::now() < deadline,
            "banks not built: {} statuses, {} batches, {} rejected",
            statuses(&consumer).await.len(),
            metric(&metrics_addr, "fleetdiag_batches_total"),
            metric(&metrics_addr, "fleetdiag_input_rejected_total")
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Rig {
        publishers,
        streams,
        consumer,
        _publisher: publisher,
        metrics_addr,
        pid,
        _service: service,
        _dir: dir,
    }
}

/// Overload: as fast as the publisher can put, for 4 s, while a consumer
/// queries every status every 100 ms and the service's RSS is sampled;
/// then until the queue has drained.
async fn flood(rig: &mut Rig) -> Flood {
    let rss_base = rss_bytes(rig.pid);
    let (probe, probe_metrics, pid) = (rig.consumer.clone(), rig.metrics_addr.clone(), rig.pid);
    let probing = tokio::spawn(async move {
        let mut latencies = Vec::new();
        let mut rss = Vec::new();
        let mut depths = Vec::new();
        let end = Instant::now() + Duration::from_secs(4);
        while Instant::now() < end {
            let t = Instant::now();
            let n = statuses(&probe).await.len();
            latencies.push((t.elapsed(), n));
            rss.push(rss_bytes(pid));
            depths.push(metric(&probe_metrics, "fleetdiag_queue_depth"));
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        (latencies, rss, depths)
    });
    let metrics_addr = &rig.metrics_addr;
    let started = Instant::now();
    let accepted_before = metric(metrics_addr, "fleetdiag_samples_accepted_total");
    while started.elapsed() < Duration::from_secs(4) {
        for (s, p) in rig.streams.iter_mut().zip(&rig.publishers) {
            p.put(s.next_payload()).await.expect("put");
        }
    }
    let offered_s = started.elapsed().as_secs_f64();
    let accepted_during =
        metric(metrics_addr, "fleetdiag_samples_accepted_total") - accepted_before;
    let (latencies, rss, depths) = probing.await.expect("probe");
    // The queue-depth gauge shows the backlog (it once read 0 throughout).
    let deepest = depths.iter().copied().fold(0.0, f64::max);
    assert!(
        deepest >= 128.0,
        "queue depth during the flood peaked at {deepest} of 256: {depths:?}"
    );
    let overload_sent: u64 = rig.streams.iter().map(|s| s.sent - 1).sum();

    // Let the queue drain.
    let mut accepted = -1.0;
    loop {
        tokio::time::sleep(Duration::from_millis(300)).await;
        let now = metric(metrics_addr, "fleetdiag_samples_accepted_total");
        if now == accepted {
            break;
        }
        accepted = now;
    }
    Flood {
        latencies,
        rss,
        rss_base,
        overload_sent,
        offered: overload_sent as f64 * BATCH as f64 / offered_s,
        processed: accepted_during / offered_s,
        dropped: metric(
            metrics_addr,
            "fleetdiag_input_rejected_total{reason=\"queue_full\"}",
        ),
        accepted,
    }
}

/// Every batch of the flood processed or dropped and counted, status
/// queries answered promptly throughout, memory bounded.
fn check_flood(rig: &Rig, flood: &Flood, realtime_priority: u8) {
    let Flood {
        latencies,
        rss,
        rss_base,
        dropped,
        ..
    } = flood;
    let batches = metric(&rig.metrics_addr, "fleetdiag_batches_total");
    let rss_max = rss.iter().copied().max().unwrap_or(0);
    let rss_mid = rss.get(rss.len() / 4).copied().unwrap_or(0);
    let rss_end = rss.last().copied().unwrap_or(0);
    let worst = latencies.iter().map(|(d, _)| *d).max().unwrap_or_default();
    println!(
        "overload (realtime_priority = {realtime_priority}): offered {:.2} M samples/s, processed {:.2} M/s ({:.1}× overload); {} of {} batches dropped (queue_full); \
         status queries: {} answered, worst {:.1} ms; RSS base {:.1} MB, max {:.1} MB, at 1 s {:.1} MB, at 4 s {:.1} MB",
        flood.offered / 1e6,
        flood.processed / 1e6,
        flood.offered / flood.processed,
        dropped,
        flood.overload_sent,
        latencies.len(),
        worst.as_secs_f64() * 1e3,
        *rss_base as f64 / 1e6,
        rss_max as f64 / 1e6,
        rss_mid as f64 / 1e6,
        rss_end as f64 / 1e6,
    );
    // An overload happened: the queues overflowed (`dropped > 0`, below) and
    // backed up (`deepest`, in `flood`). How many times the capacity was
    // offered depends on the machine: printed here, measured by the bench.
    // Every batch sent was processed or dropped and counted: nothing vanished.
    let sent_total: u64 = rig.streams.iter().map(|s| s.sent).sum();
    assert_eq!(batches + dropped, sent_total as f64);
    assert!(*dropped > 0.0);
    // Responsive: every query answered with every thruster, promptly.
    assert!(latencies.iter().all(|(_, n)| *n == THRUSTERS));
    assert!(
        worst < Duration::from_secs(2),
        "status query took {worst:?}"
    );
    // Bounded: the queue holds 256 batches (10 MB of 1000-sample payloads); no growth with the flood's length.
    assert!(
        rss_max < rss_base + 64_000_000,
        "RSS {rss_base} → {rss_max}"
    );
    assert!(
        rss_end < rss_mid + 8_000_000,
        "RSS grew {rss_mid} → {rss_end}"
    );
}

/// Recovery: normal load (1 kHz per thruster, paced), a torque fault on
/// t000 from 0.5 s; sample times continue after a 1 s pause, sequence
/// numbers continue. Nothing is dropped, every sample is accounted for,
/// and the fault is diagnosed as usual.
async fn recover(rig: &mut Rig, flood: &Flood) {
    let runs = recovery_runs(&rig.streams);
    let consumer = &rig.consumer;
    let metrics_addr = &rig.metrics_addr;
    let (_ev, events) =
        fleetdiag_testkit::collect(consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let recovery_started = Instant::now();
    let mut recovery_samples = 0u64;
    for (k, round) in (0..runs[0].len()).step_by(100).enumerate() {
        for ((s, p), records) in rig.streams.iter_mut().zip(&rig.publishers).zip(&runs) {
            let chunk = &records[round..(round + 100).min(records.len())];
            let b = batch(&s.id, s.sequence, chunk);
            s.sequence += 1;
            s.sent += 1;
            recovery_samples += chunk.len() as u64;
            p.put(codec::encode(&b)).await.expect("put");
        }
        let due = recovery_started + Duration::from_millis(100 * (k as u64 + 1));
        tokio::time::sleep_until(due.into()).await;
    }
    let expected_total = flood.accepted + recovery_samples as f64;
    let deadline = Instant::now() + Duration::from_secs(20);
    while metric(metrics_addr, "fleetdiag_samples_accepted_total") < expected_total {
        assert!(
            Instant::now() < deadline,
            "recovery samples not all accepted"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(
        metric(
            metrics_addr,
            "fleetdiag_input_rejected_total{reason=\"queue_full\"}"
        ),
        flood.dropped,
        "nothing dropped at normal load"
    );
    // Per thruster: accepted + batches counted lost = all that was sent.
    let all = statuses(consumer).await;
    for s in &all {
        let st = rig
            .streams
            .iter()
            .find(|x| x.id.thruster == s.thruster_id)
            .expect("known");
        let recovery = runs[0].len() as u64;
        let overload_batches = st.sent - recovery.div_ceil(100);
        assert_eq!(
            s.samples_accepted,
            (overload_batches - fleetdiag::watch::rejected(s, "sequence_gap")) * BATCH as u64
                + recovery,
            "{s:?}"
        );
    }
    // Diagnosis as usual: the fault found and sized, nobody else flagged.
    let t0 = all.iter().find(|s| s.thruster_id == "t000").expect("t000");
    assert_eq!(t0.state, v1::DiagnosisState::Isolated as i32, "{t0:?}");
    assert!((t0.torque_nm - 0.05).abs() < 0.05 * 0.05, "{t0:?}");
    let events = events.lock().unwrap_or_else(|p| p.into_inner()).clone();
    assert!(
        events.iter().all(|e| e.thruster_id == "t000"),
        "false faults after the overload: {events:?}"
    );
    assert!(
        all.iter()
            .all(|s| s.thruster_id == "t000" || s.events_published == 0)
    );
}

/// Each stream's recovery samples: 2 s of the paper's plant at 1 kHz under
/// a constant input, a 0.05 N·m torque on t000 from 0.5 s, 1 s after the
/// flood's last sample.
fn recovery_runs(streams: &[Stream]) -> Vec<Vec<fleetdiag_sim::scenario::Record>> {
    streams
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let faults = if i == 0 {
                vec![FaultSpec::step(FaultKind::Torque, 0.05, 0.5, None)]
            } else {
                vec![]
            };
            let mut run = ThrusterRun::paper(faults, 1000.0);
            run.input_v = Signal::constant(INPUT_V);
            run.duration_s = 2.0;
            run.epoch_ns = s.t_ns + 1_000_000_000;
            let mut records = Vec::new();
            run.simulate(|r| records.push(*r));
            records
        })
        .collect()
}
