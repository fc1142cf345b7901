//! `fleetdiag replay`: the real binary on real files.

use std::path::Path;
use std::process::Command;

use fleetdiag_fdi::FaultKind;
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};

fn write_paper_csv(path: &Path, kind: FaultKind) -> usize {
    let run = ThrusterRun::paper(vec![paper_fault(kind)], 1000.0);
    let mut text = String::from("t,u,omega,current,eta\n");
    let mut rows = 0;
    run.simulate(|r| {
        let s = &r.sample;
        text.push_str(&format!(
            "{},{},{},{},{}\n",
            r.t_s, s.input_v, s.omega_rad_s, s.current_a, s.eta_m_s
        ));
        rows += 1;
    });
    std::fs::write(path, text).expect("write input");
    rows
}

fn fleetdiag(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleetdiag"))
        .args(args)
        .output()
        .expect("runs")
}

#[test]
fn replay_isolates_the_torque_fault_and_writes_one_row_per_sample() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("samples.csv");
    let output = dir.path().join("out.csv");
    let rows = write_paper_csv(&input, FaultKind::Torque);
    // A model file with only the [thruster] section, written by print-model.
    let model = dir.path().join("model.toml");
    let printed = fleetdiag(&["print-model"]);
    assert!(printed.status.success());
    // The recorded plant is the datasheet: no commissioning.
    let text = format!(
        "{}\n[commissioning]\ncommission = \"off\"\n",
        String::from_utf8_lossy(&printed.stdout)
    );
    std::fs::write(&model, text).expect("write model");
    let out = fleetdiag(&[
        "replay",
        "--model",
        model.to_str().expect("utf-8"),
        "--input",
        input.to_str().expect("utf-8"),
        "--output",
        output.to_str().expect("utf-8"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut reader = csv::Reader::from_path(&output).expect("output readable");
    let header: Vec<String> = reader
        .headers()
        .expect("header")
        .iter()
        .map(String::from)
        .collect();
    assert_eq!(
        header,
        [
            "t",
            "r1",
            "r2",
            "state",
            "fault",
            "torque_nm",
            "resistance_ohm",
            "speed_bias_rad_s",
            "rejected"
        ]
    );
    let records: Vec<csv::StringRecord> = reader.records().map(|r| r.expect("row")).collect();
    assert_eq!(records.len(), rows);
    let isolated: Vec<&csv::StringRecord> =
        records.iter().filter(|r| &r[3] == "isolated").collect();
    assert!(!isolated.is_empty(), "never isolated");
    assert!(isolated.iter().all(|r| &r[4] == "torque"));
    let first_t: f64 = isolated[0][0].parse().expect("t");
    assert!(first_t > 3.0 && first_t < 3.5, "isolated at {first_t}");
    // At the peak (t = 5 s) the torque estimate is 0.2 N·m within 1%.
    let peak = records.iter().find(|r| &r[0] == "5").expect("row at t = 5");
    let torque: f64 = peak[5].parse().expect("torque");
    assert!((torque - 0.2).abs() < 0.002, "torque {torque}");
    for r in &records {
        assert!(["healthy", "detected", "isolated", "cleared", "unisolable"].contains(&&r[3]));
        assert!(["none", "torque", "resistance", "speed_sensor"].contains(&&r[4]));
    }
}

#[test]
fn replay_counts_rejected_rows_and_keeps_going() {
    let dir = tempfile::tempdir().expect("tempdir");
    let input = dir.path().join("in.csv");
    let output = dir.path().join("out.csv");
    std::fs::write(
        &input,
        "t,u,omega,current,eta\n0.000,5,97,193,0\n0.001,5,NaN,193,0\n0.001,5,97,193,0\n0.0005,5,97,193,0\n0.002,5,97,193,0\n",
    )
    .expect("write");
    let out = fleetdiag(&[
        "replay",
        "--input",
        input.to_str().expect("p"),
        "--output",
        output.to_str().expect("p"),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("rejected (non_finite): 1"), "{stderr}");
    assert!(
        stderr.contains("rejected (time_went_backwards): 1"),
        "{stderr}"
    );
    let text = std::fs::read_to_string(&output).expect("output");
    let rejected: Vec<&str> = text
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap_or(""))
        .collect();
    assert_eq!(rejected, ["", "non_finite", "", "time_went_backwards", ""]);
}

/// `fleetdiag replay` of an input file `name` in `dir` holding `csv`, into
/// `output`: the input's path and the process's output.
fn replay_file(
    dir: &Path,
    name: &str,
    csv: &str,
    output: &str,
) -> (std::path::PathBuf, std::process::Output) {
    let input = dir.join(name);
    std::fs::write(&input, csv).expect("write");
    let out = fleetdiag(&[
        "replay",
        "--input",
        input.to_str().expect("p"),
        "--output",
        output,
    ]);
    (input, out)
}

#[test]
fn replay_errors_name_the_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    let output = dir.path().join("out.csv");
    let out_path = output.to_str().expect("p");
    let (_, out) = replay_file(
        dir.path(),
        "h.csv",
        "time,u,omega,current,eta\n0,5,97,193,0\n",
        out_path,
    );
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("bad header"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (bad_row, out) = replay_file(
        dir.path(),
        "r.csv",
        "t,u,omega,current,eta\n0,5,97,193,0\n0.001,5,fast,193,0\n",
        out_path,
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3") && err.contains("omega"), "{err}");

    // A row cut short (a logger stopped mid-line) is named by its line.
    let (_, out) = replay_file(
        dir.path(),
        "s.csv",
        "t,u,omega,current,eta\n0,5,97,193,0\n0.001,5,97,193,0\n0.002,5,9\n",
        out_path,
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 4: expected 5 fields, found 3"), "{err}");

    let out = fleetdiag(&[
        "replay",
        "--input",
        "/nonexistent/x.csv",
        "--output",
        out_path,
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open input /nonexistent/x.csv"));

    let bad_model = dir.path().join("m.toml");
    std::fs::write(&bad_model, "[thruster]\nkv = 1\n").expect("write");
    let out = fleetdiag(&[
        "replay",
        "--model",
        bad_model.to_str().expect("p"),
        "--input",
        bad_row.to_str().expect("p"),
        "--output",
        out_path,
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid model file"));
}
