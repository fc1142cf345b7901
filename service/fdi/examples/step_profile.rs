//! A bare loop of `Bank::step` on one healthy thruster resting at its
//! equilibrium with a little deterministic measurement noise, for
//! instruction-level profiles:
//!
//! `valgrind --tool=callgrind target/release/examples/step_profile 200000`
//!
//! Prints ns per step (wall clock; compare only within one run).

use fleetdiag_fdi::{Bank, BankConfig, Sample, ThrusterParams};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let noise_scale: f64 = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1.0);
    let steps: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(5_000_000);
    let params = ThrusterParams::PAPER;
    let (omega, current) = params.steady_state(5.0, 0.0);
    // Deterministic noise of ±0.05 rad/s and ±5 mA (a linear congruential sequence).
    let mut lcg = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (lcg >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let samples: Vec<Sample> = (0..steps.min(1_000_000))
        .map(|k| Sample {
            t_ns: 1_700_000_000_000_000_000 + k as i64 * 1_000_000,
            input_v: 5.0,
            omega_rad_s: omega + 0.1 * noise_scale * noise(),
            current_a: current + 0.01 * noise_scale * noise(),
            eta_m_s: 0.0,
        })
        .collect();
    let mut bank = Bank::new(params, BankConfig::default()).expect("bank");
    let start = Instant::now();
    let mut done = 0;
    let mut base = 0i64;
    while done < steps {
        for s in &samples {
            if done == steps {
                break;
            }
            let s = Sample {
                t_ns: s.t_ns + base,
                ..*s
            };
            let _ = black_box(bank.step(black_box(&s)));
            done += 1;
        }
        base += samples.len() as i64 * 1_000_000;
    }
    let ns = start.elapsed().as_secs_f64() * 1e9 / steps as f64;
    println!("{steps} steps, {ns:.1} ns per step");
}
