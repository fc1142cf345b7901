//! Cost of `Bank::step` per thruster-sample, on the paper's scenario with
//! every fault kind active in turn (so the isolation logic runs too), at a
//! fixed rate (interval constants cached) and with a jittered rate (interval
//! constants recomputed every sample).

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use fleetdiag_fdi::{Bank, BankConfig, FaultKind, Sample};
use fleetdiag_sim::scenario::{ThrusterRun, paper_fault};
use std::hint::black_box;

fn samples(rate_hz: f64) -> Vec<Sample> {
    let faults = FaultKind::ALL.iter().map(|&k| paper_fault(k)).collect();
    let run = ThrusterRun::paper(faults, rate_hz);
    let mut out = Vec::new();
    run.simulate(|r| out.push(r.sample));
    out
}

fn bench(c: &mut Criterion) {
    let fixed = samples(1000.0);
    let mut jittered = fixed.clone();
    for (k, s) in jittered.iter_mut().enumerate() {
        // ±37 µs of timestamp jitter, deterministic.
        s.t_ns += ((k as i64 * 7919) % 75 - 37) * 1000;
    }
    let mut group = c.benchmark_group("bank_step");
    for (name, data) in [("fixed_rate_1khz", &fixed), ("jittered_1khz", &jittered)] {
        let mut warm = Bank::new(
            fleetdiag_fdi::ThrusterParams::PAPER,
            BankConfig::default().datasheet(),
        )
        .expect("bank");
        warm.step(&data[0]).expect("first sample");
        group.throughput(Throughput::Elements((data.len() - 1) as u64));
        group.bench_function(name, |b| {
            b.iter_batched_ref(
                || warm.clone(),
                |bank| {
                    for s in &data[1..] {
                        let _ = black_box(bank.step(black_box(s)));
                    }
                },
                BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
