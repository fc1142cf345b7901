//! `fleetdiag demo`: the whole product in one process, on loopback, with no
//! router and no config file. The service listens on a free local port; a
//! simulated fleet and a consumer connect to it as separate Zenoh sessions;
//! the paper's faults are injected on some thrusters; fault events are
//! printed as they arrive and a summary is scored against the injected truth.

use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::codec;
use fleetdiag_proto::keys::{self, ThrusterId};
use fleetdiag_proto::v1;
use fleetdiag_sim::publish::{SimThruster, publish_fleet};
use fleetdiag_sim::scenario::{FaultSpec, ThrusterRun, paper_fault};
use tokio::sync::oneshot;

use crate::config::{LoadedConfig, ServiceConfig};
use crate::watch;

/// Settling time before identification errors are scored, s.
const SETTLING_S: f64 = 0.5;

/// Options of the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Vehicles.
    pub vehicles: usize,
    /// Thrusters per vehicle.
    pub thrusters: usize,
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Samples per batch.
    pub batch: usize,
    /// Simulated time per wall time.
    pub speedup: f64,
    /// Simulated duration, s.
    pub duration_s: f64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            vehicles: 3,
            thrusters: 4,
            rate_hz: 1000.0,
            batch: 100,
            speedup: 4.0,
            duration_s: 12.0,
        }
    }
}

/// The scored outcome for one thruster.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoRow {
    /// Thruster.
    pub id: ThrusterId,
    /// The injected fault, if any.
    pub injected: Option<FaultSpec>,
    /// Kinds isolated, in order.
    pub isolated_as: Vec<FaultKind>,
    /// Events on this thruster.
    pub events: usize,
    /// Onset to first isolation, s.
    pub delay_s: Option<f64>,
    /// Largest identification error after settling, % of amplitude.
    pub max_error_pct: Option<f64>,
}

impl DemoRow {
    /// Whether the row is what the injection should give.
    pub fn correct(&self) -> bool {
        match &self.injected {
            None => self.events == 0,
            Some(f) => {
                !self.isolated_as.is_empty() && self.isolated_as.iter().all(|&k| k == f.kind)
            }
        }
    }
}

/// The demo's result.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// Per-thruster rows.
    pub rows: Vec<DemoRow>,
    /// Samples published.
    pub samples_sent: u64,
    /// Samples the service accepted.
    pub samples_accepted: u64,
}

fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

fn peer_config(connect: &str) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let e = |e: zenoh::Error| anyhow::anyhow!("{e}");
    c.insert_json5("mode", "\"peer\"").map_err(e)?;
    c.insert_json5("connect/endpoints", &format!("[\"{connect}\"]"))
        .map_err(e)?;
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(e)?;
    Ok(c)
}

/// Waits until the service's liveliness token is visible from `session`.
pub async fn wait_for_instance(session: &zenoh::Session, instance: &str) -> anyhow::Result<()> {
    let key = keys::instance_key(instance)?;
    for _ in 0..100 {
        if let Ok(replies) = session.liveliness().get(&key).await
            && let Ok(reply) = replies.recv_async().await
            && reply.result().is_ok()
        {
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    anyhow::bail!("service instance {instance} never became visible")
}

fn fleet(opts: &DemoOptions) -> anyhow::Result<Vec<SimThruster>> {
    let epoch_ns = SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos() as i64;
    let mut out = Vec::new();
    for v in 0..opts.vehicles {
        for t in 0..opts.thrusters {
            let id = ThrusterId::new(&format!("auv-{}", v + 1), &format!("t{t}"))?;
            // One fault kind per vehicle, on the thruster with the vehicle's
            // number; the others stay healthy.
            let faults = if t == v + 1 {
                vec![paper_fault(FaultKind::ALL[v % 3])]
            } else {
                Vec::new()
            };
            let mut run = ThrusterRun::paper(faults, opts.rate_hz);
            run.duration_s = opts.duration_s;
            run.epoch_ns = epoch_ns;
            run.seed = (v * 100 + t) as u64;
            out.push(SimThruster { id, run });
        }
    }
    Ok(out)
}

/// Runs the demo, printing events as they arrive to stdout.
pub async fn run(opts: DemoOptions) -> anyhow::Result<DemoReport> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut config = ServiceConfig::default();
    config.zenoh.listen = vec![endpoint.clone()];
    config.service.instance_id = "demo".into();
    config.service.workers = 2;
    let loaded: LoadedConfig = config.resolve(std::path::Path::new("."))?;
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let (ready_tx, ready_rx) = oneshot::channel();
    let service = tokio::spawn(crate::service::run(
        loaded,
        async {
            let _ = stop_rx.await;
        },
        Some(ready_tx),
    ));
    let instance = ready_rx.await?;

    let consumer = zenoh::open(peer_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let events: Arc<Mutex<Vec<v1::FaultEvent>>> = Arc::default();
    let estimates: Arc<Mutex<Vec<v1::EstimateUpdate>>> = Arc::default();
    let ev = events.clone();
    let _event_sub = consumer
        .declare_subscriber(keys::ALL_EVENTS)
        .callback(move |s| {
            if let Ok(e) = codec::decode_event(&s.payload().to_bytes()) {
                println!("{}", watch::event_row(&e));
                ev.lock().unwrap_or_else(|p| p.into_inner()).push(e);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let es = estimates.clone();
    let _estimate_sub = consumer
        .declare_subscriber(keys::ALL_ESTIMATES)
        .callback(move |s| {
            if let Ok(e) = codec::decode_estimate(&s.payload().to_bytes()) {
                es.lock().unwrap_or_else(|p| p.into_inner()).push(e);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let sim = zenoh::open(peer_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    wait_for_instance(&sim, &instance).await?;
    wait_for_instance(&consumer, &instance).await?;
    let thrusters = fleet(&opts)?;
    println!(
        "fleetdiag demo: {} vehicles × {} thrusters at {} Hz over Zenoh on {endpoint}; {} s of simulated time at {}× real time\n",
        opts.vehicles, opts.thrusters, opts.rate_hz, opts.duration_s, opts.speedup
    );
    println!("{}", watch::HEADER);
    let report = publish_fleet(&sim, &thrusters, opts.batch, Some(opts.speedup)).await;

    // Wait until the service has taken every sample.
    let mut accepted = 0;
    for _ in 0..200 {
        let statuses = watch::query_status(&consumer, keys::ALL_STATUS).await?;
        accepted = statuses.iter().map(|s| s.samples_accepted).sum::<u64>();
        if accepted >= report.samples {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let _ = stop_tx.send(());
    service.await??;
    sim.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    consumer.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;

    let events = events.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let estimates = estimates.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let rows = thrusters
        .iter()
        .map(|t| score(t, &events, &estimates))
        .collect();
    Ok(DemoReport {
        rows,
        samples_sent: report.samples,
        samples_accepted: accepted,
    })
}

fn score(t: &SimThruster, events: &[v1::FaultEvent], estimates: &[v1::EstimateUpdate]) -> DemoRow {
    let mine = |v: &str, th: &str| v == t.id.vehicle && th == t.id.thruster;
    let evs: Vec<&v1::FaultEvent> = events
        .iter()
        .filter(|e| mine(&e.vehicle_id, &e.thruster_id))
        .collect();
    let injected = t.run.faults.first().copied();
    let to_s = |ns: i64| (ns - t.run.epoch_ns) as f64 * 1e-9;
    let isolated: Vec<(f64, FaultKind)> = evs
        .iter()
        .filter(|e| e.to_state == v1::DiagnosisState::Isolated as i32)
        .filter_map(|e| {
            let kind = crate::wire::kind_from_wire(v1::FaultKind::try_from(e.kind).ok()?)?;
            Some((to_s(e.detection_ns), kind))
        })
        .collect();
    let delay_s = injected.and_then(|f| isolated.first().map(|(t, _)| t - f.start_s));
    let max_error_pct = injected.map(|f| {
        let end = f.end_s.unwrap_or(f64::INFINITY);
        estimates
            .iter()
            .filter(|e| mine(&e.vehicle_id, &e.thruster_id))
            .filter(|e| {
                let t = to_s(e.t_ns);
                t >= f.start_s + SETTLING_S && t < end
            })
            .map(|e| {
                let est = match f.kind {
                    FaultKind::Torque => e.torque_nm,
                    FaultKind::Resistance => e.resistance_ohm,
                    FaultKind::SpeedSensor => e.speed_bias_rad_s,
                };
                100.0 * (est - f.value(to_s(e.t_ns))).abs() / f.amplitude()
            })
            .fold(0.0, f64::max)
    });
    DemoRow {
        id: t.id.clone(),
        injected,
        isolated_as: isolated.iter().map(|(_, k)| *k).collect(),
        events: evs.len(),
        delay_s,
        max_error_pct,
    }
}

/// The summary table.
pub fn summary(report: &DemoReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "\nsummary: {} samples sent, {} accepted",
        report.samples_sent, report.samples_accepted
    );
    let _ = writeln!(
        s,
        "thruster        injected        isolated as     delay, s   max id. error, %   events   verdict"
    );
    for r in &report.rows {
        let injected = r
            .injected
            .map_or("-".to_string(), |f| f.kind.as_str().to_string());
        let isolated = if r.isolated_as.is_empty() {
            "-".to_string()
        } else {
            r.isolated_as
                .iter()
                .map(|k| k.as_str())
                .collect::<Vec<_>>()
                .join(",")
        };
        let _ = writeln!(
            s,
            "{:<15} {:<15} {:<15} {:<10} {:<18} {:<8} {}",
            r.id.to_string(),
            injected,
            isolated,
            r.delay_s.map_or("-".into(), |d| format!("{d:.3}")),
            r.max_error_pct.map_or("-".into(), |e| format!("{e:.2}")),
            r.events,
            if r.correct() { "ok" } else { "WRONG" }
        );
    }
    let ok = report.rows.iter().filter(|r| r.correct()).count();
    let _ = writeln!(
        s,
        "{ok}/{} thrusters diagnosed as injected",
        report.rows.len()
    );
    s
}
