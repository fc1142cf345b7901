//! The `fleetdiag` binary as a real process: `run` with a config file,
//! Prometheus metrics, SIGTERM shutdown; `watch`; `demo`.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use fleetdiag::proto::codec;
use fleetdiag::proto::keys::{self, ThrusterId};
use fleetdiag_fdi::FaultKind;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};
use fleetdiag_testkit::loopback;

use fleetdiag_testkit::process::{http_get, metric_in, metrics_service_config, visible};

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
    visible(&session, "proc-1").await;
    let (_sub, finals) =
        fleetdiag_testkit::collect(&session, keys::ALL_STATUS, codec::decode_status).await;
    let mut run = ThrusterRun::paper(vec![paper_fault(FaultKind::Torque)], 1000.0);
    run.duration_s = 6.0; // the torque fault (3–7 s) is still active at the end
    let th = SimThruster {
        id: ThrusterId::new("auv-9", "aft").expect("id"),
        run,
    };
    let report = publish_fleet(&session, std::slice::from_ref(&th), 100, None)
        .await
        .expect("published");
    let st = fleetdiag_testkit::wait_accepted(&session, &th.id.status_key(), report.samples).await;
    assert!(
        st.first()
            .is_some_and(|s| s.samples_accepted == report.samples),
        "samples not all accepted: {st:?}"
    );

    // A late consumer learns the active fault at once from `watch`.
    assert_watch_lists_the_fault(&session).await;

    assert_metrics_count(&metrics_addr, report.samples).await;

    let (exit, stderr) = sigterm_and_wait(&mut child).await;
    assert!(exit.success(), "exit {exit:?}: {stderr}");
    assert!(stderr.contains("stopped"), "{stderr}");
    let is_final =
        |s: &fleetdiag::proto::v1::ThrusterStatus| s.stale && s.samples_accepted == report.samples;
    let found = fleetdiag_testkit::poll_until(Duration::from_secs(10), || {
        let finals = finals.lock().unwrap_or_else(|p| p.into_inner());
        finals.iter().any(is_final).then_some(())
    });
    assert!(
        found.is_some(),
        "no final status: {:?}",
        finals.lock().unwrap_or_else(|p| p.into_inner())
    );
}

/// `watch` started after the fault lists it at once.
async fn assert_watch_lists_the_fault(session: &zenoh::Session) {
    let mut watch_out = Vec::new();
    let stop = tokio::time::sleep(Duration::from_millis(300));
    fleetdiag::watch::watch(session, keys::ALL_EVENTS, stop, &mut watch_out)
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
}

/// The Prometheus endpoint counts the samples and events, gives the batch
/// latency, and declares the stream's key once its worker's streams have
/// held still for a tick.
async fn assert_metrics_count(metrics_addr: &str, samples: u64) {
    let text = http_get(metrics_addr, "/metrics");
    assert_eq!(
        metric_in(&text, "fleetdiag_samples_accepted_total"),
        samples as f64,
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
            &http_get(metrics_addr, "/metrics"),
            "fleetdiag_declared_streams",
        );
    }
    assert_eq!(declared, 1.0);
    assert!(text.contains("fleetdiag_batch_latency_seconds"), "{text}");
}

/// SIGTERM, then the exit status and stderr once the process has stopped
/// (within 10 s).
async fn sigterm_and_wait(child: &mut std::process::Child) -> (std::process::ExitStatus, String) {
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
    (exit, stderr)
}

/// The scheduling policy and real-time priority of every thread of `pid`,
/// from `/proc/<pid>/task/<tid>/stat` (fields 41 and 40), with its name.
fn thread_scheduling(pid: u32) -> Vec<(String, u32, u32)> {
    let mut threads = Vec::new();
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).expect("tasks");
    for task in tasks.flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue; // the thread ended meanwhile
        };
        let (head, rest) = stat.rsplit_once(')').expect("stat has (comm)");
        let name = head.split_once('(').map_or("", |(_, n)| n).to_string();
        // `rest` starts at field 3 (state).
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let rt_priority = fields[40 - 3].parse().expect("rt_priority");
        let policy = fields[41 - 3].parse().expect("policy");
        threads.push((name, policy, rt_priority));
    }
    threads
}

const RT_PRIORITY: u32 = 7;

/// `fleetdiag run` with `realtime_priority = 7`, started through `wrapper`
/// (a command and its arguments, or nothing).
fn realtime_service(
    dir: &std::path::Path,
    endpoint: &str,
    wrapper: &[String],
) -> fleetdiag_testkit::process::Process {
    let (config, _) = metrics_service_config(
        dir,
        endpoint,
        "proc-rt",
        &format!("realtime_priority = {RT_PRIORITY}\n"),
    );
    let exe = env!("CARGO_BIN_EXE_fleetdiag");
    let mut command = match wrapper.split_first() {
        Some((program, args)) => {
            let mut c = Command::new(program);
            c.args(args).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    command
        .args(["run", "--config", config.to_str().expect("utf-8")])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    fleetdiag_testkit::process::Process::spawn(&mut command, "fleetdiag run")
}

/// Whether `wrapper` runs `true` successfully here.
fn wrapper_works(wrapper: &[String]) -> bool {
    wrapper.split_first().is_some_and(|(program, args)| {
        Command::new(program)
            .args(args)
            .arg("true")
            .status()
            .is_ok_and(|s| s.success())
    })
}

/// Once it answers, its runtime, its zenoh session and the link to this
/// test's peer (zenoh's rx/tx threads) all exist: every one of them must be
/// under `SCHED_FIFO` 7.
async fn assert_every_thread_fifo(
    mut service: fleetdiag_testkit::process::Process,
    endpoint: &str,
) {
    let session = peer(endpoint).await;
    visible(&session, "proc-rt").await;
    let threads = thread_scheduling(service.pid());
    const SCHED_FIFO: u32 = 1;
    let off: Vec<_> = threads
        .iter()
        .filter(|(_, policy, priority)| (*policy, *priority) != (SCHED_FIFO, RT_PRIORITY))
        .collect();
    assert!(
        off.is_empty(),
        "not under SCHED_FIFO {RT_PRIORITY}: {off:?}"
    );
    let named = |prefix: &str| threads.iter().any(|(n, _, _)| n.starts_with(prefix));
    assert!(
        named("tokio-rt-worker") && named("rx-") && named("tx-"),
        "tokio's and zenoh's threads were all looked at: {threads:?}"
    );
    eprintln!("{} threads under SCHED_FIFO {RT_PRIORITY}", threads.len());
    let _ = session.close().await;
    service.kill();
}

/// It exits at once, non-zero, saying what to change.
fn assert_refused(mut service: fleetdiag_testkit::process::Process) {
    let status = service.wait(Duration::from_secs(20));
    let mut stderr = String::new();
    service
        .child
        .stderr
        .take()
        .expect("stderr")
        .read_to_string(&mut stderr)
        .expect("read stderr");
    assert!(!status.success(), "started without the priority: {stderr}");
    assert!(
        stderr.contains(&format!("LimitRTPRIO={RT_PRIORITY}")),
        "{stderr}"
    );
}

/// `service.realtime_priority` as this test process may use it: where it
/// may use `SCHED_FIFO`, every thread of `fleetdiag run` runs under it,
/// tokio's and zenoh's (created after the setting, by inheritance); where it
/// may not, the service refuses to start and says what to change.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_priority_reaches_every_thread_or_is_refused_with_the_reason() {
    let permitted = fleetdiag::scheduling::permitted(RT_PRIORITY as u8);
    let dir = tempfile::tempdir().expect("dir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let service = realtime_service(dir.path(), &endpoint, &[]);
    if permitted {
        assert_every_thread_fifo(service, &endpoint).await;
    } else {
        assert_refused(service);
    }
}

/// The refusal, whoever runs the test: without CAP_SYS_NICE (dropped from
/// the bounding set) and with an RLIMIT_RTPRIO of 0 the service refuses to
/// start. Then, where this process may raise the limit to the priority (as
/// systemd's `LimitRTPRIO=` does for the shipped unit), it runs under it
/// without the capability.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_priority_follows_the_rtprio_limit_without_the_capability() {
    // prlimit sets RLIMIT_RTPRIO, then setpriv drops CAP_SYS_NICE.
    let limited = |limit: u32| -> Vec<String> {
        [
            "prlimit",
            &format!("--rtprio={limit}:{limit}"),
            "setpriv",
            "--bounding-set",
            "-sys_nice",
        ]
        .map(String::from)
        .to_vec()
    };
    let none = limited(0);
    if !wrapper_works(&none) {
        eprintln!(
            "setpriv cannot drop CAP_SYS_NICE here (needs util-linux and CAP_SETPCAP): skipped"
        );
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    assert_refused(realtime_service(dir.path(), &endpoint, &none));
    let enough = limited(RT_PRIORITY);
    // Raising the hard limit needs CAP_SYS_RESOURCE (systemd has it).
    if !wrapper_works(&enough) {
        eprintln!(
            "prlimit cannot raise RLIMIT_RTPRIO here (needs CAP_SYS_RESOURCE): that half skipped"
        );
        return;
    }
    let service = realtime_service(dir.path(), &endpoint, &enough);
    assert_every_thread_fifo(service, &endpoint).await;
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
