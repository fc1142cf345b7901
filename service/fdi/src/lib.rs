//! fleetdiag's diagnosis core: fault detection, isolation and identification
//! for underwater-vehicle thrusters after Zuev, Zhirabok and Filaretov,
//! "Fault identification in underwater vehicle thrusters via sliding mode
//! observers" (AMCS 2020). Equation numbers in the docs are the paper's.
//!
//! The core is pure: no I/O, no clock (time comes from the samples), no
//! async runtime. The service, the offline replay, the simulator's scoring
//! and the benchmarks all drive the same [`Bank`]: one per thruster, one
//! [`Bank::step`] per sample of its input voltage u, speed ω, current I and
//! vehicle speed η. Each step runs the two diagnostic observers (19) on the
//! reduced models (17) and (18), flags their residuals by a sequential test,
//! isolates the fault with the [`SyndromeMatrix`], and identifies its size
//! with the sliding mode observers (20)–(24) and their equivalent output
//! injection (10). Banks of one model share a [`BankDesign`].
//!
//! # Embedding a bank
//!
//! A thruster of the paper's parameters, sampled at 1 kHz, gets an external
//! torque M̃ = 0.2 N·m on its shaft from t = 3 s (plants tangled in the
//! propeller). The bank says so, and how large it is:
//!
//! ```
//! use fleetdiag_fdi::{
//!     Bank, BankConfig, CommissionMode, DiagnosisState, FaultKind, Sample, ThrusterParams,
//!     seconds_to_ns,
//! };
//!
//! let params = ThrusterParams::PAPER;
//! let mut config = BankConfig::default();
//! // Diagnose against the datasheet at once (no commissioning window).
//! config.commissioning.commission = CommissionMode::Off;
//! let mut bank = Bank::new(params, config)?;
//!
//! // The plant, model (16), integrated by RK4 between samples.
//! let (mut omega, mut current) = params.steady_state(6.0, 0.0);
//! let h = 1e-3;
//! for k in 0..8000 {
//!     let t = k as f64 * h;
//!     let input_v = 6.0 + (0.5 * t).sin();
//!     let torque_nm = if t >= 3.0 { 0.2 } else { 0.0 };
//!     let sample = Sample {
//!         t_ns: seconds_to_ns(t),
//!         input_v,
//!         omega_rad_s: omega,
//!         current_a: current,
//!         eta_m_s: 0.0,
//!     };
//!     let out = bank.step(&sample)?;
//!     if let Some(tr) = &out.transition {
//!         println!("t = {t:.3} s: {:?} -> {:?}", tr.from, tr.to);
//!     }
//!     let f = |w: f64, i: f64| params.derivatives(w, i, input_v, 0.0, torque_nm, 0.0);
//!     let sub = h / 10.0;
//!     for _ in 0..10 {
//!         let (a1, b1) = f(omega, current);
//!         let (a2, b2) = f(omega + 0.5 * sub * a1, current + 0.5 * sub * b1);
//!         let (a3, b3) = f(omega + 0.5 * sub * a2, current + 0.5 * sub * b2);
//!         let (a4, b4) = f(omega + sub * a3, current + sub * b3);
//!         omega += sub / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
//!         current += sub / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
//!     }
//! }
//! assert_eq!(bank.state(), DiagnosisState::Isolated(FaultKind::Torque));
//! let torque = bank.estimates().torque_nm;
//! assert!((torque - 0.2).abs() < 0.01, "identified M~ = {torque} N·m");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! `examples/replay_csv.rs` replays a recorded CSV (t,u,omega,current,eta)
//! through a bank and prints its transitions.

#![warn(missing_docs)]

mod bank;
mod change;
mod commissioning;
mod config;
pub mod design;
mod discrete;
mod evidence;
mod isolation;
mod model;
mod sequential;
#[cfg(test)]
mod test_noise;
mod tracking;

pub use bank::{
    Bank, BankDesign, BankError, Detectable, Estimates, Output, RejectReason, Sample, SampleError,
};
pub use commissioning::{Baseline, LearnedParameter, PARAMETERS, Parameter};
pub use config::{
    BankConfig, CommissionMode, Commissioning, Detection, FaultEnvelope, FixedGain, Identification,
    InputPath, ObserverGains, SampleLimits, SlidingGain,
};
pub use design::SyndromeMatrix;
pub use isolation::{DiagnosisState, FaultKind, FaultSet, Transition};
pub use model::{InvalidParams, ThrusterParams, seconds_to_ns};
