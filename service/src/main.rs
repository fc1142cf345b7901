//! `fleetdiag`: command-line entry point. All logic lives in the library.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use fleetdiag::fdi::Bank;
use fleetdiag::model_file::ModelFile;

#[derive(Debug, Parser)]
#[command(
    name = "fleetdiag",
    version,
    about = "Thruster fault diagnosis (Zuev, Zhirabok, Filaretov 2020)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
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
    /// Prints the default model file (paper thruster, default tuning) as TOML.
    PrintModel,
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay {
            model,
            input,
            output,
        } => {
            let model = match model {
                Some(path) => ModelFile::load(&path)?,
                None => ModelFile::default(),
            };
            let mut bank = Bank::new(model.thruster, model.bank_config())
                .context("building the observer bank")?;
            let reader = File::open(&input)
                .with_context(|| format!("cannot open input {}", input.display()))?;
            let writer = File::create(&output)
                .with_context(|| format!("cannot create output {}", output.display()))?;
            let summary = fleetdiag::replay::replay(
                &mut bank,
                BufReader::new(reader),
                BufWriter::new(writer),
            )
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
        Command::PrintModel => {
            print!("{}", toml::to_string(&ModelFile::default())?);
            Ok(())
        }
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
