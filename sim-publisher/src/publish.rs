//! Publishing simulated thrusters over Zenoh as `MeasurementBatch`es on
//! `fleet/{vehicle}/thruster/{thruster}/measurements`.

use std::time::{Duration, Instant};

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1::MeasurementBatch;

use crate::scenario::{Record, Sampler, ThrusterRun};

/// One simulated thruster of a fleet.
#[derive(Debug, Clone)]
pub struct SimThruster {
    /// Its identity.
    pub id: ThrusterId,
    /// What it does.
    pub run: ThrusterRun,
}

/// Packs consecutive records of one thruster into a batch.
pub fn batch(id: &ThrusterId, sequence: u64, records: &[Record]) -> MeasurementBatch {
    MeasurementBatch {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        sequence,
        t_ns: records.iter().map(|r| r.sample.t_ns).collect(),
        input_v: records.iter().map(|r| r.sample.input_v).collect(),
        omega_rad_s: records.iter().map(|r| r.sample.omega_rad_s).collect(),
        current_a: records.iter().map(|r| r.sample.current_a).collect(),
        eta_m_s: records.iter().map(|r| r.sample.eta_m_s).collect(),
    }
}

/// What a publishing run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PublishReport {
    /// Batches put.
    pub batches: u64,
    /// Samples put.
    pub samples: u64,
    /// Batches whose put failed.
    pub failed: u64,
    /// Wall time, s.
    pub elapsed_s: f64,
}

/// Publishes every thruster's run, interleaved in sample time, in batches of
/// `batch_size`, paced so that simulated time runs `speedup` times faster
/// than wall time (`None`: as fast as the transport takes it).
pub async fn publish_fleet(
    session: &zenoh::Session,
    fleet: &[SimThruster],
    batch_size: usize,
    speedup: Option<f64>,
) -> PublishReport {
    let batch_size = batch_size.max(1);
    let mut samplers: Vec<(ThrusterId, String, Sampler)> = fleet
        .iter()
        .map(|t| (t.id.clone(), t.id.measurements_key(), t.run.sampler()))
        .collect();
    let mut report = PublishReport::default();
    let start = Instant::now();
    let mut sequence = 0u64;
    let mut buffer = Vec::with_capacity(batch_size);
    loop {
        let mut any = false;
        let mut block_t_s = 0.0f64;
        for (id, key, sampler) in &mut samplers {
            buffer.clear();
            buffer.extend(sampler.by_ref().take(batch_size));
            let Some(last) = buffer.last() else { continue };
            any = true;
            block_t_s = block_t_s.max(last.t_s);
            let payload = codec::encode(&batch(id, sequence, &buffer));
            match session.put(key.as_str(), payload).await {
                Ok(()) => {
                    report.batches += 1;
                    report.samples += buffer.len() as u64;
                }
                Err(e) => {
                    report.failed += 1;
                    tracing::warn!(thruster = %id, error = %e, "put failed");
                }
            }
        }
        if !any {
            break;
        }
        sequence += 1;
        if let Some(speedup) = speedup {
            let due = Duration::from_secs_f64(block_t_s / speedup);
            let elapsed = start.elapsed();
            if due > elapsed {
                tokio::time::sleep(due - elapsed).await;
            }
        }
    }
    report.elapsed_s = start.elapsed().as_secs_f64();
    report
}
