//! The full run: every figure, repeated, and its JSON.

use super::*;

/// Load points of the latency curve, as fractions of the measured capacity.
pub(super) const LOAD_FRACTIONS: [f64; 4] = [0.3, 0.5, 0.65, 0.8];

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
