//! The diagnosis on realistic telemetry, case by case: false alarms on
//! healthy noisy runs, and kinds, delays and errors of faults under noise,
//! at 1 kHz and 100 Hz, on the paper's thruster and another one.
//!
//! ```text
//! cargo run --release -p fleetdiag-sim --example telemetry -- [healthy_samples] [healthy|faults]
//! ```
//!
//! `healthy_samples` is the number of healthy samples per configuration
//! (default 120,000; the target is 0 alarms in 10⁷). Prints one line per case.

use fleetdiag_fdi::{BankConfig, FaultKind, ThrusterParams};
use fleetdiag_sim::paper::score_run;
use fleetdiag_sim::scenario::{FaultSpec, Noise, Signal, ThrusterRun, paper_fault};
use fleetdiag_sim::telemetry::{
    AlarmCount, OTHER_THRUSTER, count_alarms, episodes, healthy_run, intermittent,
};

fn main() {
    let healthy_samples: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(120_000.0);
    let only = std::env::args().nth(2).unwrap_or_default();
    let config = BankConfig::default().datasheet();
    if only != "faults" {
        healthy(healthy_samples, config);
    }
    if only != "healthy" {
        faults(config);
    }
}

fn healthy(healthy_samples: f64, config: BankConfig) {
    let ten_times = Noise::TEN_TIMES_LIGHT;
    println!("# healthy runs ({healthy_samples} samples each configuration, 12 s runs)");
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for rate in [1000.0, 100.0] {
            for (noise_name, noise) in [("light", Noise::LIGHT), ("10x", ten_times)] {
                let mut total = AlarmCount::default();
                let runs = (healthy_samples / rate / 12.0).ceil() as u64;
                for seed in 0..runs {
                    let run = healthy_run(params, rate, 12.0, noise, 1000 + seed);
                    match count_alarms(&run, config) {
                        Ok(c) => total.add(&c),
                        Err(e) => println!("{name}: {e}"),
                    }
                }
                println!(
                    "healthy {name:5} {rate:6} Hz {noise_name:5}: {} alarms in {} samples, worst level {:.2}, detectable {:.4} N·m {:.5} Ω {:.4} rad/s",
                    total.alarms,
                    total.samples,
                    total.worst_level,
                    total.detectable[0],
                    total.detectable[1],
                    total.detectable[2]
                );
            }
        }
    }
}

fn faults(config: BankConfig) {
    println!("# faults");
    step_faults(config);
    paper_shaped_faults(config);
    irregular_streams(config);
    intermittent_faults(config);
}

/// Steps of each kind, a clear size and a small one, on both thrusters.
fn step_faults(config: BankConfig) {
    let steps = [
        (FaultKind::Torque, 0.2),
        (FaultKind::Resistance, 0.1),
        (FaultKind::SpeedSensor, 0.2),
    ];
    let small = [
        (FaultKind::Torque, 0.02),
        (FaultKind::Resistance, 0.005),
        (FaultKind::SpeedSensor, 0.02),
    ];
    for (label, rate, noise, sizes) in [
        ("step 1k noisy", 1000.0, Noise::LIGHT, steps),
        ("step 100 noisy", 100.0, Noise::LIGHT, steps),
        ("small 1k noisy", 1000.0, Noise::LIGHT, small),
    ] {
        for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
            for (kind, magnitude) in sizes {
                let fault = FaultSpec::step(kind, magnitude, 4.0, Some(9.0));
                fault_case(label, name, params, rate, noise, fault, config);
            }
        }
    }
}

/// The paper's fault shapes, noisy and clean, at 1 kHz and 100 Hz.
fn paper_shaped_faults(config: BankConfig) {
    for (label, rate, noise) in [
        ("paper-shape 1k noisy", 1000.0, Noise::LIGHT),
        ("paper-shape 100 noisy", 100.0, Noise::LIGHT),
        ("paper-shape 1k clean", 1000.0, Noise::default()),
        ("paper-shape 100 clean", 100.0, Noise::default()),
    ] {
        for kind in FaultKind::ALL {
            fault_case(
                label,
                "paper",
                ThrusterParams::PAPER,
                rate,
                noise,
                paper_fault(kind),
                config,
            );
        }
    }
}

/// The paper's faults on jittered, lossy and decimated streams.
fn irregular_streams(config: BankConfig) {
    for (label, noise) in [
        (
            "jitter 20%",
            Noise {
                jitter_fraction: 0.2,
                ..Noise::LIGHT
            },
        ),
        (
            "drops 1%",
            Noise {
                drop_probability: 0.01,
                ..Noise::LIGHT
            },
        ),
        (
            "decimated 10",
            Noise {
                decimation: 10,
                ..Noise::LIGHT
            },
        ),
    ] {
        for kind in FaultKind::ALL {
            fault_case(
                label,
                "paper",
                ThrusterParams::PAPER,
                1000.0,
                noise,
                paper_fault(kind),
                config,
            );
        }
    }
}

/// Each kind switching on and off.
fn intermittent_faults(config: BankConfig) {
    for kind in FaultKind::ALL {
        let magnitude = match kind {
            FaultKind::Torque => 0.1,
            FaultKind::Resistance => 0.05,
            FaultKind::SpeedSensor => 0.2,
        };
        let fault = intermittent(kind, magnitude);
        fault_case(
            "intermittent",
            "paper",
            ThrusterParams::PAPER,
            1000.0,
            Noise::LIGHT,
            fault,
            config,
        );
    }
}

fn fault_case(
    label: &str,
    name: &str,
    params: ThrusterParams,
    rate_hz: f64,
    noise: Noise,
    fault: FaultSpec,
    config: BankConfig,
) {
    let run = ThrusterRun {
        params,
        noise,
        seed: 77,
        input_v: Signal::paper_input(),
        ..ThrusterRun::paper(vec![fault], rate_hz)
    };
    match score_run(&run, &fault, config) {
        Ok((s, trace)) => {
            let (began, clears) = episodes(&trace.states);
            println!(
                "{label:22} {name:5} {:?} {:<5}: as {:?} early {} detect {:?} isolate {:?} rms {:.2}% max {:.2}% cleared {} episodes {} clears {}",
                fault.kind,
                fault.magnitude,
                dedup(&s.isolated_as),
                s.early_events,
                s.detection_delay_s.map(|d| (d * 1000.0).round()),
                s.isolation_delay_s.map(|d| (d * 1000.0).round()),
                s.rms_error_pct,
                s.max_error_pct,
                s.cleared_after_end,
                began,
                clears
            );
        }
        Err(e) => println!("{label} {name}: {e}"),
    }
}

fn dedup(kinds: &[FaultKind]) -> Vec<FaultKind> {
    let mut out: Vec<FaultKind> = Vec::new();
    for &k in kinds {
        if out.last() != Some(&k) {
            out.push(k);
        }
    }
    out
}
