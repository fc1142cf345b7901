//! `fleetdiag-bench`: the whole pipeline against raw Zenoh, on loopback,
//! publisher and receiver in separate processes (this binary re-executes
//! itself as the receiver: `sink` for the raw baseline, `service` for the
//! real service).
//!
//! `cargo run --release -p fleetdiag-tests --bin fleetdiag-bench -- [--quick] [--repeat N] [--json bench.json]`
//!
//! 1. raw Zenoh: pre-encoded `MeasurementBatch`es as fast as the transport
//!    takes them (blocking congestion control), to a subscriber that only
//!    counts, and to one that also decodes;
//! 2. the service: the same payloads, paced, searching the highest rate with
//!    zero loss (accepted == sent) for batch sizes 1, 10, 100 and 100, 1,000,
//!    10,000 thrusters;
//! 3. latency from the put of the batch that completes a fault's isolation to
//!    the arrival of its `FaultEvent`, at light load and at 30–80% of
//!    capacity (event store in memory), and at light load with the store in
//!    a file;
//! 4. RSS of the service with 1,000 and 10,000 banks; CPU per sample by
//!    thread class of the service and of the raw count-only subscriber on
//!    the same paced stream (`cpu.rs`);
//! 5. `Bank::step` and batch decoding in this process.
//!
//! With `--repeat N` every figure but memory is measured N times and shown
//! as median [min–max]: this machine's figures move by tens of percent from
//! run to run. Single figures: `core` (in-process step and decode;
//! `core-loop RUNS [healthy|jitter]` for a profiler),
//! `cpu BATCH THRUSTERS RATE [telemetry]` (CPU per sample by thread
//! class; `telemetry`: jittered sample times, noise, a moving vehicle),
//! `latency RATE` (RATE background samples/s), `group BATCH THRUSTERS
//! MEMBERS` (a service group through a router), `quota-memory [IDS]`
//! (one vehicle naming new thruster ids beyond its quota),
//! `blast`/`sink`/`service`
//! (the parts, for profiling), and `report BENCH.json --into
//! docs/performance.md` (the figures of a `--json` run, regenerated into
//! the document).

mod cpu;
mod group;
mod report;

use std::io::{BufRead, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleetdiag::config::ServiceConfig;
use fleetdiag_fdi::{
    Bank, BankConfig, BankDesign, DiagnosisState, FaultKind, Sample, ThrusterParams,
};
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1::{self, MeasurementBatch};
use fleetdiag_sim::publish::measurement_publisher;
use fleetdiag_sim::scenario::{FaultSpec, Signal, ThrusterRun};
use zenoh::pubsub::Publisher;

/// The `service` child's `SCHED_FIFO` priority (0: normal), applied as
/// `fleetdiag run` applies `service.realtime_priority`: before its runtime.
const REALTIME_ENV: &str = "FLEETDIAG_BENCH_REALTIME";
/// The priority of the real-time latency rows (the shipped deploy config's).
const BENCH_REALTIME_PRIORITY: u8 = 10;

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;
const PERIOD_NS: i64 = 1_000_000;

fn free_port() -> u16 {
    fleetdiag::link::free_port().expect("free port")
}

fn zconfig(listen: Option<&str>, connect: Option<&str>) -> zenoh::Config {
    fleetdiag::link::Link::loopback("peer", listen, connect)
        .zenoh_config()
        .expect("config")
}

fn rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// Bytes the C allocator has handed out and not had back (glibc's
/// `mallinfo2`: in-use chunks plus mmapped blocks): the live heap, which
/// unlike the RSS does not count memory freed but kept by the allocator.
#[allow(unsafe_code)]
fn heap_in_use_bytes() -> u64 {
    #[repr(C)]
    struct Mallinfo2 {
        arena: usize,
        ordblks: usize,
        smblks: usize,
        hblks: usize,
        hblkhd: usize,
        usmblks: usize,
        fsmblks: usize,
        uordblks: usize,
        fordblks: usize,
        keepcost: usize,
    }
    unsafe extern "C" {
        fn mallinfo2() -> Mallinfo2;
    }
    // SAFETY: mallinfo2 (glibc ≥ 2.33) takes nothing and returns a plain
    // struct by value; it only reads the allocator's statistics.
    let info = unsafe { mallinfo2() };
    (info.uordblks + info.hblkhd) as u64
}

/// Answers a child's memory questions on stdin: `rss` and `heap` (bytes).
fn answer_memory_query(line: &str) {
    let answer = match line.trim() {
        "rss" => rss_bytes(),
        "heap" => heap_in_use_bytes(),
        _ => return,
    };
    println!("{answer}");
    let _ = std::io::stdout().flush();
}

// ---------------------------------------------------------------- children

/// `sink ENDPOINT count|decode THRUSTERS PREFIX`: counts messages (and
/// decoded samples) until told `report` on stdin. It first declares the
/// measurement keys of [`Payloads::new`]`(THRUSTERS, _, PREFIX)`, as the
/// service declares those of its streams, so that zenoh routes each
/// message on a cached route in both.
async fn sink(endpoint: &str, decode: bool, thrusters: usize, prefix: &str) {
    let session = zenoh::open(zconfig(Some(endpoint), None))
        .await
        .expect("open");
    let mut declared = Vec::with_capacity(thrusters);
    for key in Payloads::new(thrusters, 1, prefix).keys {
        declared.push(session.declare_keyexpr(key).await.expect("declare"));
    }
    let msgs = Arc::new(AtomicU64::new(0));
    let samples = Arc::new(AtomicU64::new(0));
    let first = Arc::new(Mutex::new(None::<Instant>));
    let last = Arc::new(Mutex::new(None::<Instant>));
    let (m, s, f, l) = (msgs.clone(), samples.clone(), first.clone(), last.clone());
    let _sub = session
        .declare_subscriber(keys::ALL_MEASUREMENTS)
        .callback(move |sample| {
            let now = Instant::now();
            if decode {
                if let Ok(b) = codec::decode_batch(&sample.payload().to_bytes()) {
                    s.fetch_add(b.t_ns.len() as u64, Ordering::Relaxed);
                }
            }
            m.fetch_add(1, Ordering::Relaxed);
            f.lock()
                .unwrap_or_else(|p| p.into_inner())
                .get_or_insert(now);
            *l.lock().unwrap_or_else(|p| p.into_inner()) = Some(now);
        })
        .await
        .expect("sub");
    println!("ready");
    let _ = std::io::stdout().flush();
    let mut line = String::new();
    while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
        answer_memory_query(&line);
        if line.trim() == "report" {
            let f = *first.lock().unwrap_or_else(|p| p.into_inner());
            let l = *last.lock().unwrap_or_else(|p| p.into_inner());
            let span = match (f, l) {
                (Some(a), Some(b)) => b.duration_since(a).as_secs_f64(),
                _ => 0.0,
            };
            println!(
                "{} {} {span}",
                msgs.load(Ordering::Relaxed),
                samples.load(Ordering::Relaxed)
            );
            let _ = std::io::stdout().flush();
            msgs.store(0, Ordering::Relaxed);
            samples.store(0, Ordering::Relaxed);
            *first.lock().unwrap_or_else(|p| p.into_inner()) = None;
        }
        line.clear();
    }
}

/// `service ENDPOINT [STORE_FILE]`: the real service, with its event store
/// in memory or in a file; `rss` on stdin prints its RSS.
async fn service(endpoint: &str, store: Option<&str>) {
    let store = store.map_or(String::new(), |p| format!("[store]\npath = {p:?}\n"));
    // FLEETDIAG_BENCH_METRICS=ADDR: the service's Prometheus endpoint, to
    // watch its queues during a run (costs a little: off by default).
    if let Ok(addr) = std::env::var("FLEETDIAG_BENCH_METRICS") {
        metrics_exporter_prometheus::PrometheusBuilder::new()
            .with_http_listener(
                addr.parse::<std::net::SocketAddr>()
                    .expect("metrics address"),
            )
            .install()
            .expect("metrics listener");
    }
    // FLEETDIAG_BENCH_WORKERS and FLEETDIAG_BENCH_DECLARED: the service's
    // `service.workers` and `zenoh.declared_streams` (unset: the defaults).
    let declared = std::env::var("FLEETDIAG_BENCH_DECLARED")
        .map_or(String::new(), |n| format!("declared_streams = {n}\n"));
    // The simulated plants are their datasheets and the latency rows compare
    // with a datasheet bank in process: no commissioning window.
    // FLEETDIAG_BENCH_GROUP=NAME: a member of group NAME, a client of the
    // router at `endpoint`, with instance id FLEETDIAG_BENCH_INSTANCE.
    let (zenoh, instance, cluster) = match std::env::var(group::GROUP_ENV) {
        Ok(g) => (
            format!("mode = \"client\"\nconnect = [\"{endpoint}\"]\n"),
            std::env::var(group::INSTANCE_ENV).unwrap_or_else(|_| "member".into()),
            format!("[cluster]\ngroup = \"{g}\"\n"),
        ),
        Err(_) => (
            format!("mode = \"peer\"\nlisten = [\"{endpoint}\"]\n"),
            "bench".to_string(),
            String::new(),
        ),
    };
    let text = format!(
        "[zenoh]\n{zenoh}{declared}{cluster}[service]\ninstance_id = \"{instance}\"\nqueue_capacity = 4096\nmax_thrusters_per_vehicle = {}\nidle_timeout_s = 3600.0\nworkers = {}\n{store}\n[commissioning]\ncommission = \"off\"\n",
        // FLEETDIAG_BENCH_MAX_PER_VEHICLE: the per-vehicle bank quota (unset: 100).
        std::env::var("FLEETDIAG_BENCH_MAX_PER_VEHICLE").unwrap_or_else(|_| "100".into()),
        std::env::var("FLEETDIAG_BENCH_WORKERS").unwrap_or_else(|_| "0".into())
    );
    let config = ServiceConfig::parse(&text, "bench")
        .expect("config")
        .resolve(std::path::Path::new("."))
        .expect("resolve");
    let running = fleetdiag::service::spawn(config)
        .await
        .expect("service starts");
    println!("ready");
    let _ = std::io::stdout().flush();
    let lines = tokio::task::spawn_blocking(|| {
        let mut out = Vec::new();
        let mut line = String::new();
        while std::io::stdin().read_line(&mut line).is_ok_and(|n| n > 0) {
            answer_memory_query(&line);
            out.push(line.clone());
            line.clear();
        }
        out
    });
    let _ = lines.await;
    let _ = running.stop().await;
}

// ------------------------------------------------------------------ parent

struct ChildProc {
    child: Child,
    stdin: ChildStdin,
    stdout: std::io::BufReader<ChildStdout>,
}

impl ChildProc {
    fn spawn(args: &[&str]) -> ChildProc {
        Self::spawn_env(args, &[])
    }

    fn spawn_env(args: &[&str], env: &[(&str, String)]) -> ChildProc {
        let mut child = Command::new(std::env::current_exe().expect("exe"))
            .args(args)
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn child");
        let stdin = child.stdin.take().expect("stdin");
        let mut stdout = std::io::BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        stdout.read_line(&mut line).expect("ready line");
        assert_eq!(line.trim(), "ready", "child said {line:?}");
        ChildProc {
            child,
            stdin,
            stdout,
        }
    }

    fn ask(&mut self, what: &str) -> String {
        writeln!(self.stdin, "{what}").expect("ask");
        self.stdin.flush().expect("flush");
        let mut line = String::new();
        self.stdout.read_line(&mut line).expect("answer");
        line.trim().to_string()
    }

    fn finish(mut self) {
        drop(self.stdin);
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
    }
}

/// Pre-encoded healthy batches: thruster k, batch j carries samples
/// j·B … j·B+B−1 of a thruster resting at its equilibrium.
struct Payloads {
    keys: Vec<String>,
    ids: Vec<ThrusterId>,
    batch: usize,
    point: (f64, f64),
    /// As telemetry comes ([`Payloads::telemetry`]): sample times
    /// jittered, sensor noise, the vehicle moving.
    telemetry: bool,
}

/// Vehicle speed of the telemetry-like payloads, m/s.
const TELEMETRY_ETA_M_S: f64 = 0.3;

/// A uniform value in [−1, 1) from a stream index (splitmix64), for the
/// telemetry-like payloads' jitter and noise.
fn uniform(seed: u64) -> f64 {
    let z = fleetdiag::stable_hash::splitmix64_mix(seed.wrapping_add(0x9e37_79b9_7f4a_7c15));
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

impl Payloads {
    fn new(thrusters: usize, batch: usize, prefix: &str) -> Payloads {
        let ids: Vec<ThrusterId> = (0..thrusters)
            .map(|k| {
                ThrusterId::new(&format!("{prefix}{}", k / 100), &format!("t{}", k % 100))
                    .expect("id")
            })
            .collect();
        Payloads {
            keys: ids.iter().map(|i| i.measurements_key()).collect(),
            ids,
            batch,
            point: ThrusterParams::PAPER.steady_state(5.0, 0.0),
            telemetry: false,
        }
    }

    /// The same streams as telemetry comes: every sample time jittered by
    /// up to ±10% of the period (so every interval differs), sensor noise
    /// of ±0.003 rad/s and ±0.02 A (uniform), the vehicle at 0.3 m/s.
    fn telemetry(thrusters: usize, batch: usize, prefix: &str) -> Payloads {
        Payloads {
            point: ThrusterParams::PAPER.steady_state(5.0, TELEMETRY_ETA_M_S),
            telemetry: true,
            ..Payloads::new(thrusters, batch, prefix)
        }
    }

    fn encode(&self, k: usize, j: u64) -> Vec<u8> {
        let n = self.batch;
        let first = j * n as u64;
        let t0 = EPOCH_NS + first as i64 * PERIOD_NS;
        let (omega, current) = self.point;
        let b = if self.telemetry {
            // One seed per (thruster, sample, quantity).
            let at = |i: usize, q: u64| uniform(((k as u64) << 40 ^ (first + i as u64)) * 4 + q);
            MeasurementBatch {
                t_ns: (0..n)
                    .map(|i| {
                        let jitter = 0.1 * PERIOD_NS as f64 * at(i, 0);
                        t0 + i as i64 * PERIOD_NS + jitter as i64
                    })
                    .collect(),
                input_v: vec![5.0; n],
                omega_rad_s: (0..n).map(|i| omega + 0.003 * at(i, 1)).collect(),
                current_a: (0..n).map(|i| current + 0.02 * at(i, 2)).collect(),
                eta_m_s: vec![TELEMETRY_ETA_M_S; n],
                ..self.header(k, j)
            }
        } else {
            MeasurementBatch {
                t_ns: (0..n as i64).map(|i| t0 + i * PERIOD_NS).collect(),
                input_v: vec![5.0; n],
                omega_rad_s: vec![omega; n],
                current_a: vec![current; n],
                eta_m_s: vec![0.0; n],
                ..self.header(k, j)
            }
        };
        codec::encode(&b)
    }

    /// Batch j of thruster k without samples.
    fn header(&self, k: usize, j: u64) -> MeasurementBatch {
        MeasurementBatch {
            vehicle_id: self.ids[k].vehicle.clone(),
            thruster_id: self.ids[k].thruster.clone(),
            sequence: j,
            ..Default::default()
        }
    }

    /// Messages for `rounds` rounds starting at batch index `from`, round-robin over thrusters.
    fn rounds(&self, from: u64, rounds: u64) -> Vec<(usize, Vec<u8>)> {
        let mut out = Vec::with_capacity(self.ids.len() * rounds as usize);
        for j in from..from + rounds {
            for k in 0..self.ids.len() {
                out.push((k, self.encode(k, j)));
            }
        }
        out
    }
}

/// One publisher per key, made as `fleetdiag-sim` makes its own.
async fn publishers(session: &zenoh::Session, keys: &[String]) -> Vec<Publisher<'static>> {
    let mut out = Vec::with_capacity(keys.len());
    for k in keys {
        out.push(
            measurement_publisher(session, k.clone())
                .await
                .expect("publisher"),
        );
    }
    out
}

/// Puts the messages paced at `rate_msgs` messages/s (None: as fast as possible).
async fn blast(
    publishers: &[Publisher<'static>],
    msgs: Vec<(usize, Vec<u8>)>,
    rate_msgs: Option<f64>,
) -> f64 {
    let start = Instant::now();
    for (i, (k, payload)) in msgs.into_iter().enumerate() {
        if let Some(rate) = rate_msgs
            && i % 64 == 0
        {
            let due = Duration::from_secs_f64(i as f64 / rate);
            let now = start.elapsed();
            if due > now + Duration::from_millis(1) {
                tokio::time::sleep(due - now).await;
            }
        }
        publishers[k].put(payload).await.expect("put");
    }
    start.elapsed().as_secs_f64()
}

async fn accepted_total(session: &zenoh::Session) -> u64 {
    fleetdiag::watch::query_status(session, keys::ALL_STATUS)
        .await
        .map_or(0, |st| st.iter().map(|s| s.samples_accepted).sum())
}

async fn wait_accepted(session: &zenoh::Session, expected: u64, patience: Duration) -> u64 {
    let deadline = Instant::now() + patience;
    loop {
        let n = accepted_total(session).await;
        if n >= expected || Instant::now() > deadline {
            return n;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Samples/s that reach a bare subscriber (counting, or decoding too).
async fn raw_baseline(batch: usize, decode: bool, seconds: f64) -> f64 {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let thrusters = 1000;
    let mut child = ChildProc::spawn(&[
        "sink",
        &endpoint,
        if decode { "decode" } else { "count" },
        &thrusters.to_string(),
        "raw-",
    ]);
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads = Payloads::new(thrusters, batch, "raw-");
    let pubs = publishers(&session, &payloads.keys).await;
    // Size the run so it lasts about `seconds` at ~150k messages/s.
    let rounds = ((150_000.0 * seconds) / 1000.0).ceil() as u64;
    let msgs = payloads.rounds(0, rounds.max(1));
    let sent = msgs.len() as u64;
    blast(&pubs, msgs, None).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let answer = child.ask("report");
    let mut it = answer.split_whitespace();
    let got: u64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
    let _decoded: u64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
    let span: f64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0.0);
    let _ = session.close().await;
    child.finish();
    if got < sent {
        eprintln!("raw baseline: {got} of {sent} messages arrived");
    }
    got as f64 / span.max(1e-9) * batch as f64
}

/// Samples per second of trial in the unpaced first trial: above what the
/// service takes on this machine, so that the trial lasts at least as long
/// as a paced one (a short burst measures the ramp-up, not the rate).
const UNPACED_SAMPLES_PER_S: f64 = 12_000_000.0;

/// The first paced rate of the capacity search at `batch` samples per batch,
/// samples/s.
fn search_start(batch: usize) -> f64 {
    match batch {
        1 => 50_000.0,
        10 => 200_000.0,
        _ => 500_000.0,
    }
}

/// The highest rate at which every sample put on `pubs` (one per thruster
/// of `payloads`) is accepted, as `session` counts them in the statuses;
/// the trials start at batch `next_batch`, after `accepted_before` samples
/// were accepted. First unpaced (if nothing
/// is lost, the transport is the limit), then a bisection from `start_rate`.
async fn search_zero_loss(
    session: &zenoh::Session,
    pubs: &[Publisher<'static>],
    payloads: &Payloads,
    trial_s: f64,
    start_rate: f64,
    (mut next_batch, mut accepted_before): (u64, u64),
) -> f64 {
    let (batch, thrusters) = (payloads.batch, payloads.ids.len());
    let mut best = 0.0f64;
    let mut worst_fail = f64::INFINITY;
    let mut rate;
    // First as fast as the transport takes it, like the raw baseline: if
    // nothing is lost, the service is transport-bound and that is the figure.
    {
        let rounds = ((UNPACED_SAMPLES_PER_S * trial_s) / (batch * thrusters) as f64)
            .ceil()
            .max(1.0) as u64;
        let msgs = payloads.rounds(next_batch, rounds);
        next_batch += rounds;
        let sent = (msgs.len() * batch) as u64;
        let wall = blast(pubs, msgs, None).await;
        let total = wait_accepted(session, accepted_before + sent, Duration::from_secs(5)).await;
        let ok = total >= accepted_before + sent;
        let achieved = sent as f64 / wall;
        accepted_before = total;
        eprintln!(
            "  service B={batch:>3} K={thrusters:>5}: unpaced, achieved {achieved:>10.0}/s {}",
            if ok { "zero loss" } else { "LOSS" }
        );
        if ok {
            return achieved;
        }
        rate = start_rate.min(achieved);
    }
    for _ in 0..9 {
        let rounds = ((rate * trial_s) / (batch * thrusters) as f64)
            .ceil()
            .max(1.0) as u64;
        let msgs = payloads.rounds(next_batch, rounds);
        next_batch += rounds;
        let sent = (msgs.len() * batch) as u64;
        let rate_msgs = rate / batch as f64;
        let wall = blast(pubs, msgs, Some(rate_msgs)).await;
        let achieved = sent as f64 / wall;
        let total = wait_accepted(session, accepted_before + sent, Duration::from_secs(3)).await;
        let ok = total >= accepted_before + sent;
        accepted_before = total;
        eprintln!(
            "  service B={batch:>3} K={thrusters:>5}: target {rate:>10.0}/s achieved {achieved:>10.0}/s {}",
            if ok { "zero loss" } else { "LOSS" }
        );
        if ok && achieved >= 0.9 * rate {
            best = best.max(achieved);
            rate = if worst_fail.is_finite() {
                (rate + worst_fail) / 2.0
            } else {
                rate * 2.0
            };
        } else if ok {
            // The publisher could not go faster: the transport is the limit.
            best = best.max(achieved);
            break;
        } else {
            worst_fail = worst_fail.min(rate);
            rate = (best.max(rate / 4.0) + rate) / 2.0;
        }
        if worst_fail.is_finite() && (worst_fail - best) / worst_fail < 0.1 {
            break;
        }
    }
    best
}

/// Highest rate the service takes with zero loss, the service under
/// `SCHED_FIFO` `realtime_priority` (0: normal scheduling).
async fn service_capacity(
    batch: usize,
    thrusters: usize,
    trial_s: f64,
    start_rate: f64,
    realtime_priority: u8,
) -> f64 {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn_env(
        &["service", &endpoint],
        &[(REALTIME_ENV, realtime_priority.to_string())],
    );
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads = Payloads::new(thrusters, batch, "bench-");
    let pubs = publishers(&session, &payloads.keys).await;
    let best = search_zero_loss(&session, &pubs, &payloads, trial_s, start_rate, (0, 0)).await;
    let _ = session.close().await;
    child.finish();
    best
}

/// Latency of isolation events: `faulty` thrusters with a torque step at
/// staggered onsets, plus `background_rate` healthy samples/s; the service's
/// event store in memory, or in a file under `store_dir` (every event then
/// waits for its commit).
/// One put of the latency run: publisher (faulty thrusters first, then the
/// background), payload, and the faulty thruster whose isolating batch it
/// is, if any.
type Scheduled = (usize, Vec<u8>, Option<usize>);

/// One latency run: the isolation events' latency, and the load as it was
/// offered and taken.
struct LatencyRun {
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    events: usize,
    /// Samples put per second of the publishing loop, all streams.
    offered_samples_per_s: f64,
    /// Samples put but not accepted by the service.
    lost_samples: u64,
}

impl LatencyRun {
    fn line(&self) -> String {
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

async fn latency(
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
    // Faulty thrusters: simulated with the plant, and replayed offline
    // through the same core to find the batch that completes isolation.
    let mut streams: Vec<(String, Vec<Vec<u8>>, usize)> = Vec::new();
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
    let mut sent_at: Vec<Option<Instant>> = vec![None; faulty];
    let sent_samples = schedule.iter().map(Vec::len).sum::<usize>() as u64 * batch as u64;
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
    let offered_samples_per_s = sent_samples as f64 / start.elapsed().as_secs_f64();
    let accepted = wait_accepted(&session, sent_samples, Duration::from_secs(5)).await;
    let arrivals = arrivals.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let mut lat: Vec<f64> = Vec::new();
    for (f, t0) in sent_at.iter().enumerate() {
        let name = format!("f{f}");
        if let (Some(t0), Some((_, t1))) = (t0, arrivals.iter().find(|(n, _)| *n == name)) {
            lat.push(t1.duration_since(*t0).as_secs_f64() * 1e3);
        }
    }
    lat.sort_by(f64::total_cmp);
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

async fn memory() -> (u64, u64, u64) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut child = ChildProc::spawn(&["service", &endpoint]);
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let base: u64 = child.ask("rss").parse().unwrap_or(0);
    let mut at = Vec::new();
    let mut seen = 0usize;
    for n in [1000usize, 10_000] {
        // Two batches of 10 samples for each thruster not seen yet: a bank
        // each, made by the first; the second, once the workers have
        // declared the keys (at their 250 ms tick, after the stream count
        // held still for one; while the streams are within
        // zenoh.declared_streams), leaves its cached route in zenoh's
        // tables, as any stream's further batches would.
        let p = Payloads::new(n, 10, "mem-");
        let pubs = publishers(&session, &p.keys).await;
        for j in 0..2 {
            let msgs: Vec<(usize, Vec<u8>)> = (seen..n).map(|k| (k, p.encode(k, j))).collect();
            blast(&pubs, msgs, None).await;
            let expected = seen * 20 + (n - seen) * 10 * (j as usize + 1);
            wait_accepted(&session, expected as u64, Duration::from_secs(20)).await;
            if j == 0 {
                tokio::time::sleep(Duration::from_millis(600)).await;
            }
        }
        seen = n;
        at.push(child.ask("rss").parse::<u64>().unwrap_or(0));
    }
    let _ = session.close().await;
    child.finish();
    (base, at[0], at[1])
}

/// RSS of a service with the default quota (32 banks per vehicle, all
/// taken by the vehicle's first thrusters) before and after the vehicle
/// names `ids` new thruster ids, twice over (id cycling).
async fn quota_memory(ids: usize) -> IdCycling {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn_env(
        &["service", &endpoint],
        &[("FLEETDIAG_BENCH_MAX_PER_VEHICLE", "32".to_string())],
    );
    cycle_ids(child, &endpoint, ids, true).await
}

/// The same traffic to a bare count-only subscriber: what zenoh itself
/// keeps of keys it has seen.
async fn raw_key_memory(ids: usize) -> IdCycling {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn(&["sink", &endpoint, "count", "0", "none-"]);
    cycle_ids(child, &endpoint, ids, false).await
}

/// The receiver's RSS and live heap (bytes) after the warm-up and after
/// each round of new ids.
#[derive(Debug, Clone, Copy)]
struct IdCycling {
    rss: [u64; 3],
    heap: [u64; 3],
}

impl IdCycling {
    /// Growth over the warm-up, kB: (RSS, heap) after each round.
    fn growth_kb(&self) -> [(f64, f64); 2] {
        let kb = |v: [u64; 3], i: usize| (v[i] as f64 - v[0] as f64) / 1e3;
        [1, 2].map(|i| (kb(self.rss, i), kb(self.heap, i)))
    }
}

/// One vehicle's warm-up on 32 thrusters, then `ids` new thruster ids
/// twice: the receiver's RSS and heap after the warm-up and each round.
async fn cycle_ids(mut child: ChildProc, endpoint: &str, ids: usize, service: bool) -> IdCycling {
    let session = zenoh::open(zconfig(None, Some(endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let batch = |j: i64| MeasurementBatch {
        sequence: j as u64,
        t_ns: (0..10)
            .map(|i| EPOCH_NS + (j * 10 + i) * PERIOD_NS)
            .collect(),
        input_v: vec![5.0; 10],
        omega_rad_s: vec![100.0; 10],
        current_a: vec![1.0; 10],
        eta_m_s: vec![0.0; 10],
        ..Default::default()
    };
    // Warm-up: as many batches as the measured rounds send, to the vehicle's
    // 32 admitted thrusters, so that the transport's receive buffers and the
    // allocator have grown to the traffic before the base is read.
    for j in 0..(2 * ids / 32) as i64 {
        for k in 0..32 {
            let id = ThrusterId::new("cycler", &format!("t{k}")).expect("id");
            session
                .put(id.measurements_key(), codec::encode(&batch(j)))
                .await
                .expect("put");
        }
    }
    if service {
        wait_accepted(
            &session,
            (2 * ids / 32 * 32 * 10) as u64,
            Duration::from_secs(10),
        )
        .await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut rss = [0u64; 3];
    let mut heap = [0u64; 3];
    rss[0] = child.ask("rss").parse().unwrap_or(0);
    heap[0] = child.ask("heap").parse().unwrap_or(0);
    for round in 0..2 {
        for k in 0..ids {
            let id = ThrusterId::new("cycler", &format!("r{round}-t{k}")).expect("id");
            session
                .put(id.measurements_key(), codec::encode(&batch(0)))
                .await
                .expect("put");
        }
        tokio::time::sleep(Duration::from_millis(1000)).await;
        rss[round + 1] = child.ask("rss").parse().unwrap_or(0);
        heap[round + 1] = child.ask("heap").parse().unwrap_or(0);
    }
    let _ = session.close().await;
    child.finish();
    IdCycling { rss, heap }
}

/// The samples of the paper's thruster at 1 kHz over its 12 s scenario:
/// with the torque fault of Section 5, or healthy (what a fleet mostly sends).
fn core_samples(healthy: bool) -> Vec<Sample> {
    let faults = if healthy {
        vec![]
    } else {
        vec![fleetdiag_sim::scenario::paper_fault(FaultKind::Torque)]
    };
    ThrusterRun::paper(faults, 1000.0)
        .sampler()
        .map(|r| r.sample)
        .collect()
}

/// The healthy paper thruster as a gateway stamps it: light sensor noise
/// and sample instants jittered by up to 10% of the period.
fn jittered_samples() -> Vec<Sample> {
    let mut run = ThrusterRun::paper(vec![], 1000.0);
    run.noise = fleetdiag_sim::scenario::Noise {
        jitter_fraction: 0.1,
        ..fleetdiag_sim::scenario::Noise::LIGHT
    };
    run.seed = 5;
    run.sampler().map(|r| r.sample).collect()
}

/// `Bank::step` per sample, ns, over `runs` fresh banks on `samples`: the
/// best run and the mean.
fn step_ns(samples: &[Sample], runs: usize) -> (f64, f64) {
    let design =
        BankDesign::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("design");
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    for _ in 0..runs {
        let mut bank = Bank::from_design(design.clone());
        let start = Instant::now();
        for s in samples {
            let _ = std::hint::black_box(bank.step(std::hint::black_box(s)));
        }
        let ns = start.elapsed().as_secs_f64() * 1e9 / samples.len() as f64;
        best = best.min(ns);
        total += ns;
    }
    (best, total / runs.max(1) as f64)
}

/// `Bank::step`, ns per thruster-sample (best of 20 runs): the paper's
/// torque scenario, the same thruster healthy, and healthy with light
/// noise and sample times jittered by 10% (a new interval every sample).
fn core_step_ns() -> (f64, f64, f64) {
    let fault = step_ns(&core_samples(false), 20).0;
    let healthy = step_ns(&core_samples(true), 20).0;
    let jittered = step_ns(&jittered_samples(), 20).0;
    (fault, healthy, jittered)
}

/// Decoding cost of a 100-sample batch per sample, in process: the codec's
/// (direct path) and prost's generic decoder, on the bench's payload.
fn decode_ns_per_sample() -> (f64, f64) {
    let payloads = Payloads::new(1, 100, "decode-");
    let bytes = payloads.encode(0, 1);
    let rounds = 20_000;
    let time = |decode: &mut dyn FnMut(&[u8])| {
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let start = Instant::now();
            for _ in 0..rounds {
                decode(std::hint::black_box(&bytes));
            }
            best = best.min(start.elapsed().as_secs_f64() * 1e9 / (rounds * 100) as f64);
        }
        best
    };
    let mut reused = MeasurementBatch::default();
    let codec_ns = time(&mut |b| {
        codec::decode_batch_into(b, &mut reused).expect("decodes");
    });
    let mut reused = MeasurementBatch::default();
    let prost_ns = time(&mut |b| {
        prost::Message::clear(&mut reused);
        prost::Message::merge(&mut reused, b).expect("decodes");
    });
    (codec_ns, prost_ns)
}

/// Median, minimum and maximum of repeated measurements.
fn spread(values: &[f64]) -> (f64, f64, f64) {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let median = if v.is_empty() {
        f64::NAN
    } else if v.len() % 2 == 1 {
        v[v.len() / 2]
    } else {
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    };
    (
        median,
        v.first().copied().unwrap_or(f64::NAN),
        v.last().copied().unwrap_or(f64::NAN),
    )
}

/// "median [min–max]" of repeated measurements, or the value alone.
fn shown(values: &[f64], scale: f64, decimals: usize) -> String {
    let (m, lo, hi) = spread(values);
    if values.len() > 1 {
        format!(
            "{:.*} [{:.*}–{:.*}]",
            decimals,
            m * scale,
            decimals,
            lo * scale,
            decimals,
            hi * scale
        )
    } else {
        format!("{:.*}", decimals, m * scale)
    }
}

/// Load points of the latency curve, as fractions of the measured capacity.
const LOAD_FRACTIONS: [f64; 4] = [0.3, 0.5, 0.65, 0.8];

async fn orchestrate(quick: bool, repeat: usize, json: Option<String>) {
    let trial_s = if quick { 1.0 } else { 2.0 };
    println!(
        "fleetdiag-bench on {} cores; publisher and receivers in separate processes, loopback TCP; {repeat} run(s) of each figure{}",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        if repeat > 1 {
            ", shown as median [min–max]"
        } else {
            ""
        }
    );
    let steps: Vec<(f64, f64, f64)> = (0..repeat).map(|_| core_step_ns()).collect();
    let core: Vec<f64> = steps.iter().map(|s| s.0).collect();
    let core_healthy: Vec<f64> = steps.iter().map(|s| s.1).collect();
    let core_jittered: Vec<f64> = steps.iter().map(|s| s.2).collect();
    println!(
        "core: Bank::step {} ns per thruster-sample (in process, paper torque scenario, 1 kHz); healthy {} ns; healthy with noise and 10% timing jitter {} ns",
        shown(&core, 1.0, 1),
        shown(&core_healthy, 1.0, 1),
        shown(&core_jittered, 1.0, 1)
    );
    let decoding: Vec<(f64, f64)> = (0..repeat).map(|_| decode_ns_per_sample()).collect();
    let decode_ns: Vec<f64> = decoding.iter().map(|d| d.0).collect();
    let prost_ns: Vec<f64> = decoding.iter().map(|d| d.1).collect();
    println!(
        "decode: {} ns per sample of a 100-sample batch (prost's generic decoder: {} ns)",
        shown(&decode_ns, 1.0, 1),
        shown(&prost_ns, 1.0, 1)
    );
    let batches: &[usize] = if quick { &[100] } else { &[1, 10, 100] };
    let thruster_counts: &[usize] = if quick { &[1000] } else { &[100, 1000, 10_000] };
    // (batch, count-only samples/s per run, decoding samples/s per run)
    let mut raw: Vec<(usize, Vec<f64>, Vec<f64>)> = Vec::new();
    for &b in batches {
        let mut count = Vec::new();
        let mut decode = Vec::new();
        for _ in 0..repeat {
            count.push(raw_baseline(b, false, trial_s).await);
            decode.push(raw_baseline(b, true, trial_s).await);
        }
        println!(
            "raw zenoh B={b:>3}: count-only {} samples/s; decoding {} samples/s",
            shown(&count, 1.0, 0),
            shown(&decode, 1.0, 0)
        );
        raw.push((b, count, decode));
    }
    // (batch, thrusters, samples/s per run, median raw count-only baseline)
    let mut svc: Vec<(usize, usize, Vec<f64>, f64)> = Vec::new();
    for &b in batches {
        for &k in thruster_counts {
            let start = search_start(b);
            let mut rates = Vec::new();
            for _ in 0..repeat {
                rates.push(service_capacity(b, k, trial_s, start, 0).await);
            }
            let base = raw
                .iter()
                .find(|x| x.0 == b)
                .map_or(f64::NAN, |x| spread(&x.1).0);
            let ratios: Vec<f64> = rates.iter().map(|r| r / base).collect();
            println!(
                "service  B={b:>3} K={k:>5}: {} thruster-samples/s with zero loss = {}% of raw",
                shown(&rates, 1.0, 0),
                shown(&ratios, 100.0, 1)
            );
            svc.push((b, k, rates, base));
        }
    }
    // CPU per sample at a paced rate the service takes (batch 100).
    let cpu_rate = 6e6;
    let cpu_runs: Vec<cpu::CpuRun> = {
        let mut runs = Vec::new();
        for _ in 0..repeat {
            let run = cpu::cpu_per_sample(100, 1000, cpu_rate, false).await;
            println!("  cpu run: {}", run.line());
            runs.push(run);
        }
        runs
    };
    let cpu_of = |f: &dyn Fn(&cpu::CpuRun) -> f64| cpu_runs.iter().map(f).collect::<Vec<f64>>();
    println!(
        "CPU per sample at a paced {cpu_rate:.0}/s, batch 100, 1,000 thrusters: service {} ns (receive {}, workers {}, other {}); raw count-only {} ns; service/raw {}",
        shown(&cpu_of(&|r| r.service.total_ns()), 1.0, 0),
        shown(&cpu_of(&|r| r.service.receive_ns), 1.0, 0),
        shown(&cpu_of(&|r| r.service.workers_ns), 1.0, 0),
        shown(&cpu_of(&|r| r.service.other_ns), 1.0, 0),
        shown(&cpu_of(&|r| r.raw.total_ns()), 1.0, 0),
        shown(&cpu_of(&cpu::CpuRun::service_to_raw), 1.0, 2),
    );
    let capacity_100 = svc
        .iter()
        .filter(|x| x.0 == 100)
        .map(|x| spread(&x.2).0)
        .fold(0.0, f64::max);
    // Latency: (background samples/s, p50 per run, p99 per run, max per run)
    type Curve = Vec<(f64, Vec<f64>, Vec<f64>, Vec<f64>)>;
    let mut curve: Curve = Vec::new();
    let mut curve_realtime: Curve = Vec::new();
    // Under normal scheduling, then (where this process may) with the
    // service under SCHED_FIFO, as the shipped deploy config runs it.
    let realtime_permitted =
        std::thread::spawn(|| fleetdiag::scheduling::apply(BENCH_REALTIME_PRIORITY).is_ok())
            .join()
            .unwrap_or(false);
    if !realtime_permitted {
        println!(
            "latency under SCHED_FIFO: not permitted here (CAP_SYS_NICE or RLIMIT_RTPRIO), skipped"
        );
    }
    // Under SCHED_FIFO the service takes the CPU from the publisher on the
    // same cores: the load fractions are of the capacity measured so.
    let mut capacity_realtime = Vec::new();
    if realtime_permitted {
        for _ in 0..repeat {
            capacity_realtime.push(
                service_capacity(
                    100,
                    1000,
                    trial_s,
                    search_start(100),
                    BENCH_REALTIME_PRIORITY,
                )
                .await,
            );
        }
        println!(
            "service  B=100 K= 1000, service under SCHED_FIFO {BENCH_REALTIME_PRIORITY}: {} thruster-samples/s with zero loss",
            shown(&capacity_realtime, 1.0, 0)
        );
    }
    let schedules: Vec<(u8, f64)> = if realtime_permitted {
        vec![
            (0, capacity_100),
            (BENCH_REALTIME_PRIORITY, spread(&capacity_realtime).0),
        ]
    } else {
        vec![(0, capacity_100)]
    };
    for (priority, capacity, load) in schedules.iter().flat_map(|&(p, c)| {
        std::iter::once(0.0)
            .chain(LOAD_FRACTIONS)
            .map(move |l| (p, c, l))
    }) {
        let rate = (load * capacity - 100_000.0).max(0.0);
        let (mut p50, mut p99, mut max) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..repeat {
            let r = latency(100, rate, None, priority).await;
            println!("  latency run: {}", r.line());
            p50.push(r.p50_ms);
            p99.push(r.p99_ms);
            max.push(r.max_ms);
        }
        println!(
            "latency{} {}: p50 {} ms, p99 {} ms, max {} ms",
            if priority > 0 {
                format!(" (service under SCHED_FIFO {priority})")
            } else {
                String::new()
            },
            if load == 0.0 {
                "light load (100 thrusters, 100k samples/s)".to_string()
            } else {
                format!(
                    "at {:.0}% of capacity ({:.0} samples/s)",
                    load * 100.0,
                    load * capacity
                )
            },
            shown(&p50, 1.0, 2),
            shown(&p99, 1.0, 2),
            shown(&max, 1.0, 2)
        );
        if priority > 0 {
            curve_realtime.push((load, p50, p99, max));
        } else {
            curve.push((load, p50, p99, max));
        }
    }
    let store_dir = tempfile::tempdir().expect("temp dir");
    let durable = latency(100, 0.0, Some(store_dir.path()), 0).await;
    println!(
        "latency light load, event store in a file (commit before publish): {}",
        durable.line()
    );
    let (base, m1k, m10k) = memory().await;
    println!(
        "memory: service RSS {:.1} MB idle, {:.1} MB with 1,000 banks, {:.1} MB with 10,000 banks: {:.0} bytes per bank (zenoh.declared_streams = {}, the default: with 1,000 banks every key declared, with 10,000 none)",
        base as f64 / 1e6,
        m1k as f64 / 1e6,
        m10k as f64 / 1e6,
        (m10k.saturating_sub(base)) as f64 / 10_000.0,
        fleetdiag::config::ZenohSettings::default().declared_streams
    );
    if let Some(path) = json {
        let runs = |v: &[f64]| {
            let (median, min, max) = spread(v);
            serde_json::json!({"median": median, "min": min, "max": max, "runs": v})
        };
        let v = serde_json::json!({
            "repeat": repeat,
            "core_ns_per_step": runs(&core),
            "core_ns_per_step_healthy": runs(&core_healthy),
            "core_ns_per_step_jittered": runs(&core_jittered),
            "decode_ns_per_sample": runs(&decode_ns),
            "prost_decode_ns_per_sample": runs(&prost_ns),
            "raw": raw.iter().map(|(b, c, d)| serde_json::json!({"batch": b, "count_samples_per_s": runs(c), "decode_samples_per_s": runs(d)})).collect::<Vec<_>>(),
            "service": svc.iter().map(|(b, k, r, base)| serde_json::json!({"batch": b, "thrusters": k, "samples_per_s": runs(r), "ratio_to_raw": spread(r).0 / base})).collect::<Vec<_>>(),
            "latency_ms": curve.iter().map(|(load, p50, p99, max)| serde_json::json!({"load_fraction": load, "p50": runs(p50), "p99": runs(p99), "max": runs(max)})).collect::<Vec<_>>(),
            "capacity_sched_fifo_batch_100_thrusters_1000": runs(&capacity_realtime),
            "latency_sched_fifo_ms": curve_realtime.iter().map(|(load, p50, p99, max)| serde_json::json!({"load_fraction": load, "priority": BENCH_REALTIME_PRIORITY, "p50": runs(p50), "p99": runs(p99), "max": runs(max)})).collect::<Vec<_>>(),
            "latency_light_durable_store_ms": {"p50": durable.p50_ms, "p99": durable.p99_ms, "max": durable.max_ms, "events": durable.events},
            "rss_bytes": {"idle": base, "banks_1000": m1k, "banks_10000": m10k},
            "cpu_ns_per_sample": {
                "rate_samples_per_s": cpu_rate, "batch": 100, "thrusters": 1000,
                "service_receive": runs(&cpu_of(&|r| r.service.receive_ns)),
                "service_workers": runs(&cpu_of(&|r| r.service.workers_ns)),
                "service_other": runs(&cpu_of(&|r| r.service.other_ns)),
                "service_total": runs(&cpu_of(&|r| r.service.total_ns())),
                "raw_receive": runs(&cpu_of(&|r| r.raw.receive_ns)),
                "raw_total": runs(&cpu_of(&|r| r.raw.total_ns())),
                "service_to_raw": runs(&cpu_of(&cpu::CpuRun::service_to_raw)),
                "service_lossless": cpu_runs.iter().all(|r| r.service_lossless),
                "runs": cpu_runs.iter().map(|r| serde_json::json!({"service": r.service.json(), "raw": r.raw.json(), "samples": r.samples})).collect::<Vec<_>>(),
            },
        });
        std::fs::write(&path, serde_json::to_string_pretty(&v).expect("json")).expect("write json");
        println!("wrote {path}");
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().is_some_and(|a| a == "service") {
        let priority = std::env::var(REALTIME_ENV)
            .ok()
            .and_then(|p| p.parse().ok())
            .unwrap_or(0);
        // Before the runtime, so that its threads and zenoh's inherit it.
        if let Err(e) = fleetdiag::scheduling::apply(priority) {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    match args.first().map(String::as_str) {
        Some("sink") => rt.block_on(sink(
            &args[1],
            args.get(2).is_some_and(|m| m == "decode"),
            args.get(3).and_then(|n| n.parse().ok()).unwrap_or(0),
            args.get(4).map_or("", String::as_str),
        )),
        // `capacity BATCH THRUSTERS [PRIORITY]`: the service's zero-loss rate
        // alone (under SCHED_FIFO PRIORITY if given).
        Some("capacity") => rt.block_on(async {
            let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
            let thrusters: usize = args.get(2).and_then(|k| k.parse().ok()).unwrap_or(1000);
            let priority: u8 = args.get(3).and_then(|p| p.parse().ok()).unwrap_or(0);
            let rate =
                service_capacity(batch, thrusters, 2.0, search_start(batch), priority).await;
            println!(
                "service batch {batch}, {thrusters} thrusters, SCHED_FIFO {priority}: {rate:.0} samples/s with zero loss"
            );
        }),
        // `group BATCH THRUSTERS MEMBERS`: a service group's zero-loss
        // capacity through a router, and each member's share.
        Some("group") => rt.block_on(async {
            let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
            let thrusters: usize = args.get(2).and_then(|k| k.parse().ok()).unwrap_or(1000);
            let members: usize = args.get(3).and_then(|m| m.parse().ok()).unwrap_or(2);
            let run = group::group_capacity(batch, thrusters, members).await;
            let shares: Vec<String> = run
                .shares
                .iter()
                .map(|(m, f)| format!("{m} {:.1}%", 100.0 * f))
                .collect();
            println!(
                "group of {members}, batch {batch}, {thrusters} thrusters through a router: {:.0} samples/s with zero loss; shares {}; CPU per sample: members {:.0} ns, publisher and router {:.0} ns; {:.1} bytes per sample",
                run.samples_per_s,
                shares.join(", "),
                run.members_cpu_ns,
                run.publisher_and_router_cpu_ns,
                run.bytes_per_sample
            );
        }),
        // `cpu BATCH THRUSTERS RATE [telemetry]`: CPU per sample by thread
        // class, the service and the raw count-only subscriber on the same
        // paced stream (`telemetry`: as telemetry comes, `Payloads::telemetry`).
        Some("cpu") => rt.block_on(async {
            let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
            let thrusters: usize = args.get(2).and_then(|k| k.parse().ok()).unwrap_or(1000);
            let rate: f64 = args.get(3).and_then(|r| r.parse().ok()).unwrap_or(6e6);
            let telemetry = args.get(4).is_some_and(|a| a == "telemetry");
            let run = cpu::cpu_per_sample(batch, thrusters, rate, telemetry).await;
            println!(
                "CPU per sample at {rate:.0} samples/s, batch {batch}, {thrusters} thrusters{}: {}",
                if telemetry { ", telemetry-like streams" } else { "" },
                run.line()
            );
        }),
        // `raw BATCH`: the raw baselines alone (count-only, then decoding).
        Some("raw") => rt.block_on(async {
            let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
            let count = raw_baseline(batch, false, 3.0).await;
            let decode = raw_baseline(batch, true, 3.0).await;
            println!("raw batch {batch}: count-only {count:.0} samples/s, decoding {decode:.0} samples/s");
        }),
        Some("service") => rt.block_on(service(&args[1], args.get(2).map(String::as_str))),
        // `latency RATE [PRIORITY]`: the isolation-event latency alone, with
        // RATE background samples/s (0: light load only), the service under
        // SCHED_FIFO PRIORITY if given.
        Some("latency") => rt.block_on(async {
            let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(0.0);
            let priority: u8 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(0);
            let r = latency(100, rate, None, priority).await;
            println!(
                "latency with {rate:.0} background samples/s, service SCHED_FIFO {priority}: {}",
                r.line()
            );
        }),
        // `report BENCH.json [--into FILE]`: the figures as Markdown.
        Some("report") => report::run(&args),
        // `core`: the in-process figures alone (diagnosis and decoding).
        // `memory`: the service's RSS idle and with 1,000 and 10,000 banks.
        Some("memory") => rt.block_on(async {
            let (base, m1k, m10k) = memory().await;
            println!(
                "memory: service RSS {:.1} MB idle, {:.1} MB with 1,000 banks, {:.1} MB with 10,000 banks: {:.0} bytes per bank",
                base as f64 / 1e6,
                m1k as f64 / 1e6,
                m10k as f64 / 1e6,
                (m10k.saturating_sub(base)) as f64 / 10_000.0
            );
        }),
        // `quota-memory [IDS]`: one vehicle names IDS new thruster ids
        // (default 2,000), twice: the service's RSS, quota 32 per vehicle.
        Some("quota-memory") => rt.block_on(async {
            let ids: usize = args.get(1).and_then(|n| n.parse().ok()).unwrap_or(2000);
            for (who, run) in [
                ("the service", quota_memory(ids).await),
                ("a count-only zenoh subscriber", raw_key_memory(ids).await),
            ] {
                let [(rss1, heap1), (rss2, heap2)] = run.growth_kb();
                println!(
                    "{who}: RSS {:.1} MB after the warm-up; after {ids} new thruster ids RSS {rss1:+.0} kB, live heap {heap1:+.0} kB; after {ids} more RSS {rss2:+.0} kB, live heap {heap2:+.0} kB",
                    run.rss[0] as f64 / 1e6
                );
            }
        }),
        Some("core") => {
            let (decode_ns, prost_ns) = decode_ns_per_sample();
            let (fault, healthy, jittered) = core_step_ns();
            println!(
                "core: Bank::step {fault:.1} ns (paper torque scenario), {healthy:.1} ns (healthy), {jittered:.1} ns (healthy, noise, 10% timing jitter); decode {decode_ns:.1} ns per sample (prost {prost_ns:.1} ns)"
            );
        }
        // `core-loop RUNS [healthy|jitter]`: the step alone, RUNS fresh banks in a
        // row (for a profiler: perf, callgrind with --toggle-collect).
        Some("core-loop") => {
            let runs: usize = args.get(1).and_then(|r| r.parse().ok()).unwrap_or(300);
            let samples = match args.get(2).map(String::as_str) {
                Some("healthy") => core_samples(true),
                Some("jitter") => jittered_samples(),
                _ => core_samples(false),
            };
            let (best, mean) = step_ns(&samples, runs);
            println!(
                "{} samples x {runs} runs: Bank::step {mean:.1} ns mean, {best:.1} ns best",
                samples.len()
            );
        }
        // `blast ENDPOINT BATCH THRUSTERS ROUNDS [SAMPLES_PER_S]`: a bare
        // publisher, for profiling; paced when a rate is given.
        Some("blast") => rt.block_on(async {
            let batch: usize = args[2].parse().expect("batch");
            let thrusters: usize = args[3].parse().expect("thrusters");
            let rounds: u64 = args[4].parse().expect("rounds");
            let session = zenoh::open(zconfig(None, Some(&args[1])))
                .await
                .expect("open");
            tokio::time::sleep(Duration::from_millis(500)).await;
            let p = Payloads::new(thrusters, batch, "blast-");
            let msgs = p.rounds(0, rounds);
            let n = msgs.len() * batch;
            let pubs = publishers(&session, &p.keys).await;
            let rate_msgs = args
                .get(5)
                .and_then(|r| r.parse::<f64>().ok())
                .map(|r| r / batch as f64);
            let wall = blast(&pubs, msgs, rate_msgs).await;
            println!("{n} samples in {wall:.2} s: {:.0}/s", n as f64 / wall);
            let _ = session.close().await;
        }),
        _ => {
            let quick = args.iter().any(|a| a == "--quick");
            let repeat = args
                .iter()
                .position(|a| a == "--repeat")
                .and_then(|i| args.get(i + 1)?.parse().ok())
                .unwrap_or(1usize)
                .max(1);
            let json = args
                .iter()
                .position(|a| a == "--json")
                .and_then(|i| args.get(i + 1).cloned());
            rt.block_on(orchestrate(quick, repeat, json));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The telemetry-like streams are what they claim: every interval a
    /// different length within ±20% of the period, in time order across
    /// batches, noise within its bounds, the vehicle moving; and a bank on
    /// them stays healthy (the bench measures the healthy path).
    #[test]
    fn telemetry_payloads_jitter_every_interval_and_stay_healthy() {
        let p = Payloads::telemetry(2, 50, "test-");
        let mut bank =
            Bank::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("bank");
        let (omega, current) = p.point;
        let mut times = Vec::new();
        for j in 0..60 {
            let b = codec::decode_batch(&p.encode(1, j)).expect("decodes");
            assert_eq!(b.sequence, j);
            for i in 0..b.t_ns.len() {
                assert!((b.omega_rad_s[i] - omega).abs() <= 0.003);
                assert!((b.current_a[i] - current).abs() <= 0.02);
                assert_eq!(b.eta_m_s[i], TELEMETRY_ETA_M_S);
                times.push(b.t_ns[i]);
            }
            let mut samples = Vec::new();
            fleetdiag::wire::samples_into(&b, &mut samples);
            for s in &samples {
                let out = bank.step(s).expect("accepted");
                assert!(
                    matches!(out.state, DiagnosisState::Healthy),
                    "{:?} at {}",
                    out.state,
                    s.t_ns
                );
            }
        }
        let intervals: Vec<i64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(
            intervals
                .iter()
                .all(|&h| h > 8 * PERIOD_NS / 10 && h < 12 * PERIOD_NS / 10)
        );
        let distinct: std::collections::HashSet<i64> = intervals.iter().copied().collect();
        assert!(
            distinct.len() > intervals.len() * 9 / 10,
            "{}",
            distinct.len()
        );
        // The other thruster's stream is not this one's.
        let first = |k| {
            codec::decode_batch(&p.encode(k, 0))
                .expect("decodes")
                .omega_rad_s
        };
        assert_ne!(first(0)[..5], first(1)[..5]);
    }
}
