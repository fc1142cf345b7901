//! The raw baseline and the search for the service's zero-loss rate.

use super::*;

/// Samples/s that reach a bare subscriber (counting, or decoding too).
pub(super) async fn raw_baseline(batch: usize, decode: bool, seconds: f64) -> f64 {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let thrusters = 1000;
    let mut child = ChildProc::spawn(&[
        "sink",
        &endpoint,
        if decode { "decode" } else { "count" },
        &thrusters.to_string(),
        "raw-",
    ]);
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads = Payloads::new(thrusters, batch, "raw-");
    let pubs = publishers(&session, &payloads.keys).await;
    // Size the run so it lasts about `seconds` at ~150k messages/s.
    let rounds = ((150_000.0 * seconds) / 1000.0).ceil() as u64;
    let msgs = payloads.rounds(0, rounds.max(1));
    let sent = msgs.len() as u64;
    blast(&pubs, msgs, None).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let answer = child.ask("report");
    let mut it = answer.split_whitespace();
    let got: u64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
    let _decoded: u64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0);
    let span: f64 = it.next().and_then(|x| x.parse().ok()).unwrap_or(0.0);
    let _ = session.close().await;
    child.finish();
    if got < sent {
        eprintln!("raw baseline: {got} of {sent} messages arrived");
    }
    got as f64 / span.max(1e-9) * batch as f64
}

/// Samples per second of trial in the unpaced first trial: above what the
/// service takes on this machine, so that the trial lasts at least as long
/// as a paced one (a short burst measures the ramp-up, not the rate).
pub(super) const UNPACED_SAMPLES_PER_S: f64 = 12_000_000.0;

/// The first paced rate of the capacity search at `batch` samples per batch,
/// samples/s.
pub(super) fn search_start(batch: usize) -> f64 {
    match batch {
        1 => 50_000.0,
        10 => 200_000.0,
        _ => 500_000.0,
    }
}

/// The highest rate at which every sample put on `pubs` (one per thruster
/// of `payloads`) is accepted, as `session` counts them in the statuses;
/// the trials start at batch `next_batch`, after `accepted_before` samples
/// were accepted. First unpaced (if nothing
/// is lost, the transport is the limit), then a bisection from `start_rate`.
pub(super) async fn search_zero_loss(
    session: &zenoh::Session,
    pubs: &[Publisher<'static>],
    payloads: &Payloads,
    trial_s: f64,
    start_rate: f64,
    (mut next_batch, mut accepted_before): (u64, u64),
) -> f64 {
    let (batch, thrusters) = (payloads.batch, payloads.ids.len());
    let mut best = 0.0f64;
    let mut worst_fail = f64::INFINITY;
    let mut rate;
    // First as fast as the transport takes it, like the raw baseline: if
    // nothing is lost, the service is transport-bound and that is the figure.
    {
        let rounds = ((UNPACED_SAMPLES_PER_S * trial_s) / (batch * thrusters) as f64)
            .ceil()
            .max(1.0) as u64;
        let msgs = payloads.rounds(next_batch, rounds);
        next_batch += rounds;
        let sent = (msgs.len() * batch) as u64;
        let wall = blast(pubs, msgs, None).await;
        let total = wait_accepted(session, accepted_before + sent, Duration::from_secs(5)).await;
        let ok = total >= accepted_before + sent;
        let achieved = sent as f64 / wall;
        accepted_before = total;
        eprintln!(
            "  service B={batch:>3} K={thrusters:>5}: unpaced, achieved {achieved:>10.0}/s {}",
            if ok { "zero loss" } else { "LOSS" }
        );
        if ok {
            return achieved;
        }
        rate = start_rate.min(achieved);
    }
    for _ in 0..9 {
        let rounds = ((rate * trial_s) / (batch * thrusters) as f64)
            .ceil()
            .max(1.0) as u64;
        let msgs = payloads.rounds(next_batch, rounds);
        next_batch += rounds;
        let sent = (msgs.len() * batch) as u64;
        let rate_msgs = rate / batch as f64;
        let wall = blast(pubs, msgs, Some(rate_msgs)).await;
        let achieved = sent as f64 / wall;
        let total = wait_accepted(session, accepted_before + sent, Duration::from_secs(3)).await;
        let ok = total >= accepted_before + sent;
        accepted_before = total;
        eprintln!(
            "  service B={batch:>3} K={thrusters:>5}: target {rate:>10.0}/s achieved {achieved:>10.0}/s {}",
            if ok { "zero loss" } else { "LOSS" }
        );
        if ok && achieved >= 0.9 * rate {
            best = best.max(achieved);
            rate = if worst_fail.is_finite() {
                (rate + worst_fail) / 2.0
            } else {
                rate * 2.0
            };
        } else if ok {
            // The publisher could not go faster: the transport is the limit.
            best = best.max(achieved);
            break;
        } else {
            worst_fail = worst_fail.min(rate);
            rate = (best.max(rate / 4.0) + rate) / 2.0;
        }
        if worst_fail.is_finite() && (worst_fail - best) / worst_fail < 0.1 {
            break;
        }
    }
    best
}

/// Highest rate the service takes with zero loss, the service under
/// `SCHED_FIFO` `realtime_priority` (0: normal scheduling).
pub(super) async fn service_capacity(
    batch: usize,
    thrusters: usize,
    trial_s: f64,
    start_rate: f64,
    realtime_priority: u8,
) -> f64 {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let child = ChildProc::spawn_env(
        &["service", &endpoint],
        &[(REALTIME_ENV, realtime_priority.to_string())],
    );
    let session = zenoh::open(zconfig(None, Some(&endpoint)))
        .await
        .expect("open");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let payloads = Payloads::new(thrusters, batch, "bench-");
    let pubs = publishers(&session, &payloads.keys).await;
    let best = search_zero_loss(&session, &pubs, &payloads, trial_s, start_rate, (0, 0)).await;
    let _ = session.close().await;
    child.finish();
    best
}
