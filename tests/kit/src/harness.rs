//! The service in-process, as `fleetdiag run --config` starts it: a real
//! config file, real Zenoh sessions on loopback.

use std::path::Path;

use fleetdiag::config::ServiceConfig;
use fleetdiag::service::{RunReport, ServiceError};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use crate::{TIMEOUT, commissioning_off_unless, free_port, loopback};

/// The sender that stops a service started by [`spawn`], and its task.
pub type Running = (
    oneshot::Sender<()>,
    JoinHandle<Result<RunReport, ServiceError>>,
);

/// Starts `fleetdiag::service::run` on `loaded` in this runtime and waits
/// until it is ready: its stop sender, its task and its instance id.
pub async fn spawn(
    loaded: fleetdiag::config::LoadedConfig,
) -> (
    oneshot::Sender<()>,
    JoinHandle<Result<RunReport, ServiceError>>,
    String,
) {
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
    (stop, join, instance)
}

/// A running service instance.
#[derive(Debug)]
pub struct Service {
    /// Endpoint it listens on.
    pub endpoint: String,
    /// Its instance id.
    pub instance: String,
    stop: Option<oneshot::Sender<()>>,
    join: Option<JoinHandle<Result<RunReport, ServiceError>>>,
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
        let commissioning = commissioning_off_unless(extra);
        let text =
            format!("[zenoh]\n{zenoh}\nmulticast_scouting = false\n\n{extra}\n{commissioning}");
        let path = dir.join("fleetdiag.toml");
        std::fs::write(&path, text).expect("write config");
        let loaded = ServiceConfig::load(&path)
            .expect("config parses")
            .resolve(dir)
            .expect("config resolves");
        let (stop, join, instance) = spawn(loaded).await;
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
        let c = loopback::config(mode, None, Some(&self.endpoint)).expect("config");
        let s = tokio::time::timeout(TIMEOUT, zenoh::open(c))
            .await
            .expect("open in time")
            .expect("open");
        crate::visible(&s, &self.instance).await;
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
