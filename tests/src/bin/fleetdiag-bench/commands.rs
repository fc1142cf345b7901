//! The single-figure commands of `fleetdiag-bench` (`--help`), and the
//! full run.

use super::*;

/// `capacity BATCH THRUSTERS [PRIORITY]`: the service's zero-loss rate
/// alone (under SCHED_FIFO PRIORITY if given).
pub(super) async fn capacity(args: &[String]) {
    let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
    let thrusters: usize = args.get(2).and_then(|k| k.parse().ok()).unwrap_or(1000);
    let priority: u8 = args.get(3).and_then(|p| p.parse().ok()).unwrap_or(0);
    let rate = service_capacity(batch, thrusters, 2.0, search_start(batch), priority).await;
    println!(
        "service batch {batch}, {thrusters} thrusters, SCHED_FIFO {priority}: {rate:.0} samples/s with zero loss"
    );
}

/// `group BATCH THRUSTERS MEMBERS`: a service group's zero-loss
/// capacity through a router, and each member's share.
pub(super) async fn group(args: &[String]) {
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
}

/// `cpu BATCH THRUSTERS RATE [telemetry]`: CPU per sample by thread
/// class, the service and the raw count-only subscriber on the same
/// paced stream (`telemetry`: as telemetry comes, `Payloads::telemetry`).
pub(super) async fn cpu(args: &[String]) {
    let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
    let thrusters: usize = args.get(2).and_then(|k| k.parse().ok()).unwrap_or(1000);
    let rate: f64 = args.get(3).and_then(|r| r.parse().ok()).unwrap_or(6e6);
    let telemetry = args.get(4).is_some_and(|a| a == "telemetry");
    let run = cpu::cpu_per_sample(batch, thrusters, rate, telemetry).await;
    println!(
        "CPU per sample at {rate:.0} samples/s, batch {batch}, {thrusters} thrusters{}: {}",
        if telemetry {
            ", telemetry-like streams"
        } else {
            ""
        },
        run.line()
    );
}

/// `raw BATCH`: the raw baselines alone (count-only, then decoding).
pub(super) async fn raw(args: &[String]) {
    let batch: usize = args.get(1).and_then(|b| b.parse().ok()).unwrap_or(100);
    let count = raw_baseline(batch, false, 3.0).await;
    let decode = raw_baseline(batch, true, 3.0).await;
    println!("raw batch {batch}: count-only {count:.0} samples/s, decoding {decode:.0} samples/s");
}

/// `latency RATE [PRIORITY]`: the isolation-event latency alone, with
/// RATE background samples/s (0: light load only), the service under
/// SCHED_FIFO PRIORITY if given.
pub(super) async fn latency(args: &[String]) {
    let rate: f64 = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(0.0);
    let priority: u8 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(0);
    let r = super::latency(100, rate, None, priority).await;
    println!(
        "latency with {rate:.0} background samples/s, service SCHED_FIFO {priority}: {}",
        r.line()
    );
}

/// `memory`: the service's RSS idle and with 1,000 and 10,000 banks.
pub(super) async fn memory() {
    let (base, m1k, m10k) = super::memory().await;
    println!(
        "memory: service RSS {:.1} MB idle, {:.1} MB with 1,000 banks, {:.1} MB with 10,000 banks: {:.0} bytes per bank",
        base as f64 / 1e6,
        m1k as f64 / 1e6,
        m10k as f64 / 1e6,
        (m10k.saturating_sub(base)) as f64 / 10_000.0
    );
}

/// `quota-memory [IDS]`: one vehicle names IDS new thruster ids
/// (default 2,000), twice: the service's RSS, quota 32 per vehicle.
pub(super) async fn quota_memory(args: &[String]) {
    let ids: usize = args.get(1).and_then(|n| n.parse().ok()).unwrap_or(2000);
    for (who, run) in [
        ("the service", super::quota_memory(ids).await),
        ("a count-only zenoh subscriber", raw_key_memory(ids).await),
    ] {
        let [(rss1, heap1), (rss2, heap2)] = run.growth_kb();
        println!(
            "{who}: RSS {:.1} MB after the warm-up; after {ids} new thruster ids RSS {rss1:+.0} kB, live heap {heap1:+.0} kB; after {ids} more RSS {rss2:+.0} kB, live heap {heap2:+.0} kB",
            run.rss[0] as f64 / 1e6
        );
    }
}

/// `core`: the in-process figures alone (diagnosis and decoding).
pub(super) fn core() {
    let (decode_ns, prost_ns) = decode_ns_per_sample();
    let (fault, healthy, jittered) = core_step_ns();
    println!(
        "core: Bank::step {fault:.1} ns (paper torque scenario), {healthy:.1} ns (healthy), {jittered:.1} ns (healthy, noise, 10% timing jitter); decode {decode_ns:.1} ns per sample (prost {prost_ns:.1} ns)"
    );
}

/// `core-loop RUNS [healthy|jitter]`: the step alone, RUNS fresh banks in a
/// row (for a profiler: perf, callgrind with --toggle-collect).
pub(super) fn core_loop(args: &[String]) {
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

/// `blast ENDPOINT BATCH THRUSTERS ROUNDS [SAMPLES_PER_S]`: a bare
/// publisher, for profiling; paced when a rate is given.
pub(super) async fn blast(args: &[String]) {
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
    let wall = super::blast(&pubs, msgs, rate_msgs).await;
    println!("{n} samples in {wall:.2} s: {:.0}/s", n as f64 / wall);
    let _ = session.close().await;
}

/// No command (`--quick`, `--repeat N`, `--json FILE`): every figure.
pub(super) async fn full(args: &[String]) {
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
    orchestrate(quick, repeat, json).await;
}
