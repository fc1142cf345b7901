//! fleetdiag's diagnosis core: fault detection, isolation and identification
//! for underwater-vehicle thrusters after Zuev, Zhirabok and Filaretov,
//! "Fault identification in underwater vehicle thrusters via sliding mode
//! observers" (AMCS 2020). Equation numbers in the docs are the paper's.
//!
//! The core is pure: no I/O, no clock (time comes from the samples), no
//! async runtime. The service, the offline replay, the simulator's scoring
//! and the benchmarks all drive the same [`Bank`].
//!
//! * [`model`]: the thruster model (16) and its parameters;
//! * [`design`]: reduced-order synthesis (Sections 2–4), general in n;
//! * [`discrete`]: the sampled-data discretisation of the observers;
//! * [`sequential`]: the residuals' measured noise and sequential tests;
//! * [`tracking`]: the fault sizes' Kalman (IMM) trackers;
//! * [`isolation`]: syndrome-matrix isolation with debounce and evidence,
//!   and two faults at once;
//! * [`commissioning`]: each thruster's own baseline of model (16);
//! * [`bank`]: one thruster's observer bank, one `step` per sample.

pub mod bank;
pub mod commissioning;
pub mod config;
pub mod design;
pub mod discrete;
mod evidence;
pub mod isolation;
pub mod model;
pub mod sequential;
#[cfg(test)]
mod test_noise;
pub mod tracking;

pub use bank::{
    Bank, BankDesign, BankError, Detectable, Estimates, Output, RejectReason, Sample, SampleError,
};
pub use commissioning::{Baseline, LearnedParameter, Parameter};
pub use config::{BankConfig, CommissionMode};
pub use isolation::{DiagnosisState, FaultKind, FaultSet, Transition};
pub use model::ThrusterParams;
