//! Harness for end-to-end tests: a real service reading a real config file,
//! and real Zenoh peer sessions on `tcp/127.0.0.1:<free port>` with
//! multicast scouting off.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleetdiag::config::ServiceConfig;
use fleetdiag::service::RunReport;
use fleetdiag_proto::codec;
use fleetdiag_proto::v1;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// Every await in the tests is bounded by this.
pub const TIMEOUT: Duration = Duration::from_secs(30);

/// Logs of the processes under test (zenoh's and the service's) by
/// `RUST_LOG`, into the test's captured output; nothing when it is unset.
pub fn logs_from_env() {
    if std::env::var_os("RUST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_thread_names(true)
            .with_ansi(false)
            .with_test_writer()
            .try_init();
    }
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    fleetdiag_sim::loopback::free_port().expect("free port")
}

/// A running service instance.
#[derive(Debug)]
pub struct Service {
    /// Endpoint it listens on.
    pub endpoint: String,
    /// Its instance id.
    pub instance: String,
    stop: Option<oneshot::Sender<()>>,
    join: Option<JoinHandle<anyhow::Result<RunReport>>>,
}

impl Service {
    /// Writes `extra` (TOML, appended after the [zenoh] section) into a config
    /// file in `dir`, loads it the way `fleetdiag run --config` does, and
    /// starts the service listening on a fresh port.
    pub async fn start(dir: &Path, extra: &str) -> Service {
        Self::start_with_zenoh(dir, "", extra).await
    }

    /// As [`Service::start`], with `zenoh_extra` (lines) added to the
    /// [zenoh] section.
    pub async fn start_with_zenoh(dir: &Path, zenoh_extra: &str, extra: &str) -> Service {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let zenoh = format!("mode = \"peer\"\nlisten = [\"{endpoint}\"]\n{zenoh_extra}");
        Self::start_with(dir, &zenoh, &endpoint, extra).await
    }

    /// As [`Service::start`], but a client of the router at `router`.
    pub async fn start_client(dir: &Path, router: &str, extra: &str) -> Service {
        let zenoh = format!("mode = \"client\"\nconnect = [\"{router}\"]");
        Self::start_with(dir, &zenoh, router, extra).await
    }

    /// Starts with `zenoh` as the body of the [zenoh] section; `endpoint` is
    /// where [`Service::peer`] connects.
    async fn start_with(dir: &Path, zenoh: &str, endpoint: &str, extra: &str) -> Service {
        let endpoint = endpoint.to_string();
        // The simulated plants are their datasheets: diagnosis from the first
        // sample unless a test commissions (`[commissioning]` in `extra`).
        let commissioning = if extra.contains("[commissioning]") {
            ""
        } else {
            "\n[commissioning]\ncommission = \"off\"\n"
        };
        let text =
            format!("[zenoh]\n{zenoh}\nmulticast_scouting = false\n\n{extra}\n{commissioning}");
        let path = dir.join("fleetdiag.toml");
        std::fs::write(&path, text).expect("write config");
        let loaded = ServiceConfig::load(&path)
            .expect("config parses")
            .resolve(dir)
            .expect("config resolves");
        let (stop, stop_rx) = oneshot::channel::<()>();
        let (ready, ready_rx) = oneshot::channel();
        let join = tokio::spawn(fleetdiag::service::run(
            loaded,
            async {
                let _ = stop_rx.await;
            },
            Some(ready),
        ));
        let instance = tokio::time::timeout(TIMEOUT, ready_rx)
            .await
            .expect("ready in time")
            .expect("ready");
        Service {
            endpoint,
            instance,
            stop: Some(stop),
            join: Some(join),
        }
    }

    /// A peer session connected to the service (or its router), once the
    /// service is visible.
    pub async fn peer(&self) -> zenoh::Session {
        self.session("peer").await
    }

    /// A session in `mode` connected to the service's endpoint, once the
    /// service is visible.
    pub async fn session(&self, mode: &str) -> zenoh::Session {
        let c = fleetdiag_sim::loopback::config(mode, None, Some(&self.endpoint)).expect("config");
        let s = tokio::time::timeout(TIMEOUT, zenoh::open(c))
            .await
            .expect("open in time")
            .expect("open");
        tokio::time::timeout(
            TIMEOUT,
            fleetdiag::demo::wait_for_instance(&s, &self.instance),
        )
        .await
        .expect("visible in time")
        .expect("visible");
        s
    }

    /// Stops the service and waits for its report.
    pub async fn stop(mut self) -> RunReport {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        let join = self.join.take().expect("running");
        tokio::time::timeout(TIMEOUT, join)
            .await
            .expect("stopped in time")
            .expect("joined")
            .expect("ran")
    }
}

/// A Zenoh router (a session in router mode) on `endpoint`, optionally
/// connected to `connect`.
pub async fn router(endpoint: &str, connect: Option<&str>) -> zenoh::Session {
    let c = fleetdiag_sim::loopback::config("router", Some(endpoint), connect).expect("config");
    tokio::time::timeout(TIMEOUT, zenoh::open(c))
        .await
        .expect("router opens in time")
        .expect("router opens")
}

/// Collected messages of one kind.
pub type Collected<T> = Arc<Mutex<Vec<T>>>;

/// Subscribes and decodes every message on `key` into a shared vector.
pub async fn collect<T: Send + 'static>(
    session: &zenoh::Session,
    key: &str,
    decode: fn(&[u8]) -> Result<T, codec::DecodeError>,
) -> (zenoh::pubsub::Subscriber<()>, Collected<T>) {
    let out: Collected<T> = Arc::default();
    let o = out.clone();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s| {
            if let Ok(m) = decode(&s.payload().to_bytes()) {
                o.lock().unwrap_or_else(|p| p.into_inner()).push(m);
            }
        })
        .await
        .expect("subscribe");
    (sub, out)
}

/// A snapshot of a collected vector.
pub fn snapshot<T: Clone>(c: &Collected<T>) -> Vec<T> {
    c.lock().unwrap_or_else(|p| p.into_inner()).clone()
}

/// Polls the status of every thruster until their accepted samples sum to
/// `expected` (or the timeout); returns the last answer.
pub async fn wait_accepted(
    session: &zenoh::Session,
    selector: &str,
    expected: u64,
) -> Vec<v1::ThrusterStatus> {
    let deadline = tokio::time::Instant::now() + TIMEOUT;
    loop {
        let statuses = fleetdiag::watch::query_status(session, selector)
            .await
            .expect("query");
        let sum: u64 = statuses.iter().map(|s| s.samples_accepted).sum();
        if sum >= expected || tokio::time::Instant::now() > deadline {
            return statuses;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Sends a query on a thruster's commission key from `session` and returns
/// the restarted baseline it is answered with (None: no answer within
/// `within`, as when the router refuses the query).
pub async fn recommission(
    session: &zenoh::Session,
    commission_key: &str,
    within: Duration,
) -> Option<v1::Baseline> {
    let replies = session.get(commission_key).await.expect("query sent");
    let reply = tokio::time::timeout(within, replies.recv_async())
        .await
        .ok()?
        .ok()?;
    let sample = reply.result().ok()?;
    Some(codec::decode_baseline(&sample.payload().to_bytes()).expect("a baseline"))
}
