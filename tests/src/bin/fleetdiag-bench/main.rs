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

mod capacity;
mod child;
mod commands;
mod cpu;
mod group;
mod in_process;
mod latency;
mod load;
mod memory;
mod orchestrate;
mod report;

use capacity::*;
use child::*;
use in_process::*;
use latency::*;
use load::*;
use memory::*;
use orchestrate::*;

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
        Some("service") => rt.block_on(service(&args[1], args.get(2).map(String::as_str))),
        Some("capacity") => rt.block_on(commands::capacity(&args)),
        Some("group") => rt.block_on(commands::group(&args)),
        Some("cpu") => rt.block_on(commands::cpu(&args)),
        Some("raw") => rt.block_on(commands::raw(&args)),
        Some("latency") => rt.block_on(commands::latency(&args)),
        Some("report") => report::run(&args),
        Some("memory") => rt.block_on(commands::memory()),
        Some("quota-memory") => rt.block_on(commands::quota_memory(&args)),
        Some("core") => commands::core(),
        Some("core-loop") => commands::core_loop(&args),
        Some("blast") => rt.block_on(commands::blast(&args)),
        Some("-h" | "--help" | "help") => print!("{USAGE}"),
        None | Some("--quick" | "--repeat" | "--json") => rt.block_on(commands::full(&args)),
        Some(other) => {
            eprint!("fleetdiag-bench: unknown command {other:?}\n\n{USAGE}");
            std::process::exit(2);
        }
    }
}

/// What `--help` prints (the module docs say what each figure is).
const USAGE: &str = "\
usage: fleetdiag-bench [--quick] [--repeat N] [--json FILE]   every figure (minutes)
       fleetdiag-bench core                                  Bank::step and decoding in process
       fleetdiag-bench core-loop RUNS [healthy|jitter]       the step alone, for a profiler
       fleetdiag-bench cpu BATCH THRUSTERS RATE [telemetry]  CPU per sample by thread class, service and raw
       fleetdiag-bench capacity BATCH THRUSTERS [PRIORITY]   the service's zero-loss rate
       fleetdiag-bench raw BATCH                             the raw Zenoh baselines
       fleetdiag-bench latency RATE [PRIORITY]               the isolation event's latency under load
       fleetdiag-bench group BATCH THRUSTERS MEMBERS         a service group through a router
       fleetdiag-bench memory                                the service's RSS with 1,000 and 10,000 banks
       fleetdiag-bench quota-memory [IDS]                    one vehicle naming new ids past its quota
       fleetdiag-bench report BENCH.json [--into FILE]       a --json run's figures as Markdown
       fleetdiag-bench blast ENDPOINT BATCH THRUSTERS ROUNDS [SAMPLES_PER_S]   a bare publisher
";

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
