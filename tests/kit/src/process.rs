//! The service as a process: a child process killed when dropped (a
//! failing test leaves none behind), the service's config file, the service
//! binary started on it, its RSS, and its Prometheus metrics over HTTP.

pub use crate::visible;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// Writes `fleetdiag.toml` in `dir` for a service that listens on
/// `endpoint` as a peer and serves metrics on a free loopback port; `extra`
/// follows the `[service]` lines (more of its keys, then any further
/// sections). Returns the file and the metrics address.
pub fn metrics_service_config(
    dir: &Path,
    endpoint: &str,
    instance_id: &str,
    extra: &str,
) -> (PathBuf, String) {
    let port = crate::free_port();
    let metrics_addr = format!("127.0.0.1:{port}");
    let config = dir.join("fleetdiag.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nmode = \"peer\"\nlisten = [\"{endpoint}\"]\n\n\
             [service]\ninstance_id = \"{instance_id}\"\nmetrics_addr = \"{metrics_addr}\"\n{extra}{}",
            crate::commissioning_off_unless(extra)
        ),
    )
    .expect("write config");
    (config, metrics_addr)
}

/// A child process, SIGKILLed and reaped when dropped.
#[derive(Debug)]
pub struct Process {
    /// The child.
    pub child: Child,
    /// What it is, for messages.
    pub what: &'static str,
}

impl Process {
    /// `<service_bin> run --config <config>` (pass
    /// `env!("CARGO_BIN_EXE_fleetdiag")`), logging warnings to the test's stderr.
    pub fn service(service_bin: &str, config: &Path) -> Self {
        Self::spawn(
            Command::new(service_bin)
                .args(["run", "--config", config.to_str().expect("utf-8")])
                .env("RUST_LOG", "warn")
                .stdout(Stdio::null())
                .stderr(Stdio::inherit()),
            "fleetdiag run",
        )
    }

    /// Spawns `command`.
    pub fn spawn(command: &mut Command, what: &'static str) -> Self {
        let child = command
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {what}: {e}"));
        Self { child, what }
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, then reap.
    pub fn kill(&mut self) {
        self.child.kill().expect("SIGKILL");
        self.child.wait().expect("reaped");
    }

    /// Waits for it to exit within `bound`.
    pub fn wait(&mut self, bound: Duration) -> std::process::ExitStatus {
        let child = &mut self.child;
        crate::poll_until(bound, || child.try_wait().expect("wait"))
            .unwrap_or_else(|| panic!("{} did not finish in {bound:?}", self.what))
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Resident set size of a process, bytes (0 if it is gone).
pub fn rss_bytes(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// An HTTP GET of `path` on `addr`; the whole response, or "" when nothing answers.
pub fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect(addr) else {
        return String::new();
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    );
    let mut body = String::new();
    let _ = s.read_to_string(&mut body);
    body
}

/// The sum of every sample of a metric (`name` may include labels) in
/// Prometheus text.
pub fn metric_in(text: &str, name: &str) -> f64 {
    text.lines()
        .filter(|l| l.starts_with(name) && !l.starts_with('#'))
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        // Not `sum()`: a float sum of nothing is −0, printed as "-0".
        .fold(0.0, |total, v| total + v)
}

/// A metric scraped from the service's `/metrics` on `addr`; NaN when the
/// endpoint does not answer.
pub fn metric(addr: &str, name: &str) -> f64 {
    let text = http_get(addr, "/metrics");
    if text.is_empty() {
        f64::NAN
    } else {
        metric_in(&text, name)
    }
}
