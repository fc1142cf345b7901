//! The fleet service: subscribes to every thruster's measurements, runs one
//! observer bank per thruster on a worker chosen by hashing its id, and
//! publishes fault events, estimates and statuses.
//!
//! ```text
//! zenoh subscriber callback ── parse key ── try_send ──▶ worker i (bounded queue)      ingest.rs
//!   (never blocks: a full queue drops the newest batch, counted)
//! worker: decode once, admit (sequence, clock), step the bank, publish       worker.rs, admission.rs
//! worker ── events ──▶ event path: commit to the store and publish            events.rs, journal
//! status / commission queryables ── control channel of every worker          queryables.rs
//! history queryable ── reads the store                                       queryables.rs
//! ```

mod admission;
mod cluster;
mod cluster_io;
mod declarations;
mod entry;
mod events;
mod handover;
mod ingest;
mod messages;
mod queryables;
mod quota;
mod restore;
mod start;
mod stepping;
mod worker;

pub use start::{RunReport, Running, ServiceError, run, spawn};
