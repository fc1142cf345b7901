//! `fleetdiag-sim`: the simulated thruster fleet. All logic lives in the library.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::codec;
use fleetdiag_sim::demo;
use fleetdiag_sim::figures::{table, write_figures};
use fleetdiag_sim::fleet::Scenario;
use fleetdiag_sim::paper::reproduce_section_5;
use fleetdiag_sim::publish::{Generator, Pacing, publish_fleet_with};
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};
use fleetdiag_sim::score::{self, Gate, ScoringRules};

#[derive(Debug, Parser)]
#[command(
    name = "fleetdiag-sim",
    version,
    about = "Simulated thruster fleet with injected faults, and its scorer"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Fault {
    Torque,
    Resistance,
    SpeedSensor,
    None,
}

impl Fault {
    fn kind(self) -> Option<FaultKind> {
        match self {
            Fault::Torque => Some(FaultKind::Torque),
            Fault::Resistance => Some(FaultKind::Resistance),
            Fault::SpeedSensor => Some(FaultKind::SpeedSensor),
            Fault::None => None,
        }
    }
}

/// How to reach Zenoh.
#[derive(Debug, clap::Args)]
struct Link {
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    connect: Vec<String>,
    /// Zenoh mode: client (of a router) or peer.
    #[arg(long, default_value = "client")]
    mode: String,
    /// A full zenoh JSON5 config file; --connect and --mode apply on top.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
}

impl Link {
    async fn open(&self) -> anyhow::Result<zenoh::Session> {
        let link = fleetdiag::link::Link {
            config_file: self.zenoh_config.clone(),
            ..fleetdiag::link::Link::connecting(&self.mode, &self.connect)
        };
        Ok(link.open().await?)
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Publishes a simulated fleet (soak tests, demos).
    Run(RunArgs),
    /// Scores the service's events and estimates against the ground truth,
    /// live or from a recording; exits non-zero when a gate is missed.
    Score(ScoreArgs),
    /// Measures how many samples per second the simulation generates
    /// (plant, noise and encoding; no transport).
    GenBench(GenBenchArgs),
    /// Reproduces Section 5 of the paper: each fault at 100 Hz, 1 kHz and
    /// 10 kHz; prints the table of errors and delays and writes Figures 2–7.
    Paper(PaperArgs),
    /// Writes the paper's scenario as a replay CSV (t,u,omega,current,eta).
    PaperCsv(PaperCsvArgs),
    /// The whole product in one process on loopback: simulated fleet with the
    /// paper's faults, the service, and a scored summary.
    Demo(DemoArgs),
}

/// Publishes a simulated fleet (soak tests, demos).
#[derive(Debug, clap::Args)]
struct RunArgs {
    /// `paper` (the paper's faults on three thrusters) or a scenario TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Vehicles (overrides the scenario).
    #[arg(long)]
    vehicles: Option<usize>,
    /// Thrusters per vehicle (overrides the scenario).
    #[arg(long)]
    thrusters: Option<usize>,
    /// Sample rate, Hz (overrides the scenario).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Samples per batch (overrides the scenario).
    #[arg(long)]
    batch: Option<usize>,
    /// Simulated duration, e.g. 90s, 10m, 1h (overrides the scenario).
    #[arg(long)]
    duration: Option<String>,
    /// Seed (overrides the scenario).
    #[arg(long)]
    seed: Option<u64>,
    /// Time of the first sample: `now`, or ns since the epoch (default: the scenario's).
    #[arg(long)]
    epoch: Option<String>,
    /// Publish as fast as the transport takes it instead of in real time.
    #[arg(long)]
    max_rate: bool,
    /// Simulated seconds per wall second (default 1: real time).
    #[arg(long, default_value_t = 1.0)]
    speedup: f64,
    #[command(flatten)]
    link: Link,
}

/// Scores the service's events and estimates against the ground truth,
/// live or from a recording; exits non-zero when a gate is missed.
#[derive(Debug, clap::Args)]
struct ScoreArgs {
    /// Listen this long (live), e.g. 30s, 10m.
    #[arg(long, default_value = "30s")]
    duration: String,
    /// Score a recording saved with --save instead of listening.
    #[arg(long)]
    input: Option<PathBuf>,
    /// Save what was observed (protobuf `Recording`).
    #[arg(long)]
    save: Option<PathBuf>,
    /// Write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Gate: minimum fraction of faults detected.
    #[arg(long)]
    min_detection: Option<f64>,
    /// Gate: minimum fraction of faults isolated as their kind.
    #[arg(long)]
    min_isolation: Option<f64>,
    /// Gate: maximum number of false alarms.
    #[arg(long)]
    max_false_alarms: Option<usize>,
    /// Gate: maximum identification error after settling, % of amplitude.
    #[arg(long)]
    max_error_pct: Option<f64>,
    /// Gate: maximum detection delay, s.
    #[arg(long)]
    max_delay_s: Option<f64>,
    #[command(flatten)]
    link: Link,
}

/// Measures how many samples per second the simulation generates
/// (plant, noise and encoding; no transport).
#[derive(Debug, clap::Args)]
struct GenBenchArgs {
    /// Thrusters.
    #[arg(long, default_value_t = 1000)]
    thrusters: usize,
    /// Simulated seconds.
    #[arg(long, default_value_t = 2.0)]
    duration_s: f64,
    /// Sample rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

/// Reproduces Section 5 of the paper: each fault at 100 Hz, 1 kHz and
/// 10 kHz; prints the table of errors and delays and writes Figures 2–7.
#[derive(Debug, clap::Args)]
struct PaperArgs {
    /// Directory for the SVG figures and table.md.
    #[arg(long, default_value = "figures")]
    out: PathBuf,
    /// Rate whose runs are drawn, Hz.
    #[arg(long, default_value_t = 1000.0)]
    figure_rate_hz: f64,
}

/// Writes the paper's scenario as a replay CSV (t,u,omega,current,eta).
#[derive(Debug, clap::Args)]
struct PaperCsvArgs {
    /// Which fault to inject.
    #[arg(long, value_enum, default_value_t = Fault::Torque)]
    fault: Fault,
    /// Sample rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Output file; standard output when absent.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Parses `90`, `90s`, `10m`, `1h`, `1.5h` into seconds.
fn parse_duration(s: &str) -> anyhow::Result<f64> {
    let s = s.trim();
    let (num, unit) = match s.find(|c: char| c.is_ascii_alphabetic()) {
        Some(i) => (&s[..i], &s[i..]),
        None => (s, "s"),
    };
    let value: f64 = num
        .trim()
        .parse()
        .with_context(|| format!("duration {s:?}"))?;
    let scale = match unit {
        "ms" => 1e-3,
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        other => anyhow::bail!("duration {s:?}: unknown unit {other:?} (ms, s, m, h)"),
    };
    anyhow::ensure!(
        value > 0.0 && value.is_finite(),
        "duration {s:?} must be > 0"
    );
    Ok(value * scale)
}

fn load_scenario(name: &str) -> anyhow::Result<Scenario> {
    if name == "paper" {
        return Ok(Scenario::paper(4, 6));
    }
    let text = std::fs::read_to_string(name).with_context(|| format!("reading scenario {name}"))?;
    Scenario::parse(&text).with_context(|| format!("scenario {name}"))
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

impl RunArgs {
    fn run(self) -> anyhow::Result<()> {
        init_logging();
        let s = self.scenario()?;
        let fleet = s.thrusters()?;
        let pacing = if self.max_rate {
            Pacing::MaxRate
        } else {
            Pacing::Speedup(self.speedup)
        };
        runtime()?.block_on(publish(&self.link, &s, &fleet, pacing))
    }

    /// The scenario named, with this command's overrides, validated.
    fn scenario(&self) -> anyhow::Result<Scenario> {
        let mut s = load_scenario(&self.scenario)?;
        if let Some(v) = self.vehicles {
            s.fleet.vehicles = v;
        }
        if let Some(t) = self.thrusters {
            s.fleet.thrusters = t;
        }
        if let Some(r) = self.rate_hz {
            s.rate_hz = r;
        }
        if let Some(b) = self.batch {
            s.batch = b;
        }
        if let Some(d) = &self.duration {
            s.duration_s = parse_duration(d)?;
        }
        if let Some(seed) = self.seed {
            s.seed = seed;
        }
        match self.epoch.as_deref() {
            None => {}
            Some("now") => {
                s.epoch_ns = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)?
                    .as_nanos() as i64
            }
            Some(ns) => s.epoch_ns = ns.parse().with_context(|| format!("epoch {ns:?}"))?,
        }
        s.validate()?;
        Ok(s)
    }
}

/// `run`: publishes the fleet over `link`, with a progress bar on a
/// terminal (else a log line every 10 s), and prints what was sent.
async fn publish(
    link: &Link,
    s: &Scenario,
    fleet: &[fleetdiag_sim::truth::SimThruster],
    pacing: Pacing,
) -> anyhow::Result<()> {
    let session = link.open().await?;
    tracing::info!(
        thrusters = fleet.len(),
        rate_hz = s.rate_hz,
        duration_s = s.duration_s,
        "publishing {} faults",
        fleet.iter().map(|t| t.run.faults.len()).sum::<usize>()
    );
    let total_samples = fleet.len() as f64 * (s.duration_s * s.rate_hz + 1.0);
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(total_samples as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {percent:>3}% {pos}/{len} samples  {per_sec}  eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut last_log = Instant::now();
    let progress = |r: &fleetdiag_sim::publish::PublishReport| {
        if let Some(b) = &bar {
            b.set_position(r.samples);
        } else if last_log.elapsed() >= Duration::from_secs(10) {
            tracing::info!(
                samples = r.samples,
                simulated_s = r.simulated_s,
                rate = r.rate(),
                unmatched = r.unmatched,
                "progress"
            );
            last_log = Instant::now();
        }
    };
    let report = publish_fleet_with(
        &session,
        fleet,
        s.batch,
        pacing,
        s.fleet.announce_models,
        progress,
    )
    .await?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    println!(
        "sent {} samples in {} batches over {:.1} s: {:.0} samples/s; {} batches failed, {} put with no subscriber",
        report.samples,
        report.batches,
        report.elapsed_s,
        report.rate(),
        report.failed,
        report.unmatched
    );
    fleetdiag::link::close(&session).await?;
    Ok(())
}

impl ScoreArgs {
    fn run(self) -> anyhow::Result<()> {
        let ScoreArgs {
            duration,
            input,
            save,
            json,
            min_detection,
            min_isolation,
            max_false_alarms,
            max_error_pct,
            max_delay_s,
            link,
        } = self;
        let gate = Gate {
            min_detection,
            min_isolation,
            max_false_alarms,
            max_error_pct,
            max_delay_s,
        };
        let recording = match input {
            Some(path) => codec::decode_recording(
                &std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?,
            )
            .with_context(|| format!("decoding {}", path.display()))?,
            None => {
                init_logging();
                let listen = Duration::from_secs_f64(parse_duration(&duration)?);
                runtime()?.block_on(async {
                    let session = link.open().await?;
                    let recorder = fleetdiag_sim::record::Recorder::start(&session, |_| {})
                        .await
                        .map_err(anyhow::Error::from_boxed)
                        .context("subscribing to the scorer's keys")?;
                    tokio::time::sleep(listen).await;
                    let out = recorder.snapshot();
                    fleetdiag::link::close(&session).await?;
                    anyhow::Ok(out)
                })?
            }
        };
        if let Some(path) = save {
            std::fs::write(&path, codec::encode(&recording))
                .with_context(|| format!("writing {}", path.display()))?;
        }
        let report = score::score(
            &recording.truths,
            &recording.events,
            &recording.estimates,
            ScoringRules::default(),
        );
        print!("{}", fleetdiag_sim::score_table::table(&report));
        if let Some(path) = json {
            std::fs::write(&path, serde_json::to_string_pretty(&report)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        let violations = gate.violations(&report);
        for v in &violations {
            eprintln!("gate missed: {v}");
        }
        anyhow::ensure!(violations.is_empty(), "{} gate(s) missed", violations.len());
        Ok(())
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => args.run(),
        Command::Score(args) => args.run(),
        Command::GenBench(args) => args.run(),
        Command::Paper(args) => args.run(),
        Command::PaperCsv(args) => args.run(),
        Command::Demo(args) => args.run(),
    }
}

impl GenBenchArgs {
    fn run(self) -> anyhow::Result<()> {
        let GenBenchArgs {
            thrusters,
            duration_s,
            rate_hz,
            threads,
        } = self;
        let mut s = Scenario::paper(1, thrusters.max(1));
        s.fleet.thrusters = thrusters.max(1);
        s.duration_s = duration_s;
        s.rate_hz = rate_hz;
        s.noise.current_a = 0.01;
        let fleet = s.thrusters()?;
        let mut generator = Generator::new(&fleet, s.batch, threads);
        let start = Instant::now();
        let (samples, bytes) = generator.drain()?;
        let secs = start.elapsed().as_secs_f64();
        println!(
            "generated {samples} samples ({thrusters} thrusters × {duration_s} s at {rate_hz} Hz, RK4 ≤ 20 µs, encoded) in {secs:.2} s: {:.0} samples/s, {:.1} MB/s of payload, {:?}",
            samples as f64 / secs,
            bytes as f64 / secs / 1e6,
            generator
        );
        Ok(())
    }
}

impl PaperArgs {
    fn run(self) -> anyhow::Result<()> {
        let PaperArgs {
            out,
            figure_rate_hz,
        } = self;
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        let mut scores = Vec::new();
        for (score, trace) in reproduce_section_5(figure_rate_hz)? {
            if score.rate_hz == figure_rate_hz {
                for path in write_figures(&out, score.kind, score.rate_hz, &trace)
                    .map_err(anyhow::Error::msg)?
                {
                    eprintln!("wrote {path}");
                }
            }
            scores.push(score);
        }
        let text = table(&scores);
        std::fs::write(out.join("table.md"), &text)?;
        println!(
            "Paper scenario (Section 5), noise-free; errors after {} s of settling, % of amplitude:\n",
            fleetdiag_sim::paper::SETTLING_S
        );
        print!("{text}");
        let all_ok = scores
            .iter()
            .all(|s| s.correctly_isolated() && s.early_events == 0);
        anyhow::ensure!(all_ok, "a fault was missed, misisolated or declared early");
        Ok(())
    }
}

impl PaperCsvArgs {
    fn run(self) -> anyhow::Result<()> {
        let PaperCsvArgs {
            fault,
            rate_hz,
            out,
        } = self;
        let faults = fault.kind().map(paper_fault).into_iter().collect();
        let run = ThrusterRun::paper(faults, rate_hz);
        let mut writer: Box<dyn Write> = match &out {
            Some(p) => Box::new(std::io::BufWriter::new(std::fs::File::create(p)?)),
            None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
        };
        writeln!(writer, "t,u,omega,current,eta")?;
        let mut result = Ok(());
        run.simulate(|r| {
            if result.is_ok() {
                let s = &r.sample;
                result = writeln!(
                    writer,
                    "{},{},{},{},{}",
                    r.t_s, s.input_v, s.omega_rad_s, s.current_a, s.eta_m_s
                );
            }
        });
        result?;
        writer.flush()?;
        Ok(())
    }
}

/// Runs the demo.
#[derive(Debug, clap::Args)]
struct DemoArgs {
    /// Vehicles.
    #[arg(long, default_value_t = 3)]
    vehicles: usize,
    /// Thrusters per vehicle.
    #[arg(long, default_value_t = 4)]
    thrusters: usize,
    /// Simulated time per wall time.
    #[arg(long, default_value_t = 8.0)]
    speedup: f64,
}

impl DemoArgs {
    fn run(self) -> anyhow::Result<()> {
        let filter = tracing_subscriber::EnvFilter::try_from_default_env()
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error"));
        let _ = tracing_subscriber::fmt()
            .with_env_filter(filter)
            .with_writer(std::io::stderr)
            .try_init();
        runtime()?.block_on(async {
            let opts = demo::DemoOptions {
                vehicles: self.vehicles,
                thrusters: self.thrusters,
                speedup: self.speedup,
                ..Default::default()
            };
            let report = demo::run(opts).await?;
            print!("{}", demo::summary(&report));
            Ok(())
        })
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
