//! Memory of the service: RSS with many banks, and a vehicle cycling
//! thruster ids.

use super::*;

pub(super) async fn memory() -> (u64, u64, u64) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut child = ChildProc::spawn(&["service", &endpoint]);
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let base: u64 = child.ask("rss").parse().unwrap_or(0);
    let mut at = Vec::new();
    let mut seen = 0usize;
    for n in [1000usize, 10_000] {
        // Two batches of 10 samples for each thruster not seen yet: a bank
        // each, made by the first; the second, once the workers have
        // declared the keys (at their 250 ms tick, after the stream count
        // held still for one; while the streams are within
        // zenoh.declared_streams), leaves its cached route in zenoh's
        // tables, as any stream's further batches would.
        let p = Payloads::new(n, 10, "mem-");
        let pubs = publishers(&session, &p.keys).await;
        for j in 0..2 {
            let msgs: Vec<(usize, Vec<u8>)> = (seen..n).map(|k| (k, p.encode(k, j))).collect();
            blast(&pubs, msgs, None).await;
            let expected = seen * 20 + (n - seen) * 10 * (j as usize + 1);
            wait_accepted(&session, expected as u64, Duration::from_secs(20)).await;
            if j == 0 {
                tokio::time::sleep(Duration::from_millis(600)).await;
            }
        }
        seen = n;
        at.push(child.ask("rss").parse::<u64>().unwrap_or(0));
    }
    let _ = session.close().await;
    child.finish();
    (base, at[0], at[1])
}

/// RSS of a service with the default quota (32 banks per vehicle, all
/// taken by the vehicle's first thrusters) before and after the vehicle
/// names `ids` new thruster ids, twice over (id cycling).
pub(super) async fn quota_memory(ids: usize) -> IdCycling {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn_env(
        &["service", &endpoint],
        &[("FLEETDIAG_BENCH_MAX_PER_VEHICLE", "32".to_string())],
    );
    cycle_ids(child, &endpoint, ids, true).await
}

/// The same traffic to a bare count-only subscriber: what zenoh itself
/// keeps of keys it has seen.
pub(super) async fn raw_key_memory(ids: usize) -> IdCycling {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn(&["sink", &endpoint, "count", "0", "none-"]);
    cycle_ids(child, &endpoint, ids, false).await
}

/// The receiver's RSS and live heap (bytes) after the warm-up and after
/// each round of new ids.
#[derive(Debug, Clone, Copy)]
pub(super) struct IdCycling {
    pub(super) rss: [u64; 3],
    pub(super) heap: [u64; 3],
}

impl IdCycling {
    /// Growth over the warm-up, kB: (RSS, heap) after each round.
    pub(super) fn growth_kb(&self) -> [(f64, f64); 2] {
        let kb = |v: [u64; 3], i: usize| (v[i] as f64 - v[0] as f64) / 1e3;
        [1, 2].map(|i| (kb(self.rss, i), kb(self.heap, i)))
    }
}

/// One vehicle's warm-up on 32 thrusters, then `ids` new thruster ids
/// twice: the receiver's RSS and heap after the warm-up and each round.
pub(super) async fn cycle_ids(
    mut child: ChildProc,
    endpoint: &str,
    ids: usize,
    service: bool,
) -> IdCycling {
    let session = zenoh::open(zconfig(None, Some(endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let batch = |j: i64| MeasurementBatch {
        sequence: j as u64,
        t_ns: (0..10)
            .map(|i| EPOCH_NS + (j * 10 + i) * PERIOD_NS)
            .collect(),
        input_v: vec![5.0; 10],
        omega_rad_s: vec![100.0; 10],
        current_a: vec![1.0; 10],
        eta_m_s: vec![0.0; 10],
        ..Default::default()
    };
    // Warm-up: as many batches as the measured rounds send, to the vehicle's
    // 32 admitted thrusters, so that the transport's receive buffers and the
    // allocator have grown to the traffic before the base is read.
    for j in 0..(2 * ids / 32) as i64 {
        for k in 0..32 {
            let id = ThrusterId::new("cycler", &format!("t{k}")).expect("id");
            session
                .put(id.measurements_key(), codec::encode(&batch(j)))
                .await
                .expect("put");
        }
    }
    if service {
        wait_accepted(
            &session,
            (2 * ids / 32 * 32 * 10) as u64,
            Duration::from_secs(10),
        )
        .await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let mut rss = [0u64; 3];
    let mut heap = [0u64; 3];
    rss[0] = child.ask("rss").parse().unwrap_or(0);
    heap[0] = child.ask("heap").parse().unwrap_or(0);
    for round in 0..2 {
        for k in 0..ids {
            let id = ThrusterId::new("cycler", &format!("r{round}-t{k}")).expect("id");
            session
                .put(id.measurements_key(), codec::encode(&batch(0)))
                .await
                .expect("put");
        }
        tokio::time::sleep(Duration::from_millis(1000)).await;
        rss[round + 1] = child.ask("rss").parse().unwrap_or(0);
        heap[round + 1] = child.ask("heap").parse().unwrap_or(0);
    }
    let _ = session.close().await;
    child.finish();
    IdCycling { rss, heap }
}
