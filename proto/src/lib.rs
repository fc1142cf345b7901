//! The fleetdiag.v1 wire schema. [`codec`] is the only place that turns
//! bytes into messages and back.

/// Generated prost types of `fleetdiag/v1/fleetdiag.proto`.
#[allow(missing_docs, missing_debug_implementations, clippy::all)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/fleetdiag.v1.rs"));
}

mod batch_wire;
pub mod codec;
pub mod convert;
pub mod keys;
