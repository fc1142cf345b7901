//! The step's results must not move when its code is made faster: every
//! output of the paper's three scenarios and of noisy, jittered, lossy
//! streams of another thruster is compared against a recorded trace
//! (`tests/data/step_trace.json`), values within 1e-12 relative and every
//! transition exactly. It was recorded from the step before the
//! performance work, and the faster step reproduced it; it was recorded
//! again when commissioning stopped learning the blocks over which a
//! fault's change test rose (`fleetdiag_fdi::commissioning`), which moved
//! the streams whose faults begin during commissioning, and when the
//! reported thresholds became the smallest shift of a residual's two, then
//! three, tests (only those values moved), and when a commissioning that a
//! fault cut short began to resume once the fault cleared (the nine
//! streams whose faults begin during commissioning, from their clear on),
//! and when the size trackers' trend model stopped mixing in the level
//! model's slope as a certain 0 (`fleetdiag_fdi::tracking`; estimates only,
//! every transition as before), and when (18)'s current path took a
//! resistance's tracked rate as the drift of its forcing (the resistance
//! streams' values only).
//!
//! `FLEETDIAG_WRITE_STEP_TRACE=1` rewrites the trace from the code as it is:
//! only for a change that is meant to move the results (say why in the
//! commit), or when the simulator's streams change.

use fleetdiag_fdi::{Bank, BankConfig, FaultKind, Output, Sample};
use fleetdiag_sim::scenario::{FaultSpec, ThrusterRun, paper_fault};
use serde_json::{Value, json};

/// Every how many outputs a full output is kept (transitions: all of them).
const CHECKPOINT_EVERY: usize = 64;

fn trace_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/step_trace.json")
}

/// The streams: the paper's three faults noise-free at 1 kHz, and a smaller
/// thruster with sensor noise, quantisation, jitter, drops, a moving input
/// and vehicle speed, at 1 kHz, 250 Hz and 100 Hz, each fault kind.
fn streams() -> Vec<(String, ThrusterRun)> {
    let mut out = Vec::new();
    for kind in FaultKind::ALL {
        out.push((
            format!("paper {kind:?}"),
            ThrusterRun::paper(vec![paper_fault(kind)], 1000.0),
        ));
    }
    let faults = [
        (FaultKind::Torque, 0.03),
        (FaultKind::Resistance, 0.15),
        (FaultKind::SpeedSensor, 0.5),
    ];
    for (seed, (kind, magnitude)) in faults.into_iter().enumerate() {
        for rate_hz in [1000.0, 250.0, 100.0] {
            let seed = seed as u64 + 11;
            let fault = FaultSpec::step(kind, magnitude, 6.0, Some(10.0));
            let run = ThrusterRun::small_moving(vec![fault], rate_hz, seed);
            out.push((format!("small {kind:?} {rate_hz} Hz seed {seed}"), run));
        }
    }
    out
}

fn output_values(out: &Output) -> Vec<f64> {
    let e = &out.estimates;
    let mut v = vec![out.t_ns as f64];
    v.extend(out.residuals);
    v.extend(out.thresholds);
    v.extend([
        e.torque_nm,
        e.resistance_ohm,
        e.speed_bias_rad_s,
        e.torque_std_nm,
        e.resistance_std_ohm,
        e.speed_bias_std_rad_s,
    ]);
    v
}

/// One stream through a bank: its checkpoints (as bit patterns, so that
/// infinities survive JSON), transitions, and counts.
fn trace(run: &ThrusterRun) -> Value {
    let samples: Vec<Sample> = run.sampler().map(|r| r.sample).collect();
    let config = BankConfig::default();
    let mut bank = Bank::new(run.params, config).expect("bank");
    let mut checkpoints = Vec::new();
    let mut transitions = Vec::new();
    let mut rejected = 0u64;
    for (i, s) in samples.iter().enumerate() {
        match bank.step(s) {
            Ok(out) => {
                if i % CHECKPOINT_EVERY == 0 || out.transition.is_some() {
                    let bits: Vec<u64> = output_values(&out).iter().map(|x| x.to_bits()).collect();
                    checkpoints.push(json!([i, format!("{:?}", out.state), bits]));
                }
                if let Some(tr) = out.transition {
                    transitions.push(json!([
                        tr.at_ns,
                        tr.onset_ns,
                        format!("{:?}", tr.from),
                        format!("{:?}", tr.to)
                    ]));
                }
            }
            Err(_) => rejected += 1,
        }
    }
    json!({
        "samples": samples.len(),
        "rejected": rejected,
        "transitions": transitions,
        "checkpoints": checkpoints,
    })
}

fn close(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

#[test]
fn the_step_reproduces_its_recorded_trace() {
    let traces: serde_json::Map<String, Value> = streams()
        .iter()
        .map(|(name, run)| (name.clone(), trace(run)))
        .collect();
    if std::env::var_os("FLEETDIAG_WRITE_STEP_TRACE").is_some() {
        let text = serde_json::to_string(&traces).expect("json");
        std::fs::write(trace_path(), text + "\n").expect("write trace");
        return;
    }
    let recorded: serde_json::Map<String, Value> =
        serde_json::from_str(&std::fs::read_to_string(trace_path()).expect("read trace"))
            .expect("trace parses");
    assert_eq!(recorded.len(), traces.len(), "the same streams");
    let mut compared = 0usize;
    for (name, now) in &traces {
        let before = &recorded[name];
        for field in ["samples", "rejected", "transitions"] {
            assert_eq!(now[field], before[field], "{name}: {field}");
        }
        let (now, before) = (
            now["checkpoints"].as_array().expect("array"),
            before["checkpoints"].as_array().expect("array"),
        );
        assert_eq!(now.len(), before.len(), "{name}: checkpoints");
        for (a, b) in now.iter().zip(before) {
            assert_eq!(a[0], b[0], "{name}: sample index");
            assert_eq!(a[1], b[1], "{name}: state at sample {}", a[0]);
            let values = |v: &Value| -> Vec<f64> {
                v[2].as_array()
                    .expect("values")
                    .iter()
                    .map(|x| f64::from_bits(x.as_u64().expect("bits")))
                    .collect()
            };
            for (k, (x, y)) in values(a).into_iter().zip(values(b)).enumerate() {
                assert!(
                    close(x, y),
                    "{name}: sample {} value {k}: {x} now, {y} recorded",
                    a[0]
                );
                compared += 1;
            }
        }
    }
    // The streams carry faults: a trace of nothing but healthy states
    // would prove little.
    let isolations = traces
        .values()
        .flat_map(|t| t["transitions"].as_array().cloned().unwrap_or_default())
        .filter(|t| t[3].as_str().is_some_and(|s| s.starts_with("Isolated")))
        .count();
    assert!(
        isolations >= 6,
        "only {isolations} isolations in the streams"
    );
    assert!(compared > 15_000, "only {compared} values compared");
}
