//! Offline replay: a recorded CSV of one thruster's samples through the same
//! [`Bank`] the service runs, one output row per input row.
//!
//! Input header, exactly: `t,u,omega,current,eta` (s, V, rad/s, A, m/s).
//! Output columns: `t,r1,r2,state,fault,torque_nm,resistance_ohm,
//! speed_bias_rad_s,rejected` — `state` one of healthy/detected/isolated/
//! cleared/unisolable, `fault` one of none/torque/resistance/speed_sensor,
//! the three estimates always from their sliding mode observers, and
//! `rejected` the reason a sample was refused (empty when accepted; a
//! refused row repeats the bank's last outputs).

use std::collections::BTreeMap;
use std::io::{Read, Write};

use fleetdiag_fdi::{Bank, DiagnosisState, Output, RejectReason, Sample};

/// The required input header.
pub const INPUT_HEADER: [&str; 5] = ["t", "u", "omega", "current", "eta"];

/// The output header.
pub const OUTPUT_HEADER: [&str; 9] = [
    "t",
    "r1",
    "r2",
    "state",
    "fault",
    "torque_nm",
    "resistance_ohm",
    "speed_bias_rad_s",
    "rejected",
];

/// Why a replay stopped.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The header is not `t,u,omega,current,eta`.
    #[error("bad header {found:?}: expected exactly t,u,omega,current,eta")]
    Header {
        /// What was found.
        found: String,
    },
    /// A row could not be parsed.
    #[error("line {line}: {message}")]
    Row {
        /// 1-based line number in the input.
        line: u64,
        /// What is wrong.
        message: String,
    },
    /// Reading or writing failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The CSV layer failed.
    #[error("{0}")]
    Csv(#[from] csv::Error),
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplaySummary {
    /// Rows read.
    pub samples: u64,
    /// Rows refused by the bank, by reason.
    pub rejected: BTreeMap<&'static str, u64>,
    /// State changes as (t in s, state name, fault name).
    pub transitions: Vec<(f64, &'static str, &'static str)>,
}

fn fault_name(state: DiagnosisState) -> &'static str {
    state.fault().map_or("none", |k| k.as_str())
}

/// Replays `input` through `bank`, writing one row per input row to `output`.
pub fn replay(
    bank: &mut Bank,
    input: impl Read,
    output: impl Write,
) -> Result<ReplaySummary, ReplayError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        // Rows of another length reach the check below, which names the line.
        .flexible(true)
        .from_reader(input);
    let header = reader.headers()?.clone();
    if header.iter().ne(INPUT_HEADER.iter().copied()) {
        return Err(ReplayError::Header {
            found: header.iter().collect::<Vec<_>>().join(","),
        });
    }
    let mut writer = csv::Writer::from_writer(output);
    writer.write_record(OUTPUT_HEADER)?;
    let mut summary = ReplaySummary::default();
    let mut last: Option<Output> = None;
    let mut record = csv::StringRecord::new();
    while reader.read_record(&mut record)? {
        let (t, sample) = parse_row(&record)?;
        summary.samples += 1;
        let (out, rejected): (Option<Output>, Option<RejectReason>) = match bank.step(&sample) {
            Ok(out) => {
                if let Some(tr) = out.transition {
                    summary
                        .transitions
                        .push((t, tr.to.as_str(), fault_name(tr.to)));
                }
                last = Some(out);
                (Some(out), None)
            }
            Err(e) => {
                *summary.rejected.entry(e.reason().as_str()).or_default() += 1;
                (last, Some(e.reason()))
            }
        };
        let state = out.map_or(DiagnosisState::Healthy, |o| o.state);
        let residuals = out.map_or([0.0; 2], |o| o.residuals);
        let est = out.map(|o| o.estimates).unwrap_or_default();
        writer.write_record([
            t.to_string(),
            residuals[0].to_string(),
            residuals[1].to_string(),
            state.as_str().to_string(),
            fault_name(state).to_string(),
            est.torque_nm.to_string(),
            est.resistance_ohm.to_string(),
            est.speed_bias_rad_s.to_string(),
            rejected.map_or(String::new(), |r| r.as_str().to_string()),
        ])?;
    }
    writer.flush()?;
    Ok(summary)
}

/// One input row: its time, s, and its sample; an error names its line and
/// field.
fn parse_row(record: &csv::StringRecord) -> Result<(f64, Sample), ReplayError> {
    let line = record.position().map_or(0, |p| p.line());
    if record.len() != INPUT_HEADER.len() {
        return Err(ReplayError::Row {
            line,
            message: format!("expected 5 fields, found {}", record.len()),
        });
    }
    let mut values = [0.0f64; 5];
    for (i, (field, name)) in record.iter().zip(INPUT_HEADER).enumerate() {
        values[i] = field.parse::<f64>().map_err(|e| ReplayError::Row {
            line,
            message: format!("{name} = {field:?} is not a number ({e})"),
        })?;
    }
    let [t, u, omega, current, eta] = values;
    if !t.is_finite() {
        return Err(ReplayError::Row {
            line,
            message: format!("t = {t} is not a finite time"),
        });
    }
    let sample = Sample {
        t_ns: fleetdiag_fdi::seconds_to_ns(t),
        input_v: u,
        omega_rad_s: omega,
        current_a: current,
        eta_m_s: eta,
    };
    Ok((t, sample))
}
