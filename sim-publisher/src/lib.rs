//! fleetdiag-sim: the simulated thruster fleet. The plant model (16) with
//! injected faults, fault scenarios, the paper's reproduction, and the
//! demo (the service driven by a simulated fleet on loopback).

pub mod demo;
pub mod figures;
pub mod fleet;
pub mod paper;
pub mod plant;
pub mod publish;
pub mod record;
pub mod scenario;
pub mod score;
pub mod score_table;
pub mod telemetry;
pub mod truth;
