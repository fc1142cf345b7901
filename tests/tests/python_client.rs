//! Issue 22, item 7: the Python consumer example (`examples/python/`) runs
//! against a real service: it lists the active fault from a status query,
//! fetches the stored events from history and follows live events, using
//! only eclipse-zenoh from PyPI and code protoc generates from our .proto.
//! Its virtual environment is the test's own, under `target/`; the test
//! is skipped, saying so, only when PyPI cannot be reached or the machine
//! has no python3.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::{codec, v1};
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{FaultSpec, Noise, ThrusterRun};
use fleetdiag_testkit::process::Process;
use fleetdiag_testkit::{Service, collect, snapshot, wait_accepted, wait_events};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace")
        .to_path_buf()
}

/// The test's virtual environment with the example's requirements, or why
/// not: `Err(true)` when PyPI cannot be reached (or there is no python3).
fn venv() -> Result<PathBuf, bool> {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-client-venv");
    let python = dir.join("bin/python");
    let ready = dir.join(".requirements-installed");
    let requirements = repo().join("examples/python/requirements.txt");
    let wanted = std::fs::read_to_string(&requirements).expect("requirements");
    if std::fs::read_to_string(&ready).is_ok_and(|r| r == wanted) {
        return Ok(python);
    }
    let Ok(made) = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&dir)
        .status()
    else {
        eprintln!("no python3 on this machine");
        return Err(true);
    };
    assert!(made.success(), "python3 -m venv failed");
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "-q",
            "-r",
        ])
        .arg(&requirements)
        .output()
        .expect("pip runs");
    if !pip.status.success() {
        let why = String::from_utf8_lossy(&pip.stderr);
        let offline = [
            "NewConnectionError",
            "Temporary failure in name resolution",
            "Could not fetch",
            "No matching distribution",
            "Network is unreachable",
        ]
        .iter()
        .any(|s| why.contains(s));
        eprintln!("pip install failed:\n{why}");
        return Err(offline);
    }
    std::fs::write(&ready, wanted).expect("marker");
    Ok(python)
}

fn run(thruster: &str, epoch_ns: i64) -> SimThruster {
    let mut run = ThrusterRun::paper(
        vec![FaultSpec::step(FaultKind::Torque, 0.2, 2.0, None)],
        1000.0,
    );
    run.noise = Noise::LIGHT;
    run.epoch_ns = epoch_ns;
    run.duration_s = 4.0;
    SimThruster {
        id: ThrusterId::new("auv-py", thruster).expect("id"),
        run,
    }
}

/// The Python code protoc generates from our .proto, in a directory of its
/// own.
fn generate_python(python: &Path) -> tempfile::TempDir {
    let generated = tempfile::tempdir().expect("dir");
    let protoc = Command::new(python)
        .args(["-m", "grpc_tools.protoc", "-I"])
        .arg(repo().join("proto"))
        .arg(format!("--python_out={}", generated.path().display()))
        .arg(repo().join("proto/fleetdiag/v1/fleetdiag.proto"))
        .status()
        .expect("protoc runs");
    assert!(protoc.success(), "protoc failed");
    generated
}

/// The example client against `endpoint`, waiting for two live events;
/// its JSON lines as they come.
fn spawn_client(
    python: &Path,
    endpoint: &str,
    generated: &Path,
) -> (
    Process,
    tokio::sync::mpsc::UnboundedReceiver<serde_json::Value>,
) {
    let mut client = Process::spawn(
        Command::new(python)
            .arg(repo().join("examples/python/fleetdiag_client.py"))
            .args(["--mode", "peer", "--connect", endpoint])
            .arg("--gen")
            .arg(generated)
            .args(["--events", "2", "--within", "30"])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit()),
        "python client",
    );
    let stdout = client.child.stdout.take().expect("stdout");
    let (line_tx, lines) = tokio::sync::mpsc::unbounded_channel::<serde_json::Value>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Ok(v) = serde_json::from_str(&line) {
                let _ = line_tx.send(v);
            }
        }
    });
    (client, lines)
}

/// The client's next JSON line, within 30 s.
async fn next_line(
    lines: &mut tokio::sync::mpsc::UnboundedReceiver<serde_json::Value>,
) -> serde_json::Value {
    tokio::time::timeout(Duration::from_secs(30), lines.recv())
        .await
        .expect("the client answered in time")
        .expect("the client's output ended early")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_consumer_example_lists_fetches_and_follows() {
    let python = match tokio::task::spawn_blocking(venv).await.expect("venv task") {
        Ok(p) => p,
        Err(true) => {
            eprintln!(
                "skipped: PyPI cannot be reached, so the Python example's packages cannot be installed"
            );
            return;
        }
        Err(false) => panic!("the Python example's requirements did not install"),
    };
    let generated = generate_python(&python);

    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(dir.path(), "[service]\ninstance_id = \"py\"\n").await;
    let session = service.peer().await;
    let (_sub, events) = collect(&session, keys::ALL_EVENTS, codec::decode_event).await;
    let first = run("t0", 1_800_000_000_000_000_000);
    let sent = publish_fleet(&session, std::slice::from_ref(&first), 100, None)
        .await
        .expect("published");
    let statuses = wait_accepted(&session, &first.id.status_key(), sent.samples).await;
    let stored = wait_events(&events, &statuses).await;
    assert!(
        stored
            .iter()
            .any(|e| e.to_state == v1::DiagnosisState::Isolated as i32),
        "{stored:?}"
    );

    let (mut client, mut lines) = spawn_client(&python, &service.endpoint, generated.path());
    let mut got: Vec<serde_json::Value> = Vec::new();
    loop {
        let v = next_line(&mut lines).await;
        let subscribed = v.get("subscribed").is_some();
        got.push(v);
        if subscribed {
            break;
        }
    }
    // Listed: the active torque fault.
    let status: Vec<&serde_json::Value> = got.iter().filter_map(|v| v.get("status")).collect();
    assert_eq!(status.len(), 1, "{got:?}");
    assert_eq!(status[0]["thruster"], "auv-py/t0");
    assert_eq!(status[0]["active"], true);
    assert_eq!(status[0]["kind"], "FAULT_KIND_TORQUE");
    // Fetched: exactly the stored events, in order.
    let history: Vec<u64> = got
        .iter()
        .filter_map(|v| v.get("history")?["sequence"].as_u64())
        .collect();
    let expected: Vec<u64> = snapshot(&events).iter().map(|e| e.event_sequence).collect();
    assert_eq!(history, expected);

    // Followed: a new fault's live events.
    let second = run("t1", 1_800_000_000_000_000_000);
    publish_fleet(&session, std::slice::from_ref(&second), 100, None)
        .await
        .expect("published");
    let mut live = Vec::new();
    while live.len() < 2 {
        let v = next_line(&mut lines).await;
        assert!(v.get("timeout").is_none(), "{v}");
        if let Some(e) = v.get("event") {
            live.push(e.clone());
        }
    }
    assert!(
        live.iter().all(|e| e["thruster"] == "auv-py/t1"),
        "{live:?}"
    );
    assert_eq!(live[0]["sequence"], 1);
    let status = client.wait(Duration::from_secs(10));
    assert!(status.success(), "the client exited with {status}");
    service.stop().await;
}
