//! `fleetdiag-sim demo`: the whole product in one process, on loopback, with no
//! router and no config file. The service listens on a free local port; a
//! simulated fleet and a consumer connect to it as separate Zenoh sessions;
//! every bank first commissions (learns its thruster's baseline), then the
//! paper's faults are injected on some thrusters; fault events are printed
//! as they arrive and a summary is scored against the injected truth.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use fleetdiag::config::{ConfigError, LoadedConfig, ServiceConfig};
use fleetdiag::link::{Link, LinkError};
use fleetdiag::service::ServiceError;
use fleetdiag::watch::{self, WatchError};
use fleetdiag_proto::keys;

use crate::fleet::Scenario;
use crate::publish::publish_fleet;
use crate::score::{ScoreReport, ScoringRules};

/// Why the demo stopped.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// A Zenoh session of the demo.
    #[error("demo session")]
    Link(#[from] LinkError),
    /// The service's config.
    #[error("demo service config")]
    Config(#[from] ConfigError),
    /// The service stopped with an error.
    #[error("demo service")]
    Service(#[from] ServiceError),
    /// The consumer's queries or subscriptions.
    #[error("demo consumer")]
    Watch(#[from] WatchError),
    /// The simulated fleet's ids.
    #[error("demo fleet")]
    Key(#[from] keys::KeyError),
    /// The scenario is invalid.
    #[error("demo scenario")]
    Scenario(#[from] crate::fleet::ScenarioError),
    /// The recorder could not subscribe, or a session did not close.
    #[error("demo transport")]
    Zenoh(#[source] zenoh::Error),
    /// The simulated fleet's generator failed.
    #[error("demo fleet")]
    Generator(#[from] crate::publish::GeneratorPanicked),
    /// The clock is before 1970.
    #[error("system clock")]
    Clock(#[from] std::time::SystemTimeError),
}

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

/// Sample time each bank spends learning its thruster's baseline before it
/// diagnoses (the default `commissioning.min_window_s` and a noise
/// warm-up, with a margin), s: the paper's faults start this much later.
pub const COMMISSIONING_S: f64 = 13.0;

fn scenario(opts: &DemoOptions) -> Result<Scenario, DemoError> {
    let mut s = Scenario::paper(opts.vehicles, opts.thrusters);
    for rule in &mut s.faults {
        rule.start_s += COMMISSIONING_S;
        rule.end_s = rule.end_s.map(|end| end + COMMISSIONING_S);
    }
    // Real-looking telemetry: sensor noise and quantisation, a moving vehicle.
    s.noise = crate::scenario::Noise::LIGHT;
    s.vehicle_speed = crate::telemetry::dynamic_vehicle_speed(s.seed);
    s.rate_hz = opts.rate_hz;
    s.batch = opts.batch;
    s.duration_s = opts.duration_s;
    s.epoch_ns = SystemTime::now().duration_since(UNIX_EPOCH)?.as_nanos() as i64;
    s.validate()?;
    Ok(s)
}

/// Runs the demo, printing events as they arrive to stdout.
pub async fn run(opts: DemoOptions) -> Result<DemoReport, DemoError> {
    let endpoint = fleetdiag::link::loopback_endpoint().map_err(LinkError::Port)?;
    let peer = Link::loopback("peer", None, Some(&endpoint));
    let mut config = ServiceConfig::default();
    config.zenoh.listen = vec![endpoint.clone()];
    config.service.instance_id = "demo".into();
    config.service.workers = 2;
    let loaded: LoadedConfig = config.resolve(std::path::Path::new("."))?;
    let service = fleetdiag::service::spawn(loaded).await?;
    let instance = service.instance.clone();

    let consumer = peer.open().await?;
    let recorder =
        crate::record::Recorder::start(&consumer, |e| println!("{}", watch::event_row(e)))
            .await
            .map_err(DemoError::Zenoh)?;

    let sim = peer.open().await?;
    let visible = Duration::from_secs(5);
    watch::wait_for_instance(&sim, &instance, visible).await?;
    watch::wait_for_instance(&consumer, &instance, visible).await?;
    let thrusters = scenario(&opts)?.thrusters()?;
    println!(
        "fleetdiag-sim demo: {} vehicles × {} thrusters at {} Hz over Zenoh on {endpoint}; {} s of simulated time at {}× real time\n",
        opts.vehicles, opts.thrusters, opts.rate_hz, opts.duration_s, opts.speedup
    );
    println!("{}", watch::HEADER);
    let report = publish_fleet(&sim, &thrusters, opts.batch, Some(opts.speedup)).await?;

    // Wait until the service has taken every sample.
    let statuses =
        watch::wait_accepted(&consumer, keys::ALL_STATUS, report.samples, visible * 2).await?;
    let accepted = statuses.iter().map(|s| s.samples_accepted).sum::<u64>();
    // And every event they counted has reached the recorder.
    let deadline = std::time::Instant::now() + visible;
    while !watch::events_arrived(&statuses, &recorder.snapshot().events)
        && std::time::Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    service.stop().await?;
    sim.close().await.map_err(DemoError::Zenoh)?;
    consumer.close().await.map_err(DemoError::Zenoh)?;

    let rec = recorder.snapshot();
    let score = crate::score::score(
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
        crate::score_table::table(&report.score)
    )
}
