//! `fleetdiag-sim`: the simulated thruster. All logic lives in the library.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use fleetdiag_fdi::FaultKind;
use fleetdiag_sim::figures::{table, write_figures};
use fleetdiag_sim::paper::reproduce;
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};

#[derive(Debug, Parser)]
#[command(
    name = "fleetdiag-sim",
    version,
    about = "Simulated thrusters with injected faults"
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

#[derive(Debug, Subcommand)]
enum Command {
    /// Reproduces Section 5 of the paper: each fault at 100 Hz, 1 kHz and
    /// 10 kHz; prints the table of errors and delays and writes Figures 2–7.
    Paper {
        /// Directory for the SVG figures and table.md.
        #[arg(long, default_value = "figures")]
        out: PathBuf,
        /// Rate whose runs are drawn, Hz.
        #[arg(long, default_value_t = 1000.0)]
        figure_rate_hz: f64,
    },
    /// Writes the paper's scenario as a replay CSV (t,u,omega,current,eta).
    PaperCsv {
        /// Which fault to inject.
        #[arg(long, value_enum, default_value_t = Fault::Torque)]
        fault: Fault,
        /// Sample rate, Hz.
        #[arg(long, default_value_t = 1000.0)]
        rate_hz: f64,
        /// Output file; standard output when absent.
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Paper {
            out,
            figure_rate_hz,
        } => {
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut scores = Vec::new();
            let mut rates = vec![100.0, 1000.0, 10_000.0];
            if !rates.contains(&figure_rate_hz) {
                rates.push(figure_rate_hz);
            }
            for rate in rates {
                for kind in FaultKind::ALL {
                    let (score, trace) = reproduce(kind, rate)?;
                    if rate == figure_rate_hz {
                        for path in
                            write_figures(&out, kind, rate, &trace).map_err(anyhow::Error::msg)?
                        {
                            eprintln!("wrote {path}");
                        }
                    }
                    scores.push(score);
                }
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
        Command::PaperCsv {
            fault,
            rate_hz,
            out,
        } => {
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
