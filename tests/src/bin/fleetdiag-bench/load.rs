//! The paced load: pre-encoded batches of a simulated fleet, one
//! publisher per stream, and the service's accepted-sample counter.

use super::*;

/// Pre-encoded healthy batches: thruster k, batch j carries samples
/// j·B … j·B+B−1 of a thruster resting at its equilibrium.
pub(super) struct Payloads {
    pub(super) keys: Vec<String>,
    pub(super) ids: Vec<ThrusterId>,
    pub(super) batch: usize,
    pub(super) point: (f64, f64),
    /// As telemetry comes ([`Payloads::telemetry`]): sample times
    /// jittered, sensor noise, the vehicle moving.
    telemetry: bool,
}

/// Vehicle speed of the telemetry-like payloads, m/s.
pub(super) const TELEMETRY_ETA_M_S: f64 = 0.3;

/// A uniform value in [−1, 1) from a stream index (splitmix64), for the
/// telemetry-like payloads' jitter and noise.
pub(super) fn uniform(seed: u64) -> f64 {
    let z = fleetdiag::stable_hash::splitmix64_mix(seed.wrapping_add(0x9e37_79b9_7f4a_7c15));
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

impl Payloads {
    pub(super) fn new(thrusters: usize, batch: usize, prefix: &str) -> Payloads {
        let ids: Vec<ThrusterId> = (0..thrusters)
            .map(|k| {
                ThrusterId::new(&format!("{prefix}{}", k / 100), &format!("t{}", k % 100))
                    .expect("id")
            })
            .collect();
        Payloads {
            keys: ids.iter().map(|i| i.measurements_key()).collect(),
            ids,
            batch,
            point: ThrusterParams::PAPER.steady_state(5.0, 0.0),
            telemetry: false,
        }
    }

    /// The same streams as telemetry comes: every sample time jittered by
    /// up to ±10% of the period (so every interval differs), sensor noise
    /// of ±0.003 rad/s and ±0.02 A (uniform), the vehicle at 0.3 m/s.
    pub(super) fn telemetry(thrusters: usize, batch: usize, prefix: &str) -> Payloads {
        Payloads {
            point: ThrusterParams::PAPER.steady_state(5.0, TELEMETRY_ETA_M_S),
            telemetry: true,
            ..Payloads::new(thrusters, batch, prefix)
        }
    }

    pub(super) fn encode(&self, k: usize, j: u64) -> Vec<u8> {
        let n = self.batch;
        let first = j * n as u64;
        let t0 = EPOCH_NS + first as i64 * PERIOD_NS;
        let (omega, current) = self.point;
        let b = if self.telemetry {
            // One seed per (thruster, sample, quantity).
            let at = |i: usize, q: u64| uniform(((k as u64) << 40 ^ (first + i as u64)) * 4 + q);
            MeasurementBatch {
                t_ns: (0..n)
                    .map(|i| {
                        let jitter = 0.1 * PERIOD_NS as f64 * at(i, 0);
                        t0 + i as i64 * PERIOD_NS + jitter as i64
                    })
                    .collect(),
                input_v: vec![5.0; n],
                omega_rad_s: (0..n).map(|i| omega + 0.003 * at(i, 1)).collect(),
                current_a: (0..n).map(|i| current + 0.02 * at(i, 2)).collect(),
                eta_m_s: vec![TELEMETRY_ETA_M_S; n],
                ..self.header(k, j)
            }
        } else {
            MeasurementBatch {
                t_ns: (0..n as i64).map(|i| t0 + i * PERIOD_NS).collect(),
                input_v: vec![5.0; n],
                omega_rad_s: vec![omega; n],
                current_a: vec![current; n],
                eta_m_s: vec![0.0; n],
                ..self.header(k, j)
            }
        };
        codec::encode(&b)
    }

    /// Batch j of thruster k without samples.
    pub(super) fn header(&self, k: usize, j: u64) -> MeasurementBatch {
        MeasurementBatch {
            vehicle_id: self.ids[k].vehicle.clone(),
            thruster_id: self.ids[k].thruster.clone(),
            sequence: j,
            ..Default::default()
        }
    }

    /// Messages for `rounds` rounds starting at batch index `from`, round-robin over thrusters.
    pub(super) fn rounds(&self, from: u64, rounds: u64) -> Vec<(usize, Vec<u8>)> {
        let mut out = Vec::with_capacity(self.ids.len() * rounds as usize);
        for j in from..from + rounds {
            for k in 0..self.ids.len() {
                out.push((k, self.encode(k, j)));
            }
        }
        out
    }
}

/// One publisher per key, made as `fleetdiag-sim` makes its own.
pub(super) async fn publishers(
    session: &zenoh::Session,
    keys: &[String],
) -> Vec<Publisher<'static>> {
    let mut out = Vec::with_capacity(keys.len());
    for k in keys {
        out.push(
            measurement_publisher(session, k.clone())
                .await
                .expect("publisher"),
        );
    }
    out
}

/// Puts the messages paced at `rate_msgs` messages/s (None: as fast as possible).
pub(super) async fn blast(
    publishers: &[Publisher<'static>],
    msgs: Vec<(usize, Vec<u8>)>,
    rate_msgs: Option<f64>,
) -> f64 {
    let start = Instant::now();
    for (i, (k, payload)) in msgs.into_iter().enumerate() {
        if let Some(rate) = rate_msgs
            && i % 64 == 0
        {
            let due = Duration::from_secs_f64(i as f64 / rate);
            let now = start.elapsed();
            if due > now + Duration::from_millis(1) {
                tokio::time::sleep(due - now).await;
            }
        }
        publishers[k].put(payload).await.expect("put");
    }
    start.elapsed().as_secs_f64()
}

pub(super) async fn accepted_total(session: &zenoh::Session) -> u64 {
    fleetdiag::watch::query_status(session, keys::ALL_STATUS)
        .await
        .map_or(0, |st| st.iter().map(|s| s.samples_accepted).sum())
}

pub(super) async fn wait_accepted(
    session: &zenoh::Session,
    expected: u64,
    patience: Duration,
) -> u64 {
    let deadline = Instant::now() + patience;
    loop {
        let n = accepted_total(session).await;
        if n >= expected || Instant::now() > deadline {
            return n;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
