//! `fleetdiag demo`: the whole product in one process, on loopback, with no
//! router and no config file. The service listens on a free local port; a
//! simulated fleet and a consumer connect to it as separate Zenoh sessions;
//! every bank first commissions (learns its thruster's baseline), then the
//! paper's faults are injected on some thrusters; fault events are printed
//! as they arrive and a summary is scored against the injected truth.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use fleetdiag_proto::keys;
use fleetdiag_sim::fleet::Scenario;
use fleetdiag_sim::loopback;
use fleetdiag_sim::publish::publish_fleet;
use fleetdiag_sim::score::{ScoreReport, ScoringRules};
use tokio::sync::oneshot;

use crate::config::{LoadedConfig, ServiceConfig};
use crate::watch;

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
            speedup: 8.0,
            duration_s: 12.0 + COMMISSIONING_S,
        }
    }
}

/// The demo's result.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// The scorer's report.
    pub score: ScoreReport,
    /// Samples published.
    pub samples_sent: u64,
    /// Samples the service accepted.
    pub samples_accepted: u64,
}

fn peer_config(connect: &str) -> anyhow::Result<zenoh::Config> {
    loopback::config("peer", None, Some(connect)).map_err(|e| anyhow::anyhow!("{e}"))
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

/// Sample time each bank spends learning its thruster's baseline before it
/// diagnoses (the default `commissioning.min_window_s` and a noise
/// warm-up, with a margin), s: the paper's faults start this much later.
pub const COMMISSIONING_S: f64 = 13.0;

fn scenario(opts: &DemoOptions) -> anyhow::Result<Scenario> {
    let mut s = Scenario::paper(opts.vehicles, opts.thrusters);
    for rule in &mut s.faults {
        rule.start_s += COMMISSIONING_S;
        rule.end_s = rule.end_s.map(|end| end + COMMISSIONING_S);
    }
    // Real-looking telemetry: sensor noise and quantisation, a moving vehicle.
    s.noise = fleetdiag_sim::scenario::Noise::LIGHT;
    s.vehicle_speed = fleetdiag_sim::telemetry::dynamic_vehicle_speed(s.seed);
    s.rate_hz = opts.rate_hz;
    s.batch = opts.batch;
    s.duration_s = opts.duration_s;
    s.epoch_ns = SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos() as i64;
    s.validate().map_err(anyhow::Error::msg)?;
    Ok(s)
}

/// Runs the demo, printing events as they arrive to stdout.
pub async fn run(opts: DemoOptions) -> anyhow::Result<DemoReport> {
    let endpoint = loopback::endpoint()?;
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
    let recorder =
        fleetdiag_sim::score::Recorder::start(&consumer, |e| println!("{}", watch::event_row(e)))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;

    let sim = zenoh::open(peer_config(&endpoint)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    wait_for_instance(&sim, &instance).await?;
    wait_for_instance(&consumer, &instance).await?;
    let thrusters = scenario(&opts)?.thrusters()?;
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

    let rec = recorder.snapshot();
    let score = fleetdiag_sim::score::score(
        &rec.truths,
        &rec.events,
        &rec.estimates,
        ScoringRules::default(),
    );
    Ok(DemoReport {
        score,
        samples_sent: report.samples,
        samples_accepted: accepted,
    })
}

/// The summary table.
pub fn summary(report: &DemoReport) -> String {
    format!(
        "\nsummary: {} samples sent, {} accepted\n{}",
        report.samples_sent,
        report.samples_accepted,
        fleetdiag_sim::score::table(&report.score)
    )
}
