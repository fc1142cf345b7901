//! `Bank::step` and batch decoding in this process.

use super::*;

/// The samples of the paper's thruster at 1 kHz over its 12 s scenario:
/// with the torque fault of Section 5, or healthy (what a fleet mostly sends).
pub(super) fn core_samples(healthy: bool) -> Vec<Sample> {
    let faults = if healthy {
        vec![]
    } else {
        vec![fleetdiag_sim::scenario::paper_fault(FaultKind::Torque)]
    };
    ThrusterRun::paper(faults, 1000.0)
        .sampler()
        .map(|r| r.sample)
        .collect()
}

/// The healthy paper thruster as a gateway stamps it: light sensor noise
/// and sample instants jittered by up to 10% of the period.
pub(super) fn jittered_samples() -> Vec<Sample> {
    let mut run = ThrusterRun::paper(vec![], 1000.0);
    run.noise = fleetdiag_sim::scenario::Noise {
        jitter_fraction: 0.1,
        ..fleetdiag_sim::scenario::Noise::LIGHT
    };
    run.seed = 5;
    run.sampler().map(|r| r.sample).collect()
}

/// `Bank::step` per sample, ns, over `runs` fresh banks on `samples`: the
/// best run and the mean.
pub(super) fn step_ns(samples: &[Sample], runs: usize) -> (f64, f64) {
    let design =
        BankDesign::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("design");
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    for _ in 0..runs {
        let mut bank = Bank::from_design(design.clone());
        let start = Instant::now();
        for s in samples {
            let _ = std::hint::black_box(bank.step(std::hint::black_box(s)));
        }
        let ns = start.elapsed().as_secs_f64() * 1e9 / samples.len() as f64;
        best = best.min(ns);
        total += ns;
    }
    (best, total / runs.max(1) as f64)
}

/// `Bank::step`, ns per thruster-sample (best of 20 runs): the paper's
/// torque scenario, the same thruster healthy, and healthy with light
/// noise and sample times jittered by 10% (a new interval every sample).
pub(super) fn core_step_ns() -> (f64, f64, f64) {
    let fault = step_ns(&core_samples(false), 20).0;
    let healthy = step_ns(&core_samples(true), 20).0;
    let jittered = step_ns(&jittered_samples(), 20).0;
    (fault, healthy, jittered)
}

/// Decoding cost of a 100-sample batch per sample, in process: the codec's
/// (direct path) and prost's generic decoder, on the bench's payload.
pub(super) fn decode_ns_per_sample() -> (f64, f64) {
    let payloads = Payloads::new(1, 100, "decode-");
    let bytes = payloads.encode(0, 1);
    let rounds = 20_000;
    let time = |decode: &mut dyn FnMut(&[u8])| {
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let start = Instant::now();
            for _ in 0..rounds {
                decode(std::hint::black_box(&bytes));
            }
            best = best.min(start.elapsed().as_secs_f64() * 1e9 / (rounds * 100) as f64);
        }
        best
    };
    let mut reused = MeasurementBatch::default();
    let codec_ns = time(&mut |b| {
        codec::decode_batch_into(b, &mut reused).expect("decodes");
    });
    let mut reused = MeasurementBatch::default();
    let prost_ns = time(&mut |b| {
        prost::Message::clear(&mut reused);
        prost::Message::merge(&mut reused, b).expect("decodes");
    });
    (codec_ns, prost_ns)
}
