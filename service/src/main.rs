//! `fleetdiag`: command-line entry point. All logic lives in the library.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleetdiag::config::{DOCUMENTED_DEFAULT, ServiceConfig};
use fleetdiag::fdi::Bank;
use fleetdiag::model_file::ModelFile;

#[derive(Debug, Parser)]
#[command(
    name = "fleetdiag",
    version,
    about = "Fleet thruster fault diagnosis over Zenoh (Zuev, Zhirabok, Filaretov 2020)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Flags that override the config file.
#[derive(Debug, clap::Args)]
struct Overrides {
    /// Zenoh mode: peer, client or router.
    #[arg(long)]
    mode: Option<String>,
    /// Zenoh endpoint to connect to (repeatable).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long)]
    listen: Vec<String>,
    /// Worker count (0: one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Prometheus metrics address, e.g. 127.0.0.1:9464.
    #[arg(long)]
    metrics_addr: Option<String>,
    /// Instance id.
    #[arg(long)]
    instance_id: Option<String>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Runs the service.
    Run {
        /// Config file (TOML); `print-config` shows every key. Absent: defaults.
        #[arg(long)]
        config: Option<PathBuf>,
        #[command(flatten)]
        overrides: Overrides,
    },
    /// Prints the documented default config.
    PrintConfig,
    /// Prints the default model file (paper thruster, default tuning).
    PrintModel,
    /// Prints the faults active now, then every fault event as it arrives.
    Watch {
        /// Key expression of the events.
        #[arg(long, default_value = fleetdiag::proto::keys::ALL_EVENTS)]
        key: String,
        /// Zenoh endpoint to connect to (repeatable).
        #[arg(long, default_value = "tcp/127.0.0.1:7447")]
        connect: Vec<String>,
        /// Zenoh mode of the consumer.
        #[arg(long, default_value = "client")]
        mode: String,
        /// A full zenoh JSON5 config (credentials, certificates), e.g.
        /// deploy/zenoh/consumer-client.json5; --connect and --mode apply on top.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
    },
    /// Replays a recorded CSV (t,u,omega,current,eta) through the observer bank.
    Replay {
        /// Thruster model file ([thruster] section, optional tuning). Default: the paper's thruster.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Input CSV with header t,u,omega,current,eta (s, V, rad/s, A, m/s).
        #[arg(long)]
        input: PathBuf,
        /// Output CSV, one row per input row.
        #[arg(long)]
        output: PathBuf,
    },
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

fn load_config(
    path: Option<&Path>,
    o: Overrides,
) -> anyhow::Result<fleetdiag::config::LoadedConfig> {
    let (mut config, base) = match path {
        Some(p) => (
            ServiceConfig::load(p)?,
            p.parent().map(Path::to_path_buf).unwrap_or_default(),
        ),
        None => (ServiceConfig::default(), PathBuf::from(".")),
    };
    if let Some(m) = o.mode {
        config.zenoh.mode = m;
    }
    if !o.connect.is_empty() {
        config.zenoh.connect = o.connect;
    }
    if !o.listen.is_empty() {
        config.zenoh.listen = o.listen;
    }
    if let Some(w) = o.workers {
        config.service.workers = w;
    }
    if let Some(a) = o.metrics_addr {
        config.service.metrics_addr = a;
    }
    if let Some(i) = o.instance_id {
        config.service.instance_id = i;
    }
    Ok(config.resolve(&base)?)
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?)
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { config, overrides } => run_service(config.as_deref(), overrides),
        Command::PrintConfig => {
            print!("{DOCUMENTED_DEFAULT}");
            Ok(())
        }
        Command::PrintModel => {
            print!("{}", toml::to_string(&ModelFile::default())?);
            Ok(())
        }
        Command::Watch {
            key,
            connect,
            mode,
            zenoh_config,
        } => watch(&key, &connect, &mode, zenoh_config),
        Command::Replay {
            model,
            input,
            output,
        } => replay(model.as_deref(), &input, &output),
    }
}

/// `run`: the service until SIGINT or SIGTERM, its metrics listener if
/// configured.
fn run_service(config: Option<&Path>, overrides: Overrides) -> anyhow::Result<()> {
    init_logging();
    let loaded = load_config(config, overrides)?;
    // Before the runtime: its threads, and zenoh's, inherit it.
    let priority = loaded.config.service.realtime_priority;
    fleetdiag::scheduling::apply(priority)?;
    if priority > 0 {
        tracing::info!(priority, "every thread under SCHED_FIFO");
    }
    runtime()?.block_on(async {
        let addr = loaded.config.service.metrics_addr.clone();
        if !addr.is_empty() {
            let socket: std::net::SocketAddr = addr
                .parse()
                .with_context(|| format!("metrics_addr {addr}"))?;
            metrics_exporter_prometheus::PrometheusBuilder::new()
                .with_http_listener(socket)
                .install()
                .with_context(|| format!("starting the metrics listener on {addr}"))?;
            tracing::info!(%addr, "Prometheus metrics listening");
        }
        let report = fleetdiag::service::run(loaded, shutdown_signal(), None).await?;
        tracing::info!(
            instance = report.instance_id,
            drained = report.drained,
            "stopped"
        );
        Ok(())
    })
}

/// `watch`: the faults active now, then every event, on stdout.
fn watch(
    key: &str,
    connect: &[String],
    mode: &str,
    zenoh_config: Option<PathBuf>,
) -> anyhow::Result<()> {
    init_logging();
    runtime()?.block_on(async {
        let link = fleetdiag::link::Link {
            config_file: zenoh_config,
            ..fleetdiag::link::Link::connecting(mode, connect)
        };
        let session = link.open().await?;
        let mut out = std::io::stdout();
        fleetdiag::watch::watch(&session, key, shutdown_signal(), &mut out).await?;
        fleetdiag::link::close(&session).await?;
        Ok(())
    })
}

/// `replay`: a recorded CSV through one bank, its outputs to a CSV and a
/// summary to stderr.
fn replay(model: Option<&Path>, input: &Path, output: &Path) -> anyhow::Result<()> {
    let model = match model {
        Some(path) => ModelFile::load(path)?,
        None => ModelFile::default(),
    };
    let mut bank =
        Bank::new(model.thruster, model.bank_config()).context("building the observer bank")?;
    let reader =
        File::open(input).with_context(|| format!("cannot open input {}", input.display()))?;
    let writer = File::create(output)
        .with_context(|| format!("cannot create output {}", output.display()))?;
    let summary =
        fleetdiag::replay::replay(&mut bank, BufReader::new(reader), BufWriter::new(writer))
            .with_context(|| format!("replaying {}", input.display()))?;
    eprintln!(
        "{} samples replayed into {}",
        summary.samples,
        output.display()
    );
    for (reason, n) in &summary.rejected {
        eprintln!("  rejected ({reason}): {n}");
    }
    for (t, state, fault) in &summary.transitions {
        eprintln!("  t = {t:.4} s: {state} {fault}");
    }
    Ok(())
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
