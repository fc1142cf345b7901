//! Issue 6, item 6: a bounded soak. A `fleetdiag run` process (with a
//! durable store) diagnoses 48 thrusters at 1 kHz published by a
//! `fleetdiag-sim run` process from `sim-publisher/scenarios/soak.toml`
//! (faults of every kind injected and cleared repeatedly), and a
//! `fleetdiag-sim score` process gates the result: every fault detected and
//! isolated, no false alarm, no identification error above 30% (speed noise
//! through SO2 puts the torque estimate's worst at ~15%). The service's RSS must not grow by more than
//! [`RSS_GROWTH_BOUND`] from a quarter of the run to its end.
//!
//! CI runs 60 s. The long soak is the same test with a duration:
//! `FLEETDIAG_SOAK_S=600 cargo test --release -p fleetdiag --test soak -- --nocapture`
//! (needs the `fleetdiag-sim` binary: build the workspace first, as
//! `cargo test --release --workspace` does).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fleetdiag_testkit::loopback;

use fleetdiag_testkit::process::{Process, metric, metrics_service_config, rss_bytes};

/// Bound on the service's RSS growth over the run after its first quarter.
const RSS_GROWTH_BOUND: u64 = 8 * 1024 * 1024;
const THRUSTERS: u64 = 48;

fn sim_binary() -> PathBuf {
    let p = Path::new(env!("CARGO_BIN_EXE_fleetdiag")).with_file_name("fleetdiag-sim");
    assert!(
        p.exists(),
        "{} not built: run the workspace's tests (cargo test --release --workspace) \
         or cargo build --release -p fleetdiag-sim first",
        p.display()
    );
    p
}

/// `fleetdiag-sim score` listening `listen_s` s, gated on every fault
/// detected and isolated, no false alarm and 30% error, its JSON to
/// `report`.
fn spawn_scorer(report: &Path, listen_s: u64, link: [&str; 4]) -> Process {
    let listen = format!("{listen_s}s");
    Process::spawn(
        Command::new(sim_binary())
            .args(["score", "--duration", &listen])
            .args(["--min-detection", "1", "--min-isolation", "1"])
            .args(["--max-false-alarms", "0", "--max-error-pct", "30"])
            .args(["--json", report.to_str().expect("utf-8")])
            .args(link)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit()),
        "fleetdiag-sim score",
    )
}

/// The soak scenario published for `soak_s` s; the service's RSS (process
/// `pid`) sampled every second, with the time, s, it was read at.
fn run_soak(soak_s: u64, link: [&str; 4], pid: u32) -> Vec<(f64, u64)> {
    let scenario =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-publisher/scenarios/soak.toml");
    let duration = format!("{soak_s}s");
    let mut sim = Process::spawn(
        Command::new(sim_binary())
            .args(["run", "--scenario", scenario.to_str().expect("utf-8")])
            .args(["--duration", &duration])
            .args(link)
            .stdout(Stdio::null())
            .stderr(Stdio::inherit()),
        "fleetdiag-sim run",
    );
    let started = Instant::now();
    let mut rss = Vec::new();
    let sim_status = loop {
        if let Some(s) = sim.child.try_wait().expect("wait") {
            break s;
        }
        rss.push((started.elapsed().as_secs_f64(), rss_bytes(pid)));
        assert!(
            started.elapsed() < Duration::from_secs(soak_s * 2 + 60),
            "simulator overran"
        );
        std::thread::sleep(Duration::from_secs(1));
    };
    assert!(sim_status.success(), "simulator failed: {sim_status}");
    rss
}

#[test]
fn soak_scores_every_fault_and_no_false_alarm_with_bounded_memory() {
    let soak_s: u64 = std::env::var("FLEETDIAG_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    // Every bank commissions for its first ~11 s; every fault of soak.toml
    // has had an episode by 30 s (the last starts at 20 s).
    assert!(
        soak_s >= 40,
        "FLEETDIAG_SOAK_S={soak_s}: a soak needs at least 40 s"
    );
    let dir = tempfile::tempdir().expect("dir");
    let endpoint = loopback::endpoint().expect("endpoint");
    let (config, metrics_addr) = metrics_service_config(
        dir.path(),
        &endpoint,
        "soak-1",
        // The product as shipped: every bank commissions first.
        "\n[store]\npath = \"events.redb\"\n\n[commissioning]\ncommission = \"auto\"\n",
    );
    let service = Process::service(env!("CARGO_BIN_EXE_fleetdiag"), &config);
    let pid = service.pid();
    let link = ["--mode", "peer", "--connect", endpoint.as_str()];
    let report = dir.path().join("score.json");
    let mut scorer = spawn_scorer(&report, soak_s + 10, link);
    // The service must be up (its metrics answer) and the scorer subscribed.
    let end = Instant::now() + Duration::from_secs(20);
    while metric(&metrics_addr, "fleetdiag_active_banks").is_nan() {
        assert!(Instant::now() < end, "service not up");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    let rss = run_soak(soak_s, link, pid);
    let scored = scorer.wait(Duration::from_secs(60));
    let mut table = String::new();
    if let Some(mut out) = scorer.child.stdout.take() {
        use std::io::Read;
        let _ = out.read_to_string(&mut table);
    }
    println!("{table}");

    let expected = THRUSTERS * (soak_s * 1000 + 1);
    let accepted = metric(&metrics_addr, "fleetdiag_samples_accepted_total");
    let rejected = metric(&metrics_addr, "fleetdiag_input_rejected_total");
    let quarter = rss
        .iter()
        .find(|(t, _)| *t >= soak_s as f64 / 4.0)
        .map_or(0, |(_, b)| *b);
    let last = rss.last().map_or(0, |(_, b)| *b);
    let max = rss.iter().map(|(_, b)| *b).max().unwrap_or(0);
    println!(
        "soak {soak_s} s: {accepted} of {expected} samples accepted, {rejected} rejected; \
         service RSS {:.1} MB at a quarter, {:.1} MB at the end, {:.1} MB max (bound +{:.0} MB)",
        quarter as f64 / 1e6,
        last as f64 / 1e6,
        max as f64 / 1e6,
        RSS_GROWTH_BOUND as f64 / 1e6
    );
    assert!(scored.success(), "score gates missed: {scored}\n{table}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).expect("report")).expect("json");
    assert_eq!(json["thrusters"].as_u64(), Some(THRUSTERS), "{json}");
    assert_eq!(accepted, expected as f64);
    assert_eq!(rejected, 0.0);
    assert!(
        last <= quarter + RSS_GROWTH_BOUND,
        "RSS grew {quarter} → {last}"
    );
    drop(service);
}
