//! Generating and publishing a simulated fleet over Zenoh.
//!
//! Generation runs block by block: every thruster advances by one batch, the
//! thrusters split over worker threads, each batch encoded where it was
//! simulated. The bytes depend only on the scenario (seed and epoch), never
//! on the thread count or the pacing.

use std::time::{Duration, Instant};

use fleetdiag_proto::codec;
use fleetdiag_proto::keys::ThrusterId;
use fleetdiag_proto::v1::MeasurementBatch;
use zenoh::qos::CongestionControl;

use crate::scenario::{Record, Sampler};
pub use crate::truth::SimThruster;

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

struct Stream {
    id: ThrusterId,
    sampler: Sampler,
    sequence: u64,
    buffer: Vec<Record>,
}

/// One encoded batch of a block.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoded {
    /// Index of the thruster in the fleet.
    pub thruster: usize,
    /// Samples in the batch.
    pub samples: usize,
    /// Time of its last sample since the run start, s.
    pub last_t_s: f64,
    /// The protobuf bytes.
    pub payload: Vec<u8>,
}

/// Block-by-block generator of a fleet's batches.
pub struct Generator {
    streams: Vec<Stream>,
    batch: usize,
    threads: usize,
}

impl std::fmt::Debug for Generator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Generator")
            .field("thrusters", &self.streams.len())
            .field("batch", &self.batch)
            .field("threads", &self.threads)
            .finish()
    }
}

impl Generator {
    /// A generator of batches of `batch` samples over `threads` threads (0: one per core).
    pub fn new(fleet: &[SimThruster], batch: usize, threads: usize) -> Self {
        let threads = match threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        Self {
            streams: fleet
                .iter()
                .map(|t| Stream {
                    id: t.id.clone(),
                    sampler: t.run.sampler(),
                    sequence: 0,
                    buffer: Vec::with_capacity(batch),
                })
                .collect(),
            batch: batch.max(1),
            threads: threads.max(1),
        }
    }

    /// The next batch of every thruster that still has samples, in fleet
    /// order; empty when the run is over.
    pub fn next_block(&mut self) -> Result<Vec<Encoded>, GeneratorPanicked> {
        let batch = self.batch;
        let chunk = self.streams.len().div_ceil(self.threads).max(1);
        let mut parts: Vec<Vec<Encoded>> = Vec::new();
        let mut panicked = None;
        std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .streams
                .chunks_mut(chunk)
                .enumerate()
                .map(|(c, streams)| {
                    scope.spawn(move || {
                        let mut out = Vec::with_capacity(streams.len());
                        for (k, s) in streams.iter_mut().enumerate() {
                            s.buffer.clear();
                            s.buffer.extend(s.sampler.by_ref().take(batch));
                            let Some(last) = s.buffer.last() else {
                                continue;
                            };
                            let last_t_s = last.t_s;
                            let payload = codec::encode(&self::batch(&s.id, s.sequence, &s.buffer));
                            s.sequence += 1;
                            out.push(Encoded {
                                thruster: c * chunk + k,
                                samples: s.buffer.len(),
                                last_t_s,
                                payload,
                            });
                        }
                        out
                    })
                })
                .collect();
            for h in handles {
                match h.join() {
                    Ok(part) => parts.push(part),
                    Err(payload) => panicked = Some(GeneratorPanicked::from_payload(&*payload)),
                }
            }
        });
        match panicked {
            Some(e) => Err(e),
            None => Ok(parts.into_iter().flatten().collect()),
        }
    }
}

impl Generator {
    /// Generates every remaining block and drops it: (samples, payload
    /// bytes), for measuring the generation rate.
    pub fn drain(&mut self) -> Result<(u64, u64), GeneratorPanicked> {
        let (mut samples, mut bytes) = (0u64, 0u64);
        loop {
            let block = self.next_block()?;
            if block.is_empty() {
                return Ok((samples, bytes));
            }
            samples += block.iter().map(|e| e.samples as u64).sum::<u64>();
            bytes += block.iter().map(|e| e.payload.len() as u64).sum::<u64>();
        }
    }
}

/// A generator thread panicked (a bug in the plant or the encoder): the
/// block is lost, so the run stops instead of silently missing data.
#[derive(Debug, thiserror::Error)]
#[error("a generator thread panicked: {message}")]
pub struct GeneratorPanicked {
    /// The panic's message.
    pub message: String,
}

impl GeneratorPanicked {
    fn from_payload(payload: &(dyn std::any::Any + Send)) -> Self {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".to_string());
        Self { message }
    }
}

/// How fast to publish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Simulated time runs this many times faster than wall time (1: real time).
    Speedup(f64),
    /// As fast as the transport takes it.
    MaxRate,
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
    /// Batches put while no subscriber matched (router or service away).
    pub unmatched: u64,
    /// Wall time so far, s.
    pub elapsed_s: f64,
    /// Simulated time reached, s.
    pub simulated_s: f64,
}

impl PublishReport {
    /// Achieved samples per second of wall time.
    pub fn rate(&self) -> f64 {
        self.samples as f64 / self.elapsed_s.max(1e-9)
    }
}

/// A publisher of one thruster's measurement batches, made as gateways
/// should make theirs: one declared publisher per thruster, blocking under
/// congestion rather than dropping.
///
/// Its key is not declared as a key expression of its own
/// (`declare_keyexpr`). zenoh 1.10.2 puts each batch on the id of the
/// `fleet` prefix that the service declared with its subscription, followed
/// by the rest of the key, whether the publisher declared its key or not
/// (the service's trace log shows the same wire expression both ways), and
/// declaring it changed neither side's CPU per sample measurably.
pub async fn measurement_publisher(
    session: &zenoh::Session,
    key: String,
) -> zenoh::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .await
}

/// Declares the liveliness token `fleet/{vehicle}/online` of every vehicle
/// of `fleet`, as a gateway does while its vehicle is connected; dropping
/// them says the vehicles went offline.
pub async fn declare_presence(
    session: &zenoh::Session,
    fleet: &[SimThruster],
) -> Vec<zenoh::liveliness::LivelinessToken> {
    let vehicles: std::collections::BTreeSet<&str> =
        fleet.iter().map(|t| t.id.vehicle.as_str()).collect();
    let mut tokens = Vec::new();
    for v in vehicles {
        let Ok(key) = fleetdiag_proto::keys::online_key(v) else {
            continue;
        };
        match session.liveliness().declare_token(key).await {
            Ok(token) => tokens.push(token),
            Err(e) => tracing::warn!(vehicle = v, error = %e, "presence token not declared"),
        }
    }
    tokens
}

/// Publishes every thruster's run: its ground truth (and, if asked, its
/// model) first and then every 2 s of wall time, and its batches
/// interleaved in sample time. Puts block under congestion rather than drop
/// silently; a put made while nothing subscribes is counted as unmatched.
/// `progress` is called about once a second.
pub async fn publish_fleet_with(
    session: &zenoh::Session,
    fleet: &[SimThruster],
    batch_size: usize,
    pacing: Pacing,
    announce_models: bool,
    mut progress: impl FnMut(&PublishReport),
) -> Result<PublishReport, GeneratorPanicked> {
    let mut report = PublishReport::default();
    // A gateway's presence, held for the run: in a service group the
    // vehicle's owner subscribes to it on seeing this token.
    let _presence = declare_presence(session, fleet).await;
    let publishers = declare_publishers(session, fleet).await;
    wait_for_matching(&publishers).await;
    announce(session, fleet, announce_models).await;
    let mut generator = Generator::new(fleet, batch_size, 0);
    let start = Instant::now();
    let mut last_progress = Instant::now();
    let mut last_truth = Instant::now();
    loop {
        let block = generator.next_block()?;
        if block.is_empty() {
            break;
        }
        put_block(&publishers, block, &mut report).await;
        if let Pacing::Speedup(speedup) = pacing {
            let due = Duration::from_secs_f64(report.simulated_s / speedup.max(1e-9));
            let elapsed = start.elapsed();
            if due > elapsed {
                tokio::time::sleep(due - elapsed).await;
            }
        }
        report.elapsed_s = start.elapsed().as_secs_f64();
        if last_progress.elapsed() >= Duration::from_secs(1) {
            progress(&report);
            last_progress = Instant::now();
        }
        if last_truth.elapsed() >= Duration::from_secs(2) {
            announce(session, fleet, announce_models).await;
            last_truth = Instant::now();
        }
    }
    // Once more at the end, for scorers whose subscription was not yet known
    // at the start (a run can be shorter than the republishing period).
    announce(session, fleet, announce_models).await;
    report.elapsed_s = start.elapsed().as_secs_f64();
    Ok(report)
}

/// A measurement publisher per thruster (`None` where it could not be
/// declared: its batches count as failed).
async fn declare_publishers(
    session: &zenoh::Session,
    fleet: &[SimThruster],
) -> Vec<Option<zenoh::pubsub::Publisher<'static>>> {
    let mut publishers = Vec::with_capacity(fleet.len());
    for t in fleet {
        match measurement_publisher(session, t.id.measurements_key()).await {
            Ok(p) => publishers.push(Some(p)),
            Err(e) => {
                tracing::error!(thruster = %t.id, error = %e, "cannot declare publisher");
                publishers.push(None);
            }
        }
    }
    publishers
}

/// A fresh publisher may not know its subscribers yet: gives the routing
/// up to two seconds to match before the first batch (puts made without a
/// match are counted as unmatched either way).
async fn wait_for_matching(publishers: &[Option<zenoh::pubsub::Publisher<'static>>]) {
    let deadline = Instant::now() + Duration::from_secs(2);
    for p in publishers.iter().flatten() {
        while Instant::now() < deadline && !p.matching_status().await.is_ok_and(|m| m.matching()) {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// Every thruster's ground truth, and its model if `models`.
async fn announce(session: &zenoh::Session, fleet: &[SimThruster], models: bool) {
    for t in fleet {
        let truth = codec::encode(&crate::truth::ground_truth(t));
        if let Err(e) = session.put(t.id.truth_key(), truth).await {
            tracing::warn!(thruster = %t.id, error = %e, "truth put failed");
        }
        if models {
            let model = codec::encode(&crate::truth::model_announcement(t));
            if let Err(e) = session.put(t.id.model_key(), model).await {
                tracing::warn!(thruster = %t.id, error = %e, "model put failed");
            }
        }
    }
}

/// Puts one block of batches on their thrusters' publishers, counted in
/// `report`, whose simulated time becomes the block's last sample time.
async fn put_block(
    publishers: &[Option<zenoh::pubsub::Publisher<'static>>],
    block: Vec<Encoded>,
    report: &mut PublishReport,
) {
    let mut block_t = 0.0f64;
    for e in block {
        block_t = block_t.max(e.last_t_s);
        let Some(publisher) = &publishers[e.thruster] else {
            report.failed += 1;
            continue;
        };
        if publisher
            .matching_status()
            .await
            .is_ok_and(|m| !m.matching())
        {
            report.unmatched += 1;
        }
        match publisher.put(e.payload).await {
            Ok(()) => {
                report.batches += 1;
                report.samples += e.samples as u64;
            }
            Err(err) => {
                report.failed += 1;
                tracing::warn!(error = %err, "put failed");
            }
        }
    }
    report.simulated_s = block_t;
}

/// [`publish_fleet_with`] without model announcements or progress;
/// `speedup: None` publishes as fast as the transport takes it.
pub async fn publish_fleet(
    session: &zenoh::Session,
    fleet: &[SimThruster],
    batch_size: usize,
    speedup: Option<f64>,
) -> Result<PublishReport, GeneratorPanicked> {
    let pacing = speedup.map_or(Pacing::MaxRate, Pacing::Speedup);
    publish_fleet_with(session, fleet, batch_size, pacing, false, |_| {}).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::Scenario;

    fn all_bytes(fleet: &[SimThruster], threads: usize) -> Vec<Vec<u8>> {
        let mut g = Generator::new(fleet, 100, threads);
        let mut out = Vec::new();
        loop {
            let block = g.next_block().expect("no panic");
            if block.is_empty() {
                return out;
            }
            out.extend(block.into_iter().map(|e| e.payload));
        }
    }

    #[test]
    fn same_seed_same_bytes_whatever_the_thread_count() {
        let mut s = Scenario::paper(3, 2);
        s.duration_s = 1.0;
        s.noise.current_a = 0.01;
        s.noise.speed_rad_s = 0.001;
        s.fleet.parameter_spread = 0.01;
        let fleet = s.thrusters().expect("ids");
        let a = all_bytes(&fleet, 1);
        let b = all_bytes(&s.thrusters().expect("ids"), 3);
        assert_eq!(a.len(), 6 * 11, "6 thrusters × 11 batches (1001 samples)");
        assert_eq!(a, b);
        s.seed += 1;
        let c = all_bytes(&s.thrusters().expect("ids"), 2);
        assert_ne!(a, c, "another seed, other noise");
    }
}
