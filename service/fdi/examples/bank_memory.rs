//! Heap bytes per bank, counted by the allocator (RSS moves by more than a
//! bank between runs): `target/release/examples/bank_memory [BANKS]`.
//!
//! The banks share one design, as the service's banks of one model do, and
//! step through a healthy stream of the paper's thruster (model (16) under a
//! 5 ± 3 V, 0.5 Hz input, light deterministic noise, 1 kHz). Prints the
//! bytes per bank just made (commissioning), and once every bank has
//! adopted its commissioned model (which is its own design), with a
//! commissioned bank by part.

// The counting allocator needs `unsafe impl GlobalAlloc`; it only forwards
// to the system allocator.
#![allow(unsafe_code)]

use fleetdiag_fdi::{
    Bank, BankConfig, BankDesign, Baseline, DiagnosisState, Sample, ThrusterParams,
};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicIsize, Ordering};

/// Bytes live on the heap.
static LIVE: AtomicIsize = AtomicIsize::new(0);

struct Counting;

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE.fetch_add(layout.size() as isize, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size() as isize, Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_add(
            new_size as isize - layout.size() as isize,
            Ordering::Relaxed,
        );
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

const PERIOD_NS: i64 = 1_000_000;

/// `seconds` of the driven plant at 1 kHz.
fn stream(params: &ThrusterParams, seconds: usize) -> Vec<Sample> {
    let (mut omega, mut current) = params.steady_state(5.0, 0.0);
    let mut lcg = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (lcg >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let substeps = 100;
    let dt = PERIOD_NS as f64 * 1e-9 / substeps as f64;
    (0..seconds * 1000)
        .map(|k| {
            let t = k as f64 * PERIOD_NS as f64 * 1e-9;
            let input_v = 5.0 + 3.0 * (std::f64::consts::TAU * 0.5 * t).sin();
            let sample = Sample {
                t_ns: 1_700_000_000_000_000_000 + k as i64 * PERIOD_NS,
                input_v,
                omega_rad_s: omega + 0.01 * noise(),
                current_a: current + 0.02 * noise(),
                eta_m_s: 0.0,
            };
            for _ in 0..substeps {
                let (w_dot, i_dot) = params.derivatives(omega, current, input_v, 0.0, 0.0, 0.0);
                omega += dt * w_dot;
                current += dt * i_dot;
            }
            sample
        })
        .collect()
}

fn main() {
    let banks: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(200);
    let params = ThrusterParams::PAPER;
    let samples = stream(&params, 60);
    let design: Arc<BankDesign> = BankDesign::new(params, BankConfig::default()).expect("design");
    let before = LIVE.load(Ordering::Relaxed);
    let mut fleet: Vec<Box<Bank>> = (0..banks)
        .map(|_| Box::new(Bank::from_design(design.clone())))
        .collect();
    let made = LIVE.load(Ordering::Relaxed);
    let mut commissioned_at = None;
    for (i, s) in samples.iter().enumerate() {
        for bank in &mut fleet {
            let _ = bank.step(s);
        }
        if fleet
            .iter()
            .all(|b| b.state() != DiagnosisState::Commissioning)
        {
            commissioned_at = Some(i as f64 * 1e-3);
            break;
        }
    }
    let after = LIVE.load(Ordering::Relaxed);
    let per_bank = |bytes: isize| (bytes - before) as f64 / banks as f64;
    println!(
        "{banks} banks on one design: {:.0} heap bytes per bank commissioning (Bank is {} bytes)",
        per_bank(made),
        std::mem::size_of::<Bank>()
    );
    match commissioned_at {
        Some(t) => {
            println!(
                "commissioned after {t:.1} s of samples: {:.0} heap bytes per bank",
                per_bank(after)
            );
            print_parts(&params, per_bank(after));
        }
        None => println!(
            "still commissioning after {} s: {:.0} heap bytes per bank",
            samples.len() / 1000,
            per_bank(after)
        ),
    }
}

/// Heap bytes of what `f` makes and keeps.
fn heap_of<T>(f: impl FnOnce() -> T) -> (T, isize) {
    let before = LIVE.load(Ordering::Relaxed);
    let kept = f();
    (kept, LIVE.load(Ordering::Relaxed) - before)
}

/// A commissioned bank by part: its own design (on the configuration it
/// shares with the datasheet's), its baseline, and the rest (the drift
/// learner, the episode's box while one lasts), as the remainder.
fn print_parts(params: &ThrusterParams, commissioned_per_bank: f64) {
    let (_design, design_and_config) =
        heap_of(|| BankDesign::new(*params, BankConfig::default()).expect("design"));
    let (_config, config) = heap_of(|| Arc::new(BankConfig::default()));
    let design = design_and_config - config;
    let bank = std::mem::size_of::<Bank>() as isize;
    let baseline = std::mem::size_of::<Baseline>() as isize;
    let rest = commissioned_per_bank - (bank + design + baseline) as f64;
    println!(
        "  by part: Bank {bank}, its design {design} (the configuration's {config} shared), \
         baseline {baseline}, drift learner and the rest {rest:.0}"
    );
}
