//! fleetdiag: the fleet thruster diagnosis service. The pure diagnosis core
//! is the `fleetdiag-fdi` crate (re-exported as [`fdi`]); this crate is the
//! shell around it: model files and the offline replay so far.

pub use fleetdiag_fdi as fdi;

pub mod model_file;
pub mod replay;
