//! The service in-process, as `fleetdiag run --config` starts it: a real
//! config file, real Zenoh sessions on loopback.

use std::path::Path;

use fleetdiag::config::ServiceConfig;
use fleetdiag::service::{RunReport, Running};

use crate::{TIMEOUT, commissioning_off_unless, free_port, loopback};

/// Starts the service on `loaded` in this runtime ([`fleetdiag::service::spawn`]),
/// bounded by [`TIMEOUT`].
pub async fn spawn(loaded: fleetdiag::config::LoadedConfig) -> Running {
    tokio::time::timeout(TIMEOUT, fleetdiag::service::spawn(loaded))
        .await
        .expect("ready in time")
        .expect("ready")
}

/// A running service instance.
#[derive(Debug)]
pub struct Service {
    /// Endpoint it listens on.
    pub endpoint: String,
    /// Its instance id.
    pub instance: String,
    running: Running,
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
        let running = spawn(loaded).await;
        Service {
            endpoint,
            instance: running.instance.clone(),
            running,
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
    pub async fn stop(self) -> RunReport {
        tokio::time::timeout(TIMEOUT, self.running.stop())
            .await
            .expect("stopped in time")
            .expect("ran")
    }
}
