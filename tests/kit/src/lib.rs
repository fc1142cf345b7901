//! The test kit of fleetdiag's tests (dev-only): loopback Zenoh configs and
//! free ports, the service in-process ([`harness::Service`]) and as a
//! process ([`process::Process`]), sessions that collect what the service
//! publishes, and polling for what can be observed instead of sleeping.

use std::time::{Duration, Instant};

pub mod harness;
pub mod partition;
pub mod pki;
pub mod process;
pub mod sessions;

pub use harness::Service;
pub use sessions::{
    Collected, collect, recommission, router, snapshot, wait_accepted, wait_events, wait_len,
};

/// Every await in the tests is bounded by this.
pub const TIMEOUT: Duration = Duration::from_secs(30);

/// Zenoh on loopback, as the tests use it: `tcp/127.0.0.1:<free port>`,
/// multicast scouting off ([`fleetdiag::link`]).
pub mod loopback {
    pub use fleetdiag::link::{free_port, free_udp_port, loopback_endpoint as endpoint};

    /// A session config in `mode` listening on and/or connecting to one endpoint.
    pub fn config(
        mode: &str,
        listen: Option<&str>,
        connect: Option<&str>,
    ) -> Result<zenoh::Config, fleetdiag::link::LinkError> {
        fleetdiag::link::Link::loopback(mode, listen, connect).zenoh_config()
    }
}

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    loopback::free_port().expect("free port")
}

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

/// The `[commissioning]` lines a test's config gets: the simulated plants
/// are their datasheets, so diagnosis runs from the first sample unless the
/// test commissions (`[commissioning]` in its own `extra`).
pub fn commissioning_off_unless(extra: &str) -> &'static str {
    if extra.contains("[commissioning]") {
        ""
    } else {
        "\n[commissioning]\ncommission = \"off\"\n"
    }
}

/// Polls `probe` every 20 ms until it gives a value or `within` has passed.
pub fn poll_until<T>(within: Duration, mut probe: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + within;
    loop {
        if let Some(v) = probe() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// As [`poll_until`], for an async probe, on the tokio timer.
pub async fn poll_until_async<T, F>(within: Duration, mut probe: impl FnMut() -> F) -> Option<T>
where
    F: std::future::Future<Output = Option<T>>,
{
    let deadline = tokio::time::Instant::now() + within;
    loop {
        if let Some(v) = probe().await {
            return Some(v);
        }
        if tokio::time::Instant::now() >= deadline {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits up to 20 s until `session` sees the liveliness token of the
/// service instance `instance`.
pub async fn visible(session: &zenoh::Session, instance: &str) {
    fleetdiag::watch::wait_for_instance(session, instance, Duration::from_secs(20))
        .await
        .expect("service visible");
}
