//! The deployment's own config files, with ports and paths parameterised:
//! a real Zenoh router (a session in router mode loading
//! `deploy/zenoh/router.json5`, access control with default deny,
//! user/password authentication, mutual TLS), the real service loading
//! `deploy/service/fleetdiag.toml`, and clients loading the shipped client
//! configs, certificates made as `deploy/pki/gen-test-pki.sh` makes them
//! (in-process, `fleetdiag_testkit::pki`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use fleetdiag::config::ServiceConfig;
use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};
use fleetdiag_testkit::{TIMEOUT, collect, free_port, logs_from_env, recommission, snapshot};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

use fleetdiag::service::Running as RunningService;

/// The deploy tree instantiated in a temporary directory.
struct Deploy {
    dir: tempfile::TempDir,
}

impl Deploy {
    /// `quic`: the shipped QUIC endpoints (mutual TLS), with their metadata,
    /// on a loopback port; otherwise TCP endpoints (user/password only).
    fn new(quic: bool) -> Deploy {
        let dir = tempfile::tempdir().expect("dir");
        let port = if quic {
            fleetdiag_testkit::loopback::free_udp_port().expect("free UDP port")
        } else {
            free_port()
        };
        let address = format!("127.0.0.1:{port}");
        let root = dir.path();
        for sub in ["zenoh", "service", "pki"] {
            std::fs::create_dir_all(root.join(sub)).expect("mkdir");
        }
        // The test PKI in the layout of deploy/pki/gen-test-pki.sh, made
        // in-process: a fresh machine needs no openssl.
        fleetdiag_testkit::pki::write(&root.join("pki")).expect("test PKI");
        fleetdiag_testkit::pki::write(&root.join("other-ca")).expect("other CA");
        let etc = format!("{}/", root.display());
        let state = format!("{}/state/", root.display());
        let substitute = |text: &str| {
            let text = text
                .replace("/etc/fleetdiag/", &etc)
                .replace("/var/lib/fleetdiag/", &state);
            let text = if quic {
                text.replace("router.example:7447", &address)
                    .replace("0.0.0.0:7447", &address)
            } else {
                text.replace(
                    "quic/router.example:7447?multistream=0",
                    &format!("tcp/{address}"),
                )
                .replace("quic/0.0.0.0:7447?multistream=0", &format!("tcp/{address}"))
            };
            assert!(
                !text.contains("router.example:7447") && !text.contains("0.0.0.0:7447"),
                "a shipped endpoint was not replaced:\n{text}"
            );
            text
        };
        for entry in std::fs::read_dir(repo().join("deploy/zenoh")).expect("deploy/zenoh") {
            let path = entry.expect("entry").path();
            let text = std::fs::read_to_string(&path).expect("read");
            let name = path
                .file_name()
                .expect("name")
                .to_string_lossy()
                .replace(".example", "");
            std::fs::write(root.join("zenoh").join(name), substitute(&text)).expect("write");
        }
        let service = std::fs::read_to_string(repo().join("deploy/service/fleetdiag.toml"))
            .expect("service config");
        std::fs::write(root.join("service/fleetdiag.toml"), substitute(&service)).expect("write");
        Deploy { dir }
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    fn client_config(&self, file: &str) -> zenoh::Config {
        // The endpoints are the shipped ones, with the test's address and port.
        zenoh::Config::from_file(self.path(&format!("zenoh/{file}"))).expect("client config loads")
    }

    async fn client(&self, file: &str) -> zenoh::Session {
        let mut c = self.client_config(file);
        // Fail fast in tests instead of retrying forever.
        c.insert_json5("connect/exit_on_failure", "true")
            .expect("exit");
        tokio::time::timeout(TIMEOUT, zenoh::open(c))
            .await
            .expect("in time")
            .expect("client connects")
    }

    async fn refused(&self, config: zenoh::Config) -> bool {
        let mut c = config;
        c.insert_json5("connect/exit_on_failure", "true")
            .expect("exit");
        c.insert_json5("connect/timeout_ms", "2000")
            .expect("timeout");
        match tokio::time::timeout(TIMEOUT, zenoh::open(c))
            .await
            .expect("in time")
        {
            Err(_) => true,
            Ok(s) => {
                let _ = s.close().await;
                false
            }
        }
    }

    async fn router(&self) -> zenoh::Session {
        let c =
            zenoh::Config::from_file(self.path("zenoh/router.json5")).expect("router.json5 loads");
        tokio::time::timeout(TIMEOUT, zenoh::open(c))
            .await
            .expect("in time")
            .expect("router opens")
    }

    async fn service(&self) -> RunningService {
        let loaded = ServiceConfig::load(&self.path("service/fleetdiag.toml"))
            .expect("shipped service config parses")
            .resolve(&self.path("service"))
            .expect("resolves");
        let service = fleetdiag_testkit::harness::spawn(loaded).await;
        assert_eq!(service.instance, "shore-1");
        service
    }
}

/// Stops the service started by [`Deploy::service`] (it must stop cleanly),
/// then closes `sessions`.
async fn stop_all(service: RunningService, sessions: impl IntoIterator<Item = zenoh::Session>) {
    tokio::time::timeout(TIMEOUT, service.stop())
        .await
        .expect("stops")
        .expect("ran");
    for s in sessions {
        let _ = s.close().await;
    }
}

/// The shipped config commissions each bank for its first 10 s of sample
/// time: the paper's fault starts this much later.
const AFTER_COMMISSIONING_S: f64 = 12.0;

/// The shipped router's access control, passwords and certificates.
#[path = "deploy/access.rs"]
mod access;

fn vehicle_run(vehicle: &str, thruster: &str, kind: Option<FaultKind>) -> SimThruster {
    let faults = kind.map(|k| {
        let mut f = paper_fault(k);
        f.start_s += AFTER_COMMISSIONING_S;
        f.end_s = f.end_s.map(|e| e + AFTER_COMMISSIONING_S);
        f
    });
    let mut run = ThrusterRun::paper(faults.into_iter().collect(), 1000.0);
    run.duration_s = 6.0 + AFTER_COMMISSIONING_S;
    run.epoch_ns = 1_800_000_000_000_000_000;
    SimThruster {
        id: ThrusterId::new(vehicle, thruster).expect("id"),
        run,
    }
}

/// Waits until a status query from `consumer` sees `thruster` with `n` samples.
async fn wait_status(
    consumer: &zenoh::Session,
    id: &ThrusterId,
    n: u64,
) -> Vec<v1::ThrusterStatus> {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let st = fleetdiag::watch::query_status(consumer, &id.status_key())
            .await
            .expect("query");
        if st.iter().any(|s| s.samples_accepted >= n) || tokio::time::Instant::now() > deadline {
            return st;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

async fn wait_subscribed(session: &zenoh::Session, key: &str) {
    let publisher = session
        .declare_publisher(key.to_string())
        .await
        .expect("publisher");
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    while !publisher
        .matching_status()
        .await
        .is_ok_and(|m| m.matching())
    {
        assert!(
            tokio::time::Instant::now() < deadline,
            "no subscriber ever matched {key}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Ten bursts from one vehicle, each a new stream of 61 batches of 100
/// samples put as fast as the session takes them, through the shipped router
/// (QUIC on one stream, mutual TLS, ACL) to the shipped service: every sample
/// of every burst is accepted. Over zenoh 1.10's `tls/` link, 2 to 4 bursts
/// of 15 lost 4 to 11 batches when a write met a read on the same rustls
/// connection and the link was closed; over multi-stream QUIC, a new
/// stream's first batch could overtake its key's declaration and be dropped
/// by the router's access control (deploy/README.md, "Why QUIC, on one
/// stream").
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bursts_through_the_shipped_router_lose_nothing() {
    logs_from_env();
    let d = Deploy::new(true);
    let router = d.router().await;
    let service = d.service().await;
    let consumer = d.client("consumer-client.json5").await;
    let auv1 = d.client("vehicle-auv-1-client.json5").await;
    for burst in 0..10 {
        let run = vehicle_run("auv-1", &format!("t{burst}"), None);
        wait_subscribed(&auv1, &run.id.measurements_key()).await;
        let sent = publish_fleet(&auv1, std::slice::from_ref(&run), 100, None)
            .await
            .expect("published");
        assert_eq!(
            (sent.failed, sent.unmatched),
            (0, 0),
            "burst {burst}: {sent:?}"
        );
        let st = wait_status(&consumer, &run.id, sent.samples).await;
        assert_eq!(
            st.first().map(|s| s.samples_accepted),
            Some(sent.samples),
            "burst {burst}: {sent:?}"
        );
    }
    stop_all(service, [consumer, auv1, router]).await;
}

/// Issue 21 through the shipped router's access control: two members of a
/// group (the shipped service config with a group, the service's
/// credentials) share two vehicles (their own credentials, presence tokens
/// included), one each; one member stops and the other takes its vehicle
/// by the handover, with its commissioned baseline.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_group_shares_vehicles_through_the_shipped_router() {
    logs_from_env();
    let d = Deploy::new(false);
    let router = d.router().await;
    let member = |name: &str| {
        let mut config = ServiceConfig::load(&d.path("service/fleetdiag.toml"))
            .expect("shipped service config parses");
        config.service.instance_id = name.to_string();
        config.cluster.group = "shore".to_string();
        config.store.path = format!("{name}.redb");
        config.resolve(&d.path("service")).expect("resolves")
    };
    let one = fleetdiag_testkit::harness::spawn(member("shore-1")).await;
    let two = fleetdiag_testkit::harness::spawn(member("shore-2")).await;
    let consumer = d.client("consumer-client.json5").await;
    let auv1 = d.client("vehicle-auv-1-client.json5").await;
    let auv2 = d.client("vehicle-auv-2-client.json5").await;
    let run = |v: &str, s: f64| {
        let mut t = vehicle_run(v, "t0", None);
        t.run.duration_s = s;
        t
    };
    let (r1, r2) = (run("auv-1", 12.0), run("auv-2", 12.0));
    let (s1, s2) = tokio::join!(
        publish_fleet(&auv1, std::slice::from_ref(&r1), 100, None),
        publish_fleet(&auv2, std::slice::from_ref(&r2), 100, None)
    );
    let (s1, s2) = (s1.expect("published"), s2.expect("published"));
    let st1 = wait_status(&consumer, &r1.id, s1.samples).await;
    let st2 = wait_status(&consumer, &r2.id, s2.samples).await;
    assert_eq!(st1.len(), 1, "auv-1 answered once: {st1:?}");
    assert_eq!(st2.len(), 1, "auv-2 answered once: {st2:?}");
    assert_ne!(st1[0].instance_id, st2[0].instance_id, "one vehicle each");
    assert_eq!(st1[0].samples_accepted, s1.samples);
    assert_eq!(
        st1[0].baseline.as_ref().map(|b| b.state),
        Some(v1::BaselineState::Commissioned as i32)
    );
    // auv-1's owner stops: the other takes auv-1 from its handover.
    let (leaving, staying) = if st1[0].instance_id == one.instance {
        (one, two)
    } else {
        (two, one)
    };
    tokio::time::timeout(TIMEOUT, leaving.stop())
        .await
        .expect("stops")
        .expect("ran");
    let again = run("auv-1", 2.0);
    wait_subscribed(&auv1, &again.id.measurements_key()).await;
    let s = publish_fleet(&auv1, std::slice::from_ref(&again), 100, None)
        .await
        .expect("published");
    let st = wait_status(&consumer, &again.id, s.samples).await;
    assert_eq!(st.len(), 1, "{st:?}");
    assert_eq!(st[0].instance_id, staying.instance);
    assert_eq!(st[0].samples_accepted, s.samples);
    // 2 s of data cannot commission: the baseline came with the handover.
    assert_eq!(
        st[0].baseline.as_ref().map(|b| b.state),
        Some(v1::BaselineState::Commissioned as i32),
        "{:?}",
        st[0].baseline
    );
    stop_all(staying, [consumer, auv1, auv2, router]).await;
}

/// The first samples of a run, as a gateway would batch them.
fn first_records(run: &SimThruster) -> Vec<fleetdiag_sim::scenario::Record> {
    let mut out = Vec::new();
    run.run.simulate(|r| {
        if out.len() < 100 {
            out.push(*r);
        }
    });
    out
}

/// The shipped PKI script (for operators) makes the files the configs name,
/// as the in-process test PKI does; skipped, saying so, without openssl.
#[test]
fn the_shipped_pki_script_makes_what_the_configs_name() {
    if Command::new("openssl").arg("version").output().is_err() {
        eprintln!("skipped: no openssl on this machine (the tests use fleetdiag_testkit::pki)");
        return;
    }
    let (script, inprocess) = (
        tempfile::tempdir().expect("dir"),
        tempfile::tempdir().expect("dir"),
    );
    let status = Command::new("bash")
        .arg(repo().join("deploy/pki/gen-test-pki.sh"))
        .arg(script.path())
        .stdout(std::process::Stdio::null())
        .status()
        .expect("the script runs");
    assert!(status.success(), "PKI generation failed");
    fleetdiag_testkit::pki::write(inprocess.path()).expect("test PKI");
    let names = |dir: &Path| {
        let mut n: Vec<String> = std::fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        n.sort();
        n
    };
    assert_eq!(names(script.path()), names(inprocess.path()));
}
