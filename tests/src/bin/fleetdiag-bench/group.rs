//! `group BATCH THRUSTERS MEMBERS`: a service group's zero-loss capacity
//! and each member's share of the traffic. A router (a router-mode session
//! in this process), MEMBERS `service` children in one group, and the
//! publisher as a client of the router, with a presence token per vehicle
//! (10 vehicles per 1,000 thrusters).

use std::collections::BTreeMap;
use std::time::Duration;

use fleetdiag_proto::keys;

use super::{
    ChildProc, Payloads, accepted_total, blast, publishers, search_start, search_zero_loss,
};

/// The `service` child joins the group named here.
pub(super) const GROUP_ENV: &str = "FLEETDIAG_BENCH_GROUP";
/// The `service` child's instance id in the group.
pub(super) const INSTANCE_ENV: &str = "FLEETDIAG_BENCH_INSTANCE";

/// What one group run measured.
#[derive(Debug)]
pub(super) struct GroupRun {
    /// Highest rate with zero loss, samples/s, the whole group.
    pub(super) samples_per_s: f64,
    /// Fraction of the accepted samples each member took, by instance.
    pub(super) shares: BTreeMap<String, f64>,
    /// CPU per accepted sample during the search, ns: all members together.
    pub(super) members_cpu_ns: f64,
    /// The same for this process: the publisher and the router.
    pub(super) publisher_and_router_cpu_ns: f64,
    /// Encoded measurement bytes per sample at this batch size.
    pub(super) bytes_per_sample: f64,
}

/// User + system CPU time of a process so far, s (0 if unreadable).
fn cpu_s(pid: u32) -> f64 {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return 0.0;
    };
    // Fields after the command's closing parenthesis: utime and stime are
    // the 12th and 13th, in clock ticks (100 per second on Linux).
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

pub(super) async fn group_capacity(batch: usize, thrusters: usize, members: usize) -> GroupRun {
    let endpoint = format!("tcp/127.0.0.1:{}", super::free_port());
    let router = zenoh::open(
        fleetdiag::link::Link::loopback("router", Some(&endpoint), None)
            .zenoh_config()
            .expect("router config"),
    )
    .await
    .expect("router");
    let children: Vec<ChildProc> = (0..members)
        .map(|i| {
            ChildProc::spawn_env(
                &["service", &endpoint],
                &[
                    (GROUP_ENV, "bench".to_string()),
                    (INSTANCE_ENV, format!("member-{i}")),
                ],
            )
        })
        .collect();
    let session = zenoh::open(
        fleetdiag::link::Link::loopback("client", None, Some(&endpoint))
            .zenoh_config()
            .expect("client config"),
    )
    .await
    .expect("publisher session");
    let payloads = Payloads::new(thrusters, batch, "bench-");
    let tokens = presence_tokens(&session, &payloads).await;
    let pubs = publishers(&session, &payloads.keys).await;
    let (next_batch, accepted) = warm_up(&session, &pubs, &payloads, thrusters * batch).await;
    let pids: Vec<u32> = children.iter().map(|c| c.child.id()).collect();
    let members_cpu = || pids.iter().map(|p| cpu_s(*p)).sum::<f64>();
    let (members_before, own_before) = (members_cpu(), cpu_s(std::process::id()));
    let samples_per_s = search_zero_loss(
        &session,
        &pubs,
        &payloads,
        2.0,
        search_start(batch),
        (next_batch, accepted),
    )
    .await;
    let (members_after, own_after) = (members_cpu(), cpu_s(std::process::id()));
    let searched = (accepted_total(&session).await.saturating_sub(accepted)).max(1) as f64;
    let members_cpu_ns = (members_after - members_before) * 1e9 / searched;
    let publisher_and_router_cpu_ns = (own_after - own_before) * 1e9 / searched;
    let shares = member_shares(&session).await;
    drop(tokens);
    let _ = session.close().await;
    for c in children {
        c.finish();
    }
    let _ = router.close().await;
    GroupRun {
        samples_per_s,
        shares,
        members_cpu_ns,
        publisher_and_router_cpu_ns,
        bytes_per_sample: payloads.encode(0, 0).len() as f64 / batch as f64,
    }
}

/// A presence token for every vehicle of the payloads (the members start
/// their banks online).
async fn presence_tokens(
    session: &zenoh::Session,
    payloads: &Payloads,
) -> Vec<zenoh::liveliness::LivelinessToken> {
    let vehicles: std::collections::BTreeSet<&str> =
        payloads.ids.iter().map(|i| i.vehicle.as_str()).collect();
    let mut tokens = Vec::new();
    for v in vehicles {
        let key = keys::online_key(v).expect("vehicle id");
        tokens.push(
            session
                .liveliness()
                .declare_token(key)
                .await
                .expect("presence token"),
        );
    }
    tokens
}

/// Warm-up rounds until every thruster's batches are accepted (the members
/// have seen each other and the vehicles, and subscribed): the next batch
/// number and the samples accepted so far.
async fn warm_up(
    session: &zenoh::Session,
    pubs: &[zenoh::pubsub::Publisher<'static>],
    payloads: &Payloads,
    samples_per_round: usize,
) -> (u64, u64) {
    let mut next_batch = 0u64;
    let mut accepted = 0;
    for _ in 0..50 {
        blast(pubs, payloads.rounds(next_batch, 1), None).await;
        next_batch += 1;
        tokio::time::sleep(Duration::from_millis(200)).await;
        let now = accepted_total(session).await;
        let settled = now == accepted + samples_per_round as u64 && now > 0;
        accepted = now;
        if settled {
            break;
        }
    }
    (next_batch, accepted)
}

/// Each member's share of the samples accepted, from their statuses.
async fn member_shares(session: &zenoh::Session) -> BTreeMap<String, f64> {
    let mut by_member: BTreeMap<String, f64> = BTreeMap::new();
    for s in fleetdiag::watch::query_status(session, keys::ALL_STATUS)
        .await
        .unwrap_or_default()
    {
        *by_member.entry(s.instance_id).or_default() += s.samples_accepted as f64;
    }
    let total: f64 = by_member.values().sum();
    by_member
        .into_iter()
        .map(|(m, n)| (m, n / total.max(1.0)))
        .collect()
}
