//! Replays a recorded CSV through one bank of the paper's thruster and
//! prints every state change with the identified size:
//!
//! `cargo run --release -p fleetdiag-fdi --example replay_csv -- recording.csv`
//!
//! The CSV has a header and the columns `t,u,omega,current,eta` (s, V,
//! rad/s, A, m/s), as `fleetdiag-sim paper-csv` writes them. Rejected
//! samples (NaN, time going backwards) are counted, not fatal.

use std::io::BufRead;

use fleetdiag_fdi::{Bank, BankConfig, CommissionMode, Sample, ThrusterParams, seconds_to_ns};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .ok_or("usage: replay_csv <recording.csv>")?;
    let mut config = BankConfig::default();
    // A recording of the datasheet's thruster: diagnose from the first sample.
    config.commissioning.commission = CommissionMode::Off;
    let mut bank = Bank::new(ThrusterParams::PAPER, config)?;
    let (mut samples, mut rejected) = (0u64, 0u64);
    for (n, line) in std::io::BufReader::new(std::fs::File::open(&path)?)
        .lines()
        .enumerate()
        .skip(1)
    {
        let line = line?;
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{path}:{}: {e}", n + 1))?;
        let [t, u, omega, current, eta] = v[..] else {
            return Err(format!("{path}:{}: expected 5 columns", n + 1).into());
        };
        let sample = Sample {
            t_ns: seconds_to_ns(t),
            input_v: u,
            omega_rad_s: omega,
            current_a: current,
            eta_m_s: eta,
        };
        samples += 1;
        match bank.step(&sample) {
            Ok(out) => {
                if let Some(tr) = &out.transition {
                    let size = out
                        .isolated_estimate()
                        .map(|(_, value, unit)| format!(" {value:.4} {unit}"))
                        .unwrap_or_default();
                    println!("t = {t:.3} s: {:?} -> {:?}{size}", tr.from, tr.to);
                }
            }
            Err(_) => rejected += 1,
        }
    }
    println!("{samples} samples, {rejected} rejected");
    Ok(())
}
