//! The full run: every figure, repeated, and its JSON.

use super::*;

/// Load points of the latency curve, as fractions of the measured capacity.
pub(super) const LOAD_FRACTIONS: [f64; 4] = [0.3, 0.5, 0.65, 0.8];

/// The paced rate of the CPU-per-sample figure (batch 100, 1,000 thrusters).
const CPU_RATE: f64 = 6e6;

/// The paced rate at which telemetry-like streams (sample times jittered,
/// noise, the vehicle moving) are compared with steady ones.
const TELEMETRY_CPU_RATE: f64 = 3e6;

/// The service's CPU per sample on steady and on telemetry-like streams,
/// one pair of runs back to back.
type TelemetryPair = (cpu::ClassCpu, cpu::ClassCpu, bool);

/// Latency points: (load fraction, p50 per run, p99 per run, max per run), ms.
type Curve = Vec<(f64, Vec<f64>, Vec<f64>, Vec<f64>)>;

/// Every figure of a full run, each with its runs.
struct Figures {
    repeat: usize,
    /// `Bank::step` ns: paper torque scenario, healthy, healthy jittered.
    core: [Vec<f64>; 3],
    /// Decoding ns per sample: this project's decoder, prost's.
    decode: [Vec<f64>; 2],
    /// (batch, count-only samples/s, decoding samples/s).
    raw: Vec<(usize, Vec<f64>, Vec<f64>)>,
    /// (batch, thrusters, samples/s, median raw count-only baseline).
    service: Vec<(usize, usize, Vec<f64>, f64)>,
    cpu: Vec<cpu::CpuRun>,
    cpu_telemetry: Vec<TelemetryPair>,
    capacity_realtime: Vec<f64>,
    latency: Curve,
    latency_realtime: Curve,
    durable: LatencyRun,
    /// Service RSS, bytes: idle, 1,000 banks, 10,000 banks.
    rss: (u64, u64, u64),
}

pub(super) async fn orchestrate(quick: bool, repeat: usize, json: Option<String>) {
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
    let (core, decode) = in_process_figures(repeat);
    let batches: &[usize] = if quick { &[100] } else { &[1, 10, 100] };
    let thruster_counts: &[usize] = if quick { &[1000] } else { &[100, 1000, 10_000] };
    let raw = raw_figures(batches, repeat, trial_s).await;
    let service = capacity_figures(batches, thruster_counts, &raw, repeat, trial_s).await;
    let cpu = cpu_figures(repeat).await;
    let cpu_telemetry = telemetry_cpu_figures(repeat).await;
    let capacity_100 = service
        .iter()
        .filter(|x| x.0 == 100)
        .map(|x| spread(&x.2).0)
        .fold(0.0, f64::max);
    let (capacity_realtime, latency, latency_realtime) =
        latency_figures(capacity_100, repeat, trial_s).await;
    let store_dir = tempfile::tempdir().expect("temp dir");
    let durable = super::latency(100, 0.0, Some(store_dir.path()), 0).await;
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
        let figures = Figures {
            repeat,
            core,
            decode,
            raw,
            service,
            cpu,
            cpu_telemetry,
            capacity_realtime,
            latency,
            latency_realtime,
            durable,
            rss: (base, m1k, m10k),
        };
        std::fs::write(
            &path,
            serde_json::to_string_pretty(&figures.json()).expect("json"),
        )
        .expect("write json");
        println!("wrote {path}");
    }
}

/// The step (three streams) and batch decoding in this process.
fn in_process_figures(repeat: usize) -> ([Vec<f64>; 3], [Vec<f64>; 2]) {
    let steps: Vec<(f64, f64, f64)> = (0..repeat).map(|_| core_step_ns()).collect();
    let core = [
        steps.iter().map(|s| s.0).collect::<Vec<f64>>(),
        steps.iter().map(|s| s.1).collect(),
        steps.iter().map(|s| s.2).collect(),
    ];
    println!(
        "core: Bank::step {} ns per thruster-sample (in process, paper torque scenario, 1 kHz); healthy {} ns; healthy with noise and 10% timing jitter {} ns",
        shown(&core[0], 1.0, 1),
        shown(&core[1], 1.0, 1),
        shown(&core[2], 1.0, 1)
    );
    let decoding: Vec<(f64, f64)> = (0..repeat).map(|_| decode_ns_per_sample()).collect();
    let decode = [
        decoding.iter().map(|d| d.0).collect::<Vec<f64>>(),
        decoding.iter().map(|d| d.1).collect(),
    ];
    println!(
        "decode: {} ns per sample of a 100-sample batch (prost's generic decoder: {} ns)",
        shown(&decode[0], 1.0, 1),
        shown(&decode[1], 1.0, 1)
    );
    (core, decode)
}

/// The raw Zenoh baselines at each batch size.
async fn raw_figures(
    batches: &[usize],
    repeat: usize,
    trial_s: f64,
) -> Vec<(usize, Vec<f64>, Vec<f64>)> {
    let mut raw = Vec::new();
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
    raw
}

/// The service's zero-loss capacity at each batch size and fleet size,
/// against the raw count-only baseline of its batch size.
async fn capacity_figures(
    batches: &[usize],
    thruster_counts: &[usize],
    raw: &[(usize, Vec<f64>, Vec<f64>)],
    repeat: usize,
    trial_s: f64,
) -> Vec<(usize, usize, Vec<f64>, f64)> {
    let mut service = Vec::new();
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
            service.push((b, k, rates, base));
        }
    }
    service
}

/// CPU per sample at a paced rate the service takes (batch 100).
async fn cpu_figures(repeat: usize) -> Vec<cpu::CpuRun> {
    let mut runs = Vec::new();
    for _ in 0..repeat {
        let run = cpu::cpu_per_sample(100, 1000, CPU_RATE, false).await;
        println!("  cpu run: {}", run.line());
        runs.push(run);
    }
    let of = |f: &dyn Fn(&cpu::CpuRun) -> f64| runs.iter().map(f).collect::<Vec<f64>>();
    println!(
        "CPU per sample at a paced {CPU_RATE:.0}/s, batch 100, 1,000 thrusters: service {} ns (receive {}, workers {}, other {}); raw count-only {} ns; service/raw {}",
        shown(&of(&|r| r.service.total_ns()), 1.0, 0),
        shown(&of(&|r| r.service.receive_ns), 1.0, 0),
        shown(&of(&|r| r.service.workers_ns), 1.0, 0),
        shown(&of(&|r| r.service.other_ns), 1.0, 0),
        shown(&of(&|r| r.raw.total_ns()), 1.0, 0),
        shown(&of(&cpu::CpuRun::service_to_raw), 1.0, 2),
    );
    runs
}

/// The service's CPU per sample on telemetry-like streams against steady
/// ones at the same paced rate, alternated so that each pair shares the
/// box's spell.
async fn telemetry_cpu_figures(repeat: usize) -> Vec<TelemetryPair> {
    let mut pairs = Vec::new();
    for _ in 0..repeat {
        let (steady, steady_lossless, _) =
            cpu::service_cpu_per_sample(100, 1000, TELEMETRY_CPU_RATE, false).await;
        let (telemetry, telemetry_lossless, _) =
            cpu::service_cpu_per_sample(100, 1000, TELEMETRY_CPU_RATE, true).await;
        println!(
            "  cpu run: steady {:.0} ns (workers {:.0}), telemetry-like {:.0} ns (workers {:.0}){}",
            steady.total_ns(),
            steady.workers_ns,
            telemetry.total_ns(),
            telemetry.workers_ns,
            if steady_lossless && telemetry_lossless {
                ""
            } else {
                " LOSS"
            }
        );
        pairs.push((steady, telemetry, steady_lossless && telemetry_lossless));
    }
    let of = |f: &dyn Fn(&TelemetryPair) -> f64| pairs.iter().map(f).collect::<Vec<f64>>();
    println!(
        "CPU per sample at a paced {TELEMETRY_CPU_RATE:.0}/s, batch 100, 1,000 thrusters: telemetry-like streams {} ns (workers {}), steady {} ns (workers {}); telemetry-like/steady {}",
        shown(&of(&|p| p.1.total_ns()), 1.0, 0),
        shown(&of(&|p| p.1.workers_ns), 1.0, 0),
        shown(&of(&|p| p.0.total_ns()), 1.0, 0),
        shown(&of(&|p| p.0.workers_ns), 1.0, 0),
        shown(&of(&|p| p.1.total_ns() / p.0.total_ns()), 1.0, 2),
    );
    pairs
}

/// The latency curve under normal scheduling, then (where this process
/// may) with the service under SCHED_FIFO, as the shipped deploy config
/// runs it, and the capacity measured so: (SCHED_FIFO capacity, curve,
/// SCHED_FIFO curve).
async fn latency_figures(
    capacity_100: f64,
    repeat: usize,
    trial_s: f64,
) -> (Vec<f64>, Curve, Curve) {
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
            let start = search_start(100);
            capacity_realtime
                .push(service_capacity(100, 1000, trial_s, start, BENCH_REALTIME_PRIORITY).await);
        }
        println!(
            "service  B=100 K= 1000, service under SCHED_FIFO {BENCH_REALTIME_PRIORITY}: {} thruster-samples/s with zero loss",
            shown(&capacity_realtime, 1.0, 0)
        );
    }
    let mut curve = Curve::new();
    let mut curve_realtime = Curve::new();
    let mut schedules = vec![(0, capacity_100)];
    if realtime_permitted {
        schedules.push((BENCH_REALTIME_PRIORITY, spread(&capacity_realtime).0));
    }
    for (priority, capacity) in schedules {
        for load in std::iter::once(0.0).chain(LOAD_FRACTIONS) {
            let point = latency_point(priority, capacity, load, repeat).await;
            if priority > 0 {
                curve_realtime.push(point);
            } else {
                curve.push(point);
            }
        }
    }
    (capacity_realtime, curve, curve_realtime)
}

/// One point of a latency curve: `load` of `capacity` in background
/// samples/s (0: light load), the service under SCHED_FIFO `priority`.
async fn latency_point(
    priority: u8,
    capacity: f64,
    load: f64,
    repeat: usize,
) -> (f64, Vec<f64>, Vec<f64>, Vec<f64>) {
    let rate = (load * capacity - 100_000.0).max(0.0);
    let (mut p50, mut p99, mut max) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..repeat {
        let r = super::latency(100, rate, None, priority).await;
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
    (load, p50, p99, max)
}

impl Figures {
    /// The run as JSON, the input of `report` (`docs/performance.md`).
    fn json(&self) -> serde_json::Value {
        let runs = |v: &[f64]| {
            let (median, min, max) = spread(v);
            serde_json::json!({"median": median, "min": min, "max": max, "runs": v})
        };
        let curve = |c: &Curve, priority: Option<u8>| {
            c.iter()
                .map(|(load, p50, p99, max)| {
                    let mut point = serde_json::json!({"load_fraction": load, "p50": runs(p50), "p99": runs(p99), "max": runs(max)});
                    if let Some(p) = priority {
                        point["priority"] = p.into();
                    }
                    point
                })
                .collect::<Vec<_>>()
        };
        let cpu_of =
            |f: &dyn Fn(&cpu::CpuRun) -> f64| runs(&self.cpu.iter().map(f).collect::<Vec<f64>>());
        let telemetry_of = |f: &dyn Fn(&TelemetryPair) -> f64| {
            runs(&self.cpu_telemetry.iter().map(f).collect::<Vec<f64>>())
        };
        let (base, m1k, m10k) = self.rss;
        let durable = &self.durable;
        serde_json::json!({
            "repeat": self.repeat,
            "core_ns_per_step": runs(&self.core[0]),
            "core_ns_per_step_healthy": runs(&self.core[1]),
            "core_ns_per_step_jittered": runs(&self.core[2]),
            "decode_ns_per_sample": runs(&self.decode[0]),
            "prost_decode_ns_per_sample": runs(&self.decode[1]),
            "raw": self.raw.iter().map(|(b, c, d)| serde_json::json!({"batch": b, "count_samples_per_s": runs(c), "decode_samples_per_s": runs(d)})).collect::<Vec<_>>(),
            "service": self.service.iter().map(|(b, k, r, base)| serde_json::json!({"batch": b, "thrusters": k, "samples_per_s": runs(r), "ratio_to_raw": spread(r).0 / base})).collect::<Vec<_>>(),
            "latency_ms": curve(&self.latency, None),
            "capacity_sched_fifo_batch_100_thrusters_1000": runs(&self.capacity_realtime),
            "latency_sched_fifo_ms": curve(&self.latency_realtime, Some(BENCH_REALTIME_PRIORITY)),
            "latency_light_durable_store_ms": {"p50": durable.p50_ms, "p99": durable.p99_ms, "max": durable.max_ms, "events": durable.events},
            "rss_bytes": {"idle": base, "banks_1000": m1k, "banks_10000": m10k},
            "cpu_ns_per_sample": {
                "rate_samples_per_s": CPU_RATE, "batch": 100, "thrusters": 1000,
                "service_receive": cpu_of(&|r| r.service.receive_ns),
                "service_workers": cpu_of(&|r| r.service.workers_ns),
                "service_other": cpu_of(&|r| r.service.other_ns),
                "service_total": cpu_of(&|r| r.service.total_ns()),
                "raw_receive": cpu_of(&|r| r.raw.receive_ns),
                "raw_total": cpu_of(&|r| r.raw.total_ns()),
                "service_to_raw": cpu_of(&cpu::CpuRun::service_to_raw),
                "service_lossless": self.cpu.iter().all(|r| r.service_lossless),
                "runs": self.cpu.iter().map(|r| serde_json::json!({"service": r.service.json(), "raw": r.raw.json(), "samples": r.samples})).collect::<Vec<_>>(),
            },
            "cpu_telemetry_ns_per_sample": {
                "rate_samples_per_s": TELEMETRY_CPU_RATE, "batch": 100, "thrusters": 1000,
                "steady_total": telemetry_of(&|p| p.0.total_ns()),
                "steady_workers": telemetry_of(&|p| p.0.workers_ns),
                "telemetry_total": telemetry_of(&|p| p.1.total_ns()),
                "telemetry_workers": telemetry_of(&|p| p.1.workers_ns),
                "telemetry_to_steady": telemetry_of(&|p| p.1.total_ns() / p.0.total_ns()),
                "lossless": self.cpu_telemetry.iter().all(|p| p.2),
            },
        })
    }
}
