//! A bare loop of `Bank::step` on one healthy thruster, for instruction-level
//! profiles (`valgrind --tool=callgrind`, `perf record`):
//!
//! `target/release/examples/step_profile [STEPS] [resting|quiet|driven|jitter] [PERIOD_NS]`
//!
//! `resting`: at its equilibrium under 5 V with ±0.05 rad/s and ±5 mA of
//! deterministic noise; `quiet`: the same without noise (the bench's
//! payloads). `driven`: the
//! plant of model (16) integrated under a 5 ± 3 V, 0.5 Hz input. `jitter`:
//! `resting` with every sample time moved by up to ±10% of the period (a
//! new interval length every sample). `PERIOD_NS`: the sample period
//! (default 1 ms; at 10 ms every sample closes an evidence block). Prints ns
//! per step (wall clock; compare only within one run).

use fleetdiag_fdi::{Bank, BankConfig, Sample, ThrusterParams};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let mut args = std::env::args().skip(1);
    let steps: usize = args
        .next()
        .and_then(|a| a.parse().ok())
        .unwrap_or(2_000_000);
    let mode = args.next().unwrap_or_default();
    let period_ns: i64 = args
        .next()
        .and_then(|a| a.parse().ok())
        .filter(|&p| p > 0)
        .unwrap_or(1_000_000);
    let driven = mode == "driven";
    let noise_scale = if mode == "quiet" { 0.0 } else { 1.0 };
    let jitter = if mode == "jitter" { 0.2 } else { 0.0 };
    let params = ThrusterParams::PAPER;
    let (mut omega, mut current) = params.steady_state(5.0, 0.0);
    // A linear congruential sequence in [−0.5, 0.5).
    let mut lcg = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (lcg >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let pool = steps.min(100_000);
    let mut samples = Vec::with_capacity(pool);
    let substeps = 100;
    let dt = period_ns as f64 * 1e-9 / substeps as f64;
    for k in 0..pool {
        let t = k as f64 * period_ns as f64 * 1e-9;
        let input_v = if driven {
            5.0 + 3.0 * (std::f64::consts::TAU * 0.5 * t).sin()
        } else {
            5.0
        };
        samples.push(Sample {
            t_ns: 1_700_000_000_000_000_000
                + k as i64 * period_ns
                + (jitter * period_ns as f64 * noise()) as i64,
            input_v,
            omega_rad_s: omega + 0.1 * noise_scale * noise(),
            current_a: current + 0.01 * noise_scale * noise(),
            eta_m_s: 0.0,
        });
        if driven {
            for _ in 0..substeps {
                let (w_dot, i_dot) = params.derivatives(omega, current, input_v, 0.0, 0.0, 0.0);
                omega += dt * w_dot;
                current += dt * i_dot;
            }
        }
    }
    let mut bank = Bank::new(params, BankConfig::default().datasheet()).expect("bank");
    let start = Instant::now();
    let mut done = 0;
    while done < steps {
        let n = (steps - done).min(pool);
        for s in &samples[..n] {
            let _ = black_box(bank.step(black_box(s)));
        }
        done += n;
        for s in &mut samples {
            s.t_ns += pool as i64 * period_ns;
        }
    }
    let ns = start.elapsed().as_secs_f64() * 1e9 / steps as f64;
    println!(
        "{steps} steps ({}), {ns:.1} ns per step",
        if mode.is_empty() { "resting" } else { &mode }
    );
}
