//! fleetdiag: the fleet thruster diagnosis service. The pure diagnosis core
//! is the `fleetdiag-fdi` crate (re-exported as [`fdi`]); this crate is the
//! shell around it: configuration, the Zenoh service, the consumer, model files
//! and the offline replay. The demo is `fleetdiag-sim demo`.

pub use fleetdiag_fdi as fdi;
pub use fleetdiag_proto as proto;

pub mod config;
pub mod journal;
pub mod link;
pub mod model_file;
pub mod observe;
pub mod ownership;
pub mod replay;
pub mod scheduling;
pub mod service;
pub mod stable_hash;
pub mod store;
pub mod watch;
pub mod wire;
