//! The `fleetdiag` binary as a real process: `run` with a config file,
//! Prometheus metrics, SIGTERM shutdown; `watch`; `demo`.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fleetdiag::proto::codec;
use fleetdiag::proto::keys::{self, ThrusterId};
use fleetdiag_fdi::FaultKind;
use fleetdiag_sim::loopback;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};

mod common;
use common::{http_get, metric_in, metrics_service_config};

fn free_port() -> u16 {
    loopback::free_port().expect("free port")
}

async fn peer(endpoint: &str) -> zenoh::Session {
    let c = loopback::config("peer", None, Some(endpoint)).expect("config");
    zenoh::open(c).await.expect("open")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_serves_metrics_and_stops_cleanly_on_sigterm() {
    let dir = tempfile::tempdir().expect("dir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let (config, metrics_addr) = metrics_service_config(dir.path(), &endpoint, "proc-1", "");
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleetdiag"))
        .args(["run", "--config", config.to_str().expect("utf-8")])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");

    let session = peer(&endpoint).await;
    tokio::time::timeout(
        Duration::from_secs(20),
        fleetdiag::demo::wait_for_instance(&session, "proc-1"),
    )
    .await
    .expect("in time")
    .expect("service visible");
    let mut watch_out = Vec::new();
    let (_sub, finals) = {
        let out = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let o = out.clone();
        let sub = session
            .declare_subscriber(keys::ALL_STATUS)
            .callback(move |s| {
                if let Ok(st) = codec::decode_status(&s.payload().to_bytes()) {
                    o.lock().unwrap_or_else(|p| p.into_inner()).push(st);
                }
            })
            .await
            .expect("subscribe");
        (sub, out)
    };
    let mut run = ThrusterRun::paper(vec![paper_fault(FaultKind::Torque)], 1000.0);
    run.duration_s = 6.0; // the torque fault (3–7 s) is still active at the end
    let th = SimThruster {
        id: ThrusterId::new("auv-9", "aft").expect("id"),
        run,
    };
    let report = publish_fleet(&session, std::slice::from_ref(&th), 100, None).await;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let st = fleetdiag::watch::query_status(&session, &th.id.status_key())
            .await
            .expect("query");
        if st
            .first()
            .is_some_and(|s| s.samples_accepted == report.samples)
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "samples not all accepted: {st:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // A late consumer learns the active fault at once from `watch`.
    let stop = tokio::time::sleep(Duration::from_millis(300));
    fleetdiag::watch::watch(&session, keys::ALL_EVENTS, stop, &mut watch_out)
        .await
        .expect("watch");
    let watch_text = String::from_utf8(watch_out).expect("utf-8");
    assert!(
        watch_text.contains("1 thrusters known, 1 with an active fault"),
        "{watch_text}"
    );
    assert!(
        watch_text.contains("auv-9") && watch_text.contains("torque"),
        "{watch_text}"
    );

    let text = http_get(&metrics_addr, "/metrics");
    assert_eq!(
        metric_in(&text, "fleetdiag_samples_accepted_total"),
        report.samples as f64,
        "{text}"
    );
    assert!(metric_in(&text, "fleetdiag_events_total") >= 2.0, "{text}");
    // Its measurement key is declared once the worker's streams have held
    // still for a tick (250 ms), so that zenoh caches its route.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut declared = metric_in(&text, "fleetdiag_declared_streams");
    while declared != 1.0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(100)).await;
        declared = metric_in(
            &http_get(&metrics_addr, "/metrics"),
            "fleetdiag_declared_streams",
        );
    }
    assert_eq!(declared, 1.0);
    assert!(text.contains("fleetdiag_batch_latency_seconds"), "{text}");

    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let exit = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "service did not stop within 10 s of SIGTERM"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut stderr);
    }
    assert!(exit.success(), "exit {exit:?}: {stderr}");
    assert!(stderr.contains("stopped"), "{stderr}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let finals = finals.lock().unwrap_or_else(|p| p.into_inner()).clone();
    assert!(
        finals
            .iter()
            .any(|s| s.stale && s.samples_accepted == report.samples),
        "no final status: {finals:?}"
    );
}

#[test]
fn demo_runs_the_whole_product_and_exits_zero() {
    let out = Command::new(env!("CARGO_BIN_EXE_fleetdiag"))
        .args(["demo"])
        .output()
        .expect("demo runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(
            "12 thrusters, 3 faults: detected 100%, isolated correctly 100%, 0 false alarms"
        ),
        "{stdout}"
    );
    assert!(
        stdout.contains("detected → isolated     torque"),
        "{stdout}"
    );
}

#[test]
fn print_config_is_a_valid_config() {
    let out = Command::new(env!("CARGO_BIN_EXE_fleetdiag"))
        .arg("print-config")
        .output()
        .expect("runs");
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).expect("utf-8");
    fleetdiag::config::ServiceConfig::parse(&text, "print-config").expect("parses");
}

#[test]
fn systemd_units_verify() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("systemd-analyze not available: skipped");
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let service_bin = env!("CARGO_BIN_EXE_fleetdiag");
    let sim_bin = std::path::Path::new(service_bin).with_file_name("fleetdiag-sim");
    let sim_bin = if sim_bin.exists() {
        sim_bin.display().to_string()
    } else {
        "/usr/bin/true".to_string()
    };
    let units = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/systemd");
    let mut paths = Vec::new();
    for unit in ["fleetdiag.service", "fleetdiag-sim.service"] {
        // The shipped units, with the binaries where this build put them.
        let text = std::fs::read_to_string(units.join(unit)).expect("unit");
        let text = text
            .replace("/usr/local/bin/fleetdiag-sim ", &format!("{sim_bin} "))
            .replace("/usr/local/bin/fleetdiag ", &format!("{service_bin} "));
        let path = dir.path().join(unit);
        std::fs::write(&path, text).expect("write");
        paths.push(path);
    }
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .args(&paths)
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
