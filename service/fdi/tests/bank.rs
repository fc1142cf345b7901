//! The bank's contract with its callers: typed rejections that leave the
//! state untouched, re-initialisation across gaps, no allocation per sample.

// The counting allocator needs `unsafe impl GlobalAlloc`; it only forwards
// to the system allocator. Nothing else in the workspace uses unsafe.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fleetdiag_fdi::{
    Bank, BankConfig, BankDesign, RejectReason, Sample, SampleError, ThrusterParams,
};

struct Counting;

thread_local! {
    // Per thread: the test harness runs other tests concurrently.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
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
    // the observers, and the evidence (noise, tests, trackers), ~1.7 KB.
    let size = std::mem::size_of::<Bank>();
    println!("Bank: {size} bytes");
    assert!(size <= 2048, "Bank is {size} bytes");
}

#[test]
fn banks_on_a_shared_design_behave_as_banks_of_their_own() {
    let design = BankDesign::new(ThrusterParams::PAPER, BankConfig::default()).expect("design");
    let mut shared = [
        Bank::from_design(design.clone()),
        Bank::from_design(design.clone()),
    ];
    assert_eq!(std::sync::Arc::strong_count(&design), 3);
    let before = allocations();
    let mut fresh = Bank::from_design(design.clone());
    assert_eq!(
        allocations() - before,
        0,
        "a bank on a design allocates nothing"
    );
    let mut own = Bank::new(ThrusterParams::PAPER, BankConfig::default()).expect("bank");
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
