//! `cpu BATCH THRUSTERS RATE`: CPU per sample by thread class, of the
//! service and of a count-only raw subscriber, each fed the same paced
//! stream in the same run (the ratio is what matters on a noisy machine).
//!
//! The classes are zenoh's receive threads (`rx-*`: TCP, routing and the
//! subscriber's callback), the tokio workers (`tokio-rt-worker`: the
//! service's decode and step; idle in the raw subscriber) and the rest
//! (zenoh's other runtimes, the main thread). Thread times are read from
//! `/proc/PID/task/TID/schedstat` (ns) before and after the stream.

use std::collections::HashMap;
use std::time::Duration;

use super::{ChildProc, Payloads, blast, free_port, publishers, wait_accepted, zconfig};

/// CPU per sample of one process, ns, by thread class.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct ClassCpu {
    pub(super) receive_ns: f64,
    pub(super) workers_ns: f64,
    pub(super) other_ns: f64,
}

impl ClassCpu {
    pub(super) fn total_ns(&self) -> f64 {
        self.receive_ns + self.workers_ns + self.other_ns
    }

    pub(super) fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "receive": self.receive_ns,
            "workers": self.workers_ns,
            "other": self.other_ns,
            "total": self.total_ns(),
        })
    }
}

/// One run: the service's and the raw subscriber's CPU per sample, and
/// whether the service took every sample.
#[derive(Debug, Clone, Copy)]
pub(super) struct CpuRun {
    pub(super) service: ClassCpu,
    pub(super) raw: ClassCpu,
    pub(super) service_lossless: bool,
    pub(super) samples: u64,
}

impl CpuRun {
    /// The service's CPU per sample over the raw subscriber's.
    pub(super) fn service_to_raw(&self) -> f64 {
        self.service.total_ns() / self.raw.total_ns()
    }

    pub(super) fn line(&self) -> String {
        format!(
            "service {:.0} ns (receive {:.0}, workers {:.0}, other {:.0}){}; raw count-only {:.0} ns (receive {:.0}, other {:.0}); service/raw {:.2}",
            self.service.total_ns(),
            self.service.receive_ns,
            self.service.workers_ns,
            self.service.other_ns,
            if self.service_lossless { "" } else { " LOSS" },
            self.raw.total_ns(),
            self.raw.receive_ns,
            self.raw.other_ns + self.raw.workers_ns,
            self.service_to_raw()
        )
    }
}

/// Run time of every thread of `pid`, ns, with its name.
fn thread_times(pid: u32) -> HashMap<u32, (String, u64)> {
    let mut out = HashMap::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for task in tasks.flatten() {
        let Some(tid) = task.file_name().to_str().and_then(|t| t.parse().ok()) else {
            continue;
        };
        let path = task.path();
        let comm = std::fs::read_to_string(path.join("comm")).unwrap_or_default();
        let ns = std::fs::read_to_string(path.join("schedstat"))
            .ok()
            .and_then(|s| s.split_whitespace().next()?.parse().ok())
            .unwrap_or(0);
        out.insert(tid, (comm.trim().to_string(), ns));
    }
    out
}

/// The CPU `pid`'s threads spent between two snapshots, per sample.
fn per_class(
    before: &HashMap<u32, (String, u64)>,
    after: &HashMap<u32, (String, u64)>,
    samples: u64,
) -> ClassCpu {
    let mut cpu = ClassCpu::default();
    for (tid, (name, ns)) in after {
        let spent = ns.saturating_sub(before.get(tid).map_or(0, |b| b.1)) as f64;
        let per_sample = spent / samples.max(1) as f64;
        if name.starts_with("rx-") {
            cpu.receive_ns += per_sample;
        } else if name.starts_with("tokio-rt-worker") {
            cpu.workers_ns += per_sample;
        } else {
            cpu.other_ns += per_sample;
        }
    }
    cpu
}

/// Rounds of the stream: about `seconds` at `rate` samples/s.
fn rounds(rate: f64, seconds: f64, batch: usize, thrusters: usize) -> u64 {
    ((rate * seconds) / (batch * thrusters) as f64)
        .ceil()
        .max(1.0) as u64
}

/// One process fed the paced stream after a warm-up (banks made, keys
/// declared): its CPU per sample, and whether `check` saw every sample.
async fn measure(
    child_args: &[&str],
    prefix: &str,
    (batch, thrusters, rate, seconds): (usize, usize, f64, f64),
    service: bool,
    telemetry: bool,
) -> (ClassCpu, bool, u64) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut args: Vec<&str> = child_args.to_vec();
    args.insert(1, &endpoint);
    let mut child = ChildProc::spawn(&args);
    let pid = child.child.id();
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads = if telemetry {
        Payloads::telemetry(thrusters, batch, prefix)
    } else {
        Payloads::new(thrusters, batch, prefix)
    };
    let pubs = publishers(&session, &payloads.keys).await;
    let warmup = rounds(rate, 0.3, batch, thrusters);
    let sent_warmup = warmup * (batch * thrusters) as u64;
    blast(&pubs, payloads.rounds(0, warmup), Some(rate / batch as f64)).await;
    if service {
        wait_accepted(&session, sent_warmup, Duration::from_secs(10)).await;
    } else {
        tokio::time::sleep(Duration::from_millis(500)).await;
        child.ask("report");
    }
    let msgs = payloads.rounds(warmup, rounds(rate, seconds, batch, thrusters));
    let sent = (msgs.len() * batch) as u64;
    let before = thread_times(pid);
    blast(&pubs, msgs, Some(rate / batch as f64)).await;
    let complete = if service {
        let total = wait_accepted(&session, sent_warmup + sent, Duration::from_secs(5)).await;
        total >= sent_warmup + sent
    } else {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let got: u64 = child
            .ask("report")
            .split_whitespace()
            .next()
            .and_then(|m| m.parse().ok())
            .unwrap_or(0);
        got * batch as u64 >= sent
    };
    let after = thread_times(pid);
    let _ = session.close().await;
    child.finish();
    (per_class(&before, &after, sent), complete, sent)
}

/// The service, then the raw count-only subscriber, on the same paced
/// stream: the bench's steady streams, or telemetry-like ones
/// ([`Payloads::telemetry`]: jittered times, noise, the vehicle moving).
pub(super) async fn cpu_per_sample(
    batch: usize,
    thrusters: usize,
    rate: f64,
    telemetry: bool,
) -> CpuRun {
    let (service, service_lossless, samples) =
        service_cpu_per_sample(batch, thrusters, rate, telemetry).await;
    let shape = (batch, thrusters, rate, 2.0);
    let count = thrusters.to_string();
    let sink = ["sink", "count", &count, "cpu-"];
    let (raw, _, _) = measure(&sink, "cpu-", shape, false, telemetry).await;
    CpuRun {
        service,
        raw,
        service_lossless,
        samples,
    }
}

/// The service alone on a paced stream, steady or telemetry-like: its CPU
/// per sample, whether it took every sample, and the samples measured.
pub(super) async fn service_cpu_per_sample(
    batch: usize,
    thrusters: usize,
    rate: f64,
    telemetry: bool,
) -> (ClassCpu, bool, u64) {
    let shape = (batch, thrusters, rate, 2.0);
    measure(&["service"], "cpu-", shape, true, telemetry).await
}
