//! fleetdiag-sim: the simulated thruster fleet. The plant model (16) with
//! injected faults, fault scenarios, and the paper's reproduction.

pub mod figures;
pub mod fleet;
pub mod loopback;
pub mod paper;
pub mod plant;
pub mod publish;
pub mod scenario;
pub mod score;
pub mod telemetry;
