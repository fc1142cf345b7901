//! Arbitrary sample sequences through `Bank::step`: each 40 bytes are a time
//! step (i64, ns) and u, ω, I, η (f64). No panic; every accepted sample's
//! output is finite; a rejection leaves the bank usable.
#![no_main]

use fleetdiag_fdi::{Bank, BankConfig, Sample, ThrusterParams};
use libfuzzer_sys::fuzz_target;

fn f64_at(b: &[u8], i: usize) -> f64 {
    f64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"))
}

fuzz_target!(|bytes: &[u8]| {
    let Ok(mut bank) = Bank::new(ThrusterParams::PAPER, BankConfig::default()) else {
        return;
    };
    let mut t_ns: i64 = 1_800_000_000_000_000_000;
    for chunk in bytes.chunks_exact(40) {
        let dt = i64::from_le_bytes(chunk[0..8].try_into().expect("8 bytes"));
        t_ns = t_ns.saturating_add(dt);
        let sample = Sample {
            t_ns,
            input_v: f64_at(chunk, 8),
            omega_rad_s: f64_at(chunk, 16),
            current_a: f64_at(chunk, 24),
            eta_m_s: f64_at(chunk, 32),
        };
        if let Ok(out) = bank.step(&sample) {
            assert!(out.residuals.iter().all(|r| r.is_finite()), "{out:?}");
            let e = out.estimates;
            assert!(
                [e.torque_nm, e.resistance_ohm, e.speed_bias_rad_s]
                    .iter()
                    .all(|x| x.is_finite()),
                "{out:?}"
            );
        }
    }
});
