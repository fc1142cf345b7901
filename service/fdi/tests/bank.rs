//! The bank's contract with its callers: typed rejections that leave the
//! state untouched, re-initialisation across gaps, no allocation per sample.

// The counting allocator needs `unsafe impl GlobalAlloc`; it only forwards
// to the system allocator. Nothing else in the workspace uses unsafe.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fleetdiag_fdi::{
    Bank, BankConfig, BankDesign, DiagnosisState, FaultKind, RejectReason, Sample, SampleError,
    ThrusterParams,
};

struct Counting;

thread_local! {
    // Per thread: the test harness runs other tests concurrently.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
    // Bytes allocated and not freed by this thread.
    static LIVE_BYTES: Cell<isize> = const { Cell::new(0) };
}

fn live_bytes() -> isize {
    LIVE_BYTES.with(Cell::get)
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        let _ = LIVE_BYTES.try_with(|c| c.set(c.get() + layout.size() as isize));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        let _ = LIVE_BYTES.try_with(|c| c.set(c.get() - layout.size() as isize));
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn steady_samples(n: usize, period_ns: i64) -> Vec<Sample> {
    let p = ThrusterParams::PAPER;
    let (w, i) = p.steady_state(5.0, 0.0);
    (0..n)
        .map(|k| Sample {
            t_ns: 1_000_000_000 + k as i64 * period_ns,
            input_v: 5.0,
            omega_rad_s: w,
            current_a: i,
            eta_m_s: 0.0,
        })
        .collect()
}

fn bank() -> Bank {
    Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank builds")
}

#[test]
fn rejects_bad_samples_by_reason_without_touching_state() {
    let mut b = bank();
    let s = steady_samples(3, 1_000_000);
    b.step(&s[0]).expect("first");
    b.step(&s[1]).expect("second");
    let before = format!("{b:?}");
    let mut nan = s[2];
    nan.current_a = f64::NAN;
    let e = b.step(&nan).expect_err("NaN");
    assert_eq!(e, SampleError::NonFinite { field: "current_a" });
    assert_eq!(e.reason(), RejectReason::NonFinite);
    let mut inf = s[2];
    inf.eta_m_s = f64::NEG_INFINITY;
    assert_eq!(
        b.step(&inf).expect_err("inf").reason(),
        RejectReason::NonFinite
    );
    let mut huge = s[2];
    huge.omega_rad_s = 1e300;
    assert_eq!(
        b.step(&huge).expect_err("huge").reason(),
        RejectReason::OutOfRange
    );
    assert_eq!(
        b.step(&s[1]).expect_err("dup").reason(),
        RejectReason::DuplicateTime
    );
    assert_eq!(
        b.step(&s[0]).expect_err("back").reason(),
        RejectReason::TimeWentBackwards
    );
    assert_eq!(before, format!("{b:?}"), "a rejection changed the bank");
    let out = b.step(&s[2]).expect("good sample after rejections");
    assert!(!out.reinitialised);
}

#[test]
fn a_gap_reinitialises_instead_of_integrating_across_it() {
    let mut b = bank();
    let s = steady_samples(10, 1_000_000);
    for x in &s[..5] {
        b.step(x).expect("accepted");
    }
    // 0.5 s of silence, then the thruster is somewhere else entirely.
    let mut late = s[5];
    late.t_ns += 500_000_000;
    late.current_a += 40.0;
    late.omega_rad_s -= 10.0;
    let out = b.step(&late).expect("accepted");
    assert!(out.reinitialised);
    assert_eq!(
        out.residuals,
        [0.0, 0.0],
        "observers restart on the new state"
    );
    assert!(out.transition.is_none());
}

#[test]
fn steady_state_step_does_not_allocate() {
    let mut b = bank();
    let samples = steady_samples(2000, 1_000_000);
    for s in &samples[..10] {
        b.step(s).expect("accepted");
    }
    let before = allocations();
    let mut acc = 0.0;
    for s in &samples[10..] {
        acc += b.step(s).expect("accepted").residuals[0];
    }
    let after = allocations();
    assert!(acc.is_finite());
    assert_eq!(after - before, 0, "Bank::step allocated");
}

#[test]
fn a_bank_is_small() {
    // The model-derived part (BankDesign) is shared; a bank is its state:
    // the observers and the evidence (noise, tests), 1.8 KB; the
    // commissioning learner and a fault episode's trackers and two-fault
    // snapshots are boxed.
    let size = std::mem::size_of::<Bank>();
    println!("Bank: {size} bytes");
    assert!(size <= 1808, "Bank is {size} bytes");
}

#[test]
fn a_fault_episode_holds_its_trackers_only_while_it_lasts() {
    // A torque of 0.1 N·m from 3 s to 6 s on the datasheet's own plant.
    let samples = faulted_samples(
        ThrusterParams::PAPER,
        12.0,
        |t| if (3.0..6.0).contains(&t) { 0.1 } else { 0.0 },
        0.02,
    );
    let mut b =
        Bank::new(ThrusterParams::PAPER, BankConfig::default().datasheet()).expect("bank builds");
    let at = |t_s: f64| (t_s * 1000.0) as usize;
    for s in &samples[..at(2.5)] {
        b.step(s).expect("accepted");
    }
    let quiet = live_bytes();
    let mut during = quiet;
    let mut isolated = false;
    for (k, s) in samples.iter().enumerate().skip(at(2.5)) {
        let out = b.step(s).expect("accepted");
        isolated |= out.state == DiagnosisState::Isolated(FaultKind::Torque);
        if k == at(5.0) {
            during = live_bytes();
        }
    }
    assert!(isolated, "the torque was isolated");
    assert!(!b.state().is_active(), "the episode ended: {:?}", b.state());
    assert!(
        during >= quiet + 400,
        "tracking holds its state while the fault lasts: {during} against {quiet}"
    );
    assert_eq!(live_bytes(), quiet, "the trackers' state is freed at rest");
}

#[test]
fn banks_on_a_shared_design_behave_as_banks_of_their_own() {
    let config = BankConfig::default().datasheet();
    let design = BankDesign::new(ThrusterParams::PAPER, config).expect("design");
    let mut shared = [
        Bank::from_design(design.clone()),
        Bank::from_design(design.clone()),
    ];
    // Each bank holds the design it runs and its datasheet's.
    assert_eq!(std::sync::Arc::strong_count(&design), 5);
    let before = allocations();
    let mut fresh = Bank::from_design(design.clone());
    assert_eq!(
        allocations() - before,
        0,
        "a bank on a design allocates nothing"
    );
    let mut own = Bank::new(ThrusterParams::PAPER, config).expect("bank");
    // Different data into the first shared bank must not leak into the others.
    for s in steady_samples(200, 1_000_000) {
        let disturbed = Sample {
            current_a: s.current_a + 3.0,
            ..s
        };
        shared[0].step(&disturbed).expect("accepted");
    }
    for s in steady_samples(500, 1_000_000) {
        let a = shared[1].step(&s).expect("accepted");
        let b = own.step(&s).expect("accepted");
        let c = fresh.step(&s).expect("accepted");
        assert_eq!(a, b);
        assert_eq!(a, c);
    }
}

/// A moving input (u = 5 + sin t) on the paper's thruster with its Rm 4 %
/// above the datasheet, noise-free, 1 kHz: enough to commission on.
fn moving_samples(plant: ThrusterParams, seconds: f64) -> Vec<Sample> {
    faulted_samples(plant, seconds, |_| 0.0, 0.0)
}

/// Model (16) under u = 5 + sin t V at 1 kHz, with an external torque
/// `torque_nm(t)` on the shaft and ± `noise` of deterministic noise on ω
/// (rad/s) and a tenth of it on I (A).
fn faulted_samples(
    plant: ThrusterParams,
    seconds: f64,
    torque_nm: impl Fn(f64) -> f64,
    noise: f64,
) -> Vec<Sample> {
    let mut lcg = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move || {
        lcg = lcg.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        (lcg >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let h = 1e-3;
    let (mut w, mut i) = plant.steady_state(5.0, 0.0);
    let n = (seconds / h) as usize;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * h;
        let u = 5.0 + t.sin();
        out.push(Sample {
            t_ns: 1_000_000_000 + (k as i64) * 1_000_000,
            input_v: u,
            omega_rad_s: w + noise * uniform(),
            current_a: i + 0.1 * noise * uniform(),
            eta_m_s: 0.0,
        });
        // RK4 over the interval in 50 steps, u held.
        let dt = h / 50.0;
        let torque = torque_nm(t);
        for _ in 0..50 {
            let f = |w: f64, i: f64| plant.derivatives(w, i, u, torque, 0.0, 0.0);
            let (a1, b1) = f(w, i);
            let (a2, b2) = f(w + 0.5 * dt * a1, i + 0.5 * dt * b1);
            let (a3, b3) = f(w + 0.5 * dt * a2, i + 0.5 * dt * b2);
            let (a4, b4) = f(w + dt * a3, i + dt * b3);
            w += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
            i += dt / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        }
    }
    out
}

#[test]
fn commissioning_reports_itself_concludes_once_and_a_stored_baseline_skips_it() {
    use fleetdiag_fdi::{DiagnosisState, Parameter};
    let plant = ThrusterParams {
        rm: ThrusterParams::PAPER.rm * 1.04,
        ..ThrusterParams::PAPER
    };
    let samples = moving_samples(plant, 14.0);
    let mut b = bank();
    let first = b.step(&samples[0]).expect("accepted");
    let t = first
        .transition
        .expect("the first sample announces commissioning");
    assert_eq!(
        (t.from, t.to),
        (DiagnosisState::Healthy, DiagnosisState::Commissioning)
    );
    assert_eq!(b.state(), DiagnosisState::Commissioning);
    let mut concluded = Vec::new();
    let mut progress = 0.0;
    for s in &samples[1..] {
        let out = b.step(s).expect("accepted");
        if let Some(p) = b.commissioning_progress() {
            assert!(p >= progress - 1e-9 || p > 0.99, "progress went back");
            progress = p;
        }
        if let Some(t) = out.transition {
            concluded.push((t.from, t.to, s.t_ns));
        }
    }
    assert_eq!(concluded.len(), 1, "{concluded:?}");
    assert_eq!(
        (concluded[0].0, concluded[0].1),
        (DiagnosisState::Commissioning, DiagnosisState::Healthy)
    );
    let baseline = b.baseline().expect("a baseline").clone();
    let rm = baseline.parameters[Parameter::ArmatureResistance as usize];
    assert!((rm.learned - plant.rm).abs() < 1e-4 * plant.rm, "{rm:?}");
    assert!((rm.deviation() - 0.04).abs() < 1e-3);
    assert_eq!(b.params().rm, baseline.commissioned.rm);
    assert_eq!(b.datasheet_design().params().rm, ThrusterParams::PAPER.rm);

    // A bank restored on the baseline diagnoses at once, on the same model.
    let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
    let mut restored = Bank::with_baseline(design, baseline.clone()).expect("restores");
    assert_eq!(restored.state(), DiagnosisState::Healthy);
    assert_eq!(restored.params(), b.params());
    let out = restored.step(&samples[100]).expect("accepted");
    assert!(out.transition.is_none());
    assert!(restored.commissioning_progress().is_none());

    // Re-commissioning starts over on the datasheet and says so.
    let revision = restored.baseline_revision();
    restored.recommission();
    assert_ne!(restored.baseline_revision(), revision);
    assert!(restored.baseline().is_none());
    assert_eq!(restored.params().rm, ThrusterParams::PAPER.rm);
    let out = restored.step(&samples[101]).expect("accepted");
    assert_eq!(
        out.transition.map(|t| t.to),
        Some(DiagnosisState::Commissioning)
    );
}
