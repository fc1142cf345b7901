//! The scorer's report as a text table.

use crate::score::ScoreReport;

/// The report as a table.
pub fn table(r: &ScoreReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<16} {:<13} {:>8} {:>8} {:>10}  {:<13} {:>11} {:>11}",
        "thruster", "fault", "start s", "end s", "delay s", "isolated as", "max err %", "RMS err %"
    );
    for f in &r.faults {
        let opt = |x: Option<f64>, p: usize| x.map_or("-".to_string(), |v| format!("{v:.p$}"));
        let _ = writeln!(
            s,
            "{:<16} {:<13} {:>8.2} {:>8} {:>10}  {:<13} {:>11} {:>11}{}",
            f.thruster,
            f.kind.as_str(),
            f.start_s,
            opt(f.end_s, 2),
            f.detection_delay_s
                .map_or("MISSED".to_string(), |d| format!("{d:.3}")),
            f.isolated_as.map_or("-", |k| k.as_str()),
            opt(f.max_error_pct, 2),
            opt(f.rms_error_pct, 2),
            if f.isolated_correctly { "" } else { "  ✗" }
        );
    }
    let _ = writeln!(
        s,
        "{} thrusters, {} faults: detected {:.0}%, isolated correctly {:.0}%, {} false alarms, worst identification error {}",
        r.thrusters,
        r.faults.len(),
        100.0 * r.detection_rate,
        100.0 * r.isolation_rate,
        r.false_alarms.len(),
        r.worst_error_pct.map_or("-".into(), |e| format!("{e:.2}%"))
    );
    for fa in &r.false_alarms {
        let _ = writeln!(
            s,
            "  false alarm: {} at {:.3} s → {}",
            fa.thruster, fa.t_s, fa.to_state
        );
    }
    s
}
