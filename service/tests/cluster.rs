//! Issue 21: several instances share a fleet. A router, three `fleetdiag
//! run` processes in one group (each with its store file), a simulated
//! fleet of 30 vehicles × 4 thrusters with faults of every kind and light
//! noise, paced in real time, and a consumer following every event. One
//! instance is killed (SIGKILL) during active faults and restarted, a
//! fourth joins, one is stopped (SIGTERM); at every step each vehicle has
//! exactly one owner, and at the end every thruster's event stream is one
//! gapless sequence without a duplicate, which history serves once.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fleetdiag::proto::keys::{self, ThrusterId};
use fleetdiag::proto::{codec, v1};
use fleetdiag_fdi::FaultKind;
use fleetdiag_proto::convert::is_active_state;
use fleetdiag_sim::publish::{Pacing, SimThruster, publish_fleet_with};
use fleetdiag_sim::scenario::{FaultSpec, Noise, ThrusterRun};
use fleetdiag_testkit::partition::Partition;
use fleetdiag_testkit::process::{Process, metric};
use fleetdiag_testkit::{collect, loopback, poll_until_async, router, snapshot};

const EPOCH_NS: i64 = 1_800_000_000_000_000_000;
const GROUP: &str = "fleet-a";
/// `vehicles` vehicles with unrelated ids, four thrusters each: a torque, a
/// resistance and a speed-sensor fault, one healthy, staggered; half of the
/// faults end at `ends[0]` s, the rest at `ends[1]`; the paper's thruster
/// on half the vehicles and a smaller one on the rest; `run_s` s long.
fn fleet(vehicles: u64, run_s: f64, ends: [f64; 2]) -> Vec<SimThruster> {
    let mut out = Vec::new();
    for i in 0..vehicles {
        let vehicle = format!(
            "{}-{}",
            ["auv", "rov", "glider"][i as usize % 3],
            (i * 7919) % 1000
        );
        for j in 0..4u64 {
            let start_s = 4.0 + 0.13 * i as f64 + 0.4 * j as f64;
            // Half the faults end while the cluster changes, half at the end.
            let end_s = Some(ends[((i + j) % 2) as usize]);
            let fault = |kind, magnitude| FaultSpec::step(kind, magnitude, start_s, end_s);
            let faults = match (i + j) % 4 {
                0 => vec![fault(FaultKind::Torque, 0.25)],
                1 => vec![fault(FaultKind::Resistance, 0.15)],
                2 => vec![fault(FaultKind::SpeedSensor, 0.4)],
                _ => vec![],
            };
            let mut run = ThrusterRun::paper(faults, 1000.0);
            if i % 2 == 1 {
                run.params = fleetdiag_sim::scenario::small_thruster();
            }
            run.noise = Noise::LIGHT;
            run.seed = i * 16 + j;
            run.epoch_ns = EPOCH_NS;
            run.duration_s = run_s;
            out.push(SimThruster {
                id: ThrusterId::new(&vehicle, &format!("t{j}")).expect("id"),
                run,
            });
        }
    }
    out
}

/// `fleet`'s gateway, a client of `router`, publishing in real time (its
/// presence tokens declared for the run); the task and when it started.
async fn publish_in_real_time(
    router: &str,
    fleet: &[SimThruster],
) -> (
    tokio::task::JoinHandle<fleetdiag_sim::publish::PublishReport>,
    Instant,
) {
    let config = loopback::config("client", None, Some(router)).expect("config");
    let gateway = zenoh::open(config).await.expect("gateway");
    let fleet = fleet.to_vec();
    let started = Instant::now();
    let sim = tokio::spawn(async move {
        publish_fleet_with(&gateway, &fleet, 100, Pacing::Speedup(1.0), false, |_| {})
            .await
            .expect("published")
    });
    (sim, started)
}

/// One member's config and store, started as a process.
struct Member {
    name: &'static str,
    config: PathBuf,
    metrics: String,
    process: Option<Process>,
}

impl Member {
    fn new(dir: &Path, name: &'static str, router: &str) -> Self {
        let metrics = format!("127.0.0.1:{}", loopback::free_port().expect("port"));
        let config = dir.join(format!("{name}.toml"));
        std::fs::write(
            &config,
            format!(
                "[zenoh]\nmode = \"client\"\nconnect = [\"{router}\"]\n\n\
                 [service]\ninstance_id = \"{name}\"\nworkers = 1\nmetrics_addr = \"{metrics}\"\n\
                 idle_timeout_s = 30.0\n\n\
                 [store]\npath = \"{name}.redb\"\nrestore_confirm_s = 0.5\n\n\
                 [cluster]\ngroup = \"{GROUP}\"\nlease_s = 2.0\n\n\
                 [commissioning]\ncommission = \"off\"\n"
            ),
        )
        .expect("write config");
        Self {
            name,
            config,
            metrics,
            process: None,
        }
    }

    fn start(&mut self) {
        // Logs at info into a file per member (kept with the test's files).
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.config.with_extension("log"))
            .expect("log file");
        self.process = Some(Process::spawn(
            std::process::Command::new(env!("CARGO_BIN_EXE_fleetdiag"))
                .args(["run", "--config", self.config.to_str().expect("utf-8")])
                .env("RUST_LOG", "info,zenoh=warn")
                .env("NO_COLOR", "1")
                .stdout(std::process::Stdio::null())
                .stderr(log),
            "fleetdiag run",
        ));
    }

    fn kill(&mut self) {
        if let Some(mut p) = self.process.take() {
            p.kill();
        }
    }

    fn terminate(&mut self) {
        if let Some(mut p) = self.process.take() {
            let pid = p.pid().to_string();
            let sent = std::process::Command::new("kill")
                .args(["-TERM", &pid])
                .status()
                .expect("kill -TERM");
            assert!(sent.success());
            let status = p.wait(Duration::from_secs(20));
            assert!(status.success(), "{} exited with {status}", self.name);
        }
    }

    fn received_bytes(&self) -> f64 {
        metric(&self.metrics, "fleetdiag_received_bytes_total")
    }
}

/// What a consumer sees of the group: members, statuses, owners, streams.
#[path = "cluster/observe.rs"]
mod observe;
use observe::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_group_shares_the_fleet_and_survives_kill_restart_join_and_stop() {
    fleetdiag_testkit::logs_from_env();
    let dir = tempfile::tempdir().expect("dir");
    let _logs = LogsOnPanic(dir.path().to_path_buf());
    let router_ep = format!("tcp/127.0.0.1:{}", loopback::free_port().expect("port"));
    let _router = router(&router_ep, None).await;
    let client = |ep: &str| loopback::config("client", None, Some(ep)).expect("config");
    let consumer = zenoh::open(client(&router_ep)).await.expect("consumer");
    let (_events_sub, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;

    let mut a = Member::new(dir.path(), "svc-a", &router_ep);
    let mut b = Member::new(dir.path(), "svc-b", &router_ep);
    let mut c = Member::new(dir.path(), "svc-c", &router_ep);
    let mut d = Member::new(dir.path(), "svc-d", &router_ep);
    a.start();
    b.start();
    c.start();
    wait_members(&consumer, &["svc-a", "svc-b", "svc-c"]).await;

    let fleet = fleet(30, 75.0, [32.0, 60.0]);
    let (sim, started) = publish_in_real_time(&router_ep, &fleet).await;
    let sim_s = || started.elapsed().as_secs_f64();

    // Three members: every vehicle owned by exactly one, shares even.
    let three = owners(
        &consumer,
        &fleet,
        &["svc-a", "svc-b", "svc-c"],
        Duration::from_secs(20),
    )
    .await
    .expect("every vehicle owned by exactly one of three");
    assert_even_shares([&a, &b, &c], &three).await;

    // Faults active: kill -9 one member.
    poll_until_async(Duration::from_secs(30), || async {
        (sim_s() > 14.0
            && active_faults_listed(&fleet, &statuses(&consumer).await, sim_s(), 1.5).is_ok())
        .then_some(())
    })
    .await
    .expect("active faults listed before the kill");
    kill_and_take_over(&consumer, &fleet, &mut b, &three, started).await;

    // Restarted on its store: it takes its share back by handovers.
    b.start();
    wait_members(&consumer, &["svc-a", "svc-b", "svc-c"]).await;
    let back = owners(
        &consumer,
        &fleet,
        &["svc-a", "svc-b", "svc-c"],
        Duration::from_secs(15),
    )
    .await
    .expect("every vehicle owned by one of three after the restart");
    assert_eq!(
        back, three,
        "the restarted member's share is not the one it had"
    );

    // A fourth joins: only vehicles moving to it, and few others, move.
    let four = join_fourth(&consumer, &fleet, &mut d, &three, started).await;

    // One stops gracefully.
    stop_one(&consumer, &fleet, &mut a, &four, started).await;

    // The run ends: its gateway's presence goes, the statuses say offline.
    let report = tokio::time::timeout(Duration::from_secs(120), sim)
        .await
        .expect("the run ends")
        .expect("the publisher task");
    assert!(report.batches > 0);
    poll_until_async(Duration::from_secs(10), || async {
        let st = statuses(&consumer).await;
        (st.len() == fleet.len() && st.values().all(|(_, s)| s.vehicle_offline)).then_some(())
    })
    .await
    .expect("every thruster reported offline once its gateway left");

    let faulty_with_events = assert_one_gapless_stream_each(&consumer, &fleet, &events).await;
    assert!(
        faulty_with_events >= 80,
        "only {faulty_with_events} faulty thrusters had events"
    );
    c.kill();
    b.kill();
    d.kill();
}

/// The three members' shares of the measurement bytes over 3 s are even
/// (each 25–42%).
async fn assert_even_shares(members: [&Member; 3], three: &BTreeMap<String, String>) {
    let bytes = || members.map(|m| m.received_bytes());
    let first = bytes();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let share: Vec<f64> = bytes()
        .iter()
        .zip(&first)
        .map(|(now, then)| now - then)
        .collect();
    let total: f64 = share.iter().sum();
    eprintln!(
        "three members: vehicles owned {:?}, measurement bytes received {share:?}",
        members.map(|m| count_owned(three, m.name))
    );
    assert!(total > 0.0, "no measurement bytes received: {share:?}");
    for (m, s) in members.iter().zip(&share) {
        let fraction = s / total;
        assert!(
            (0.25..=0.4167).contains(&fraction),
            "{} received {fraction:.3} of the bytes ({share:?}); owns {}",
            m.name,
            count_owned(three, m.name)
        );
    }
}

/// kill -9 of `b` while faults are active: the others take its vehicles
/// over and list the active faults again within 5 s.
async fn kill_and_take_over(
    consumer: &zenoh::Session,
    fleet: &[SimThruster],
    b: &mut Member,
    three: &BTreeMap<String, String>,
    started: Instant,
) {
    let sim_s = || started.elapsed().as_secs_f64();
    let b_vehicles: Vec<String> = three
        .iter()
        .filter(|(_, o)| *o == "svc-b")
        .map(|(v, _)| v.clone())
        .collect();
    assert!(!b_vehicles.is_empty());
    let killed_at = Instant::now();
    b.kill();
    let after_kill = owners(
        consumer,
        fleet,
        &["svc-a", "svc-c"],
        Duration::from_secs(10),
    )
    .await
    .expect("the killed member's vehicles taken over");
    let taken_over_s = killed_at.elapsed().as_secs_f64();
    let listed = poll_until_async(Duration::from_secs(10), || async {
        active_faults_listed(fleet, &statuses(consumer).await, sim_s(), 1.5).ok()
    })
    .await;
    let relisted_s = killed_at.elapsed().as_secs_f64();
    assert!(listed.is_some(), "active faults not listed after the kill");
    eprintln!(
        "kill -9: vehicles taken over after {taken_over_s:.2} s, active faults listed after {relisted_s:.2} s"
    );
    assert!(taken_over_s <= 5.0, "takeover took {taken_over_s:.2} s");
    assert!(
        relisted_s <= 5.0,
        "active faults re-listed after {relisted_s:.2} s"
    );
    assert!(b_vehicles.iter().all(|v| after_kill[v] != "svc-b"));
}

/// A fourth member, `d`, joins: it takes 7–8 of the 30 vehicles, and few
/// others move. Returns the owners after the join.
async fn join_fourth(
    consumer: &zenoh::Session,
    fleet: &[SimThruster],
    d: &mut Member,
    three: &BTreeMap<String, String>,
    started: Instant,
) -> BTreeMap<String, String> {
    d.start();
    wait_members(consumer, &["svc-a", "svc-b", "svc-c", "svc-d"]).await;
    let four = owners(
        consumer,
        fleet,
        &["svc-a", "svc-b", "svc-c", "svc-d"],
        Duration::from_secs(15),
    )
    .await
    .expect("every vehicle owned by one of four");
    let to_d = count_owned(&four, "svc-d");
    let moved_on_join = moved(three, &four);
    eprintln!(
        "join: {} vehicles moved, {to_d} of them to the new member",
        moved_on_join.len()
    );
    assert!((7..=8).contains(&to_d), "svc-d owns {to_d} of 30");
    assert!(
        moved_on_join.len() <= to_d + to_d / 2 + 1,
        "{} vehicles moved for {to_d} to the new member",
        moved_on_join.len()
    );
    active_faults_listed(
        fleet,
        &statuses(consumer).await,
        started.elapsed().as_secs_f64(),
        1.5,
    )
    .expect("listed after the join");

    four
}

/// `a` stops gracefully: only about its own vehicles move.
async fn stop_one(
    consumer: &zenoh::Session,
    fleet: &[SimThruster],
    a: &mut Member,
    four: &BTreeMap<String, String>,
    started: Instant,
) {
    a.terminate();
    wait_members(consumer, &["svc-b", "svc-c", "svc-d"]).await;
    let after_stop = owners(
        consumer,
        fleet,
        &["svc-b", "svc-c", "svc-d"],
        Duration::from_secs(15),
    )
    .await
    .expect("every vehicle owned by one of three after the stop");
    let moved_on_stop = moved(four, &after_stop);
    let a_had = count_owned(four, "svc-a");
    eprintln!(
        "stop: {} vehicles moved, {a_had} of them the stopped member's",
        moved_on_stop.len()
    );
    assert!(
        moved_on_stop.len() <= a_had + a_had / 2 + 1,
        "{} vehicles moved for the {a_had} of the stopped member",
        moved_on_stop.len()
    );
    active_faults_listed(
        fleet,
        &statuses(consumer).await,
        started.elapsed().as_secs_f64(),
        1.5,
    )
    .expect("listed after the stop");
}

/// Two members on two routers, the vehicles' gateway and the consumer on
/// the first; the link between the routers is cut for 10 s and healed.
/// While cut, the first member diagnoses every vehicle from its replicas;
/// healed, the vehicles go back by handovers, and every thruster's stream
/// stays one gapless sequence without a duplicate.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_partitioned_group_heals_into_one_owner_per_vehicle_and_gapless_streams() {
    fleetdiag_testkit::logs_from_env();
    let dir = tempfile::tempdir().expect("dir");
    let _logs = LogsOnPanic(dir.path().to_path_buf());
    let r1 = format!("tcp/127.0.0.1:{}", loopback::free_port().expect("port"));
    let _router_1 = router(&r1, None).await;
    let relay = Partition::relay(r1.trim_start_matches("tcp/")).await;
    let r2 = format!("tcp/127.0.0.1:{}", loopback::free_port().expect("port"));
    let _router_2 = router(&r2, Some(&relay.endpoint())).await;
    let client = |ep: &str| loopback::config("client", None, Some(ep)).expect("config");
    let consumer = zenoh::open(client(&r1)).await.expect("consumer");
    let (_events_sub, events) = collect(&consumer, keys::ALL_EVENTS, codec::decode_event).await;
    let mut a = Member::new(dir.path(), "svc-a", &r1);
    let mut b = Member::new(dir.path(), "svc-b", &r2);
    a.start();
    b.start();
    wait_members(&consumer, &["svc-a", "svc-b"]).await;

    let fleet = fleet(12, 45.0, [18.0, 38.0]);
    let (sim, started) = publish_in_real_time(&r1, &fleet).await;
    let sim_s = || started.elapsed().as_secs_f64();
    let two = owners(
        &consumer,
        &fleet,
        &["svc-a", "svc-b"],
        Duration::from_secs(20),
    )
    .await
    .expect("every vehicle owned by exactly one of two");
    assert!(count_owned(&two, "svc-b") > 0);
    poll_until_async(Duration::from_secs(30), || async {
        (sim_s() > 10.0
            && active_faults_listed(&fleet, &statuses(&consumer).await, sim_s(), 1.5).is_ok())
        .then_some(())
    })
    .await
    .expect("active faults listed before the partition");

    relay.cut();
    wait_members(&consumer, &["svc-a"]).await;
    owners(&consumer, &fleet, &["svc-a"], Duration::from_secs(10))
        .await
        .expect("the first side's member took every vehicle it sees");
    let cut_until = sim_s() + 10.0;
    poll_until_async(Duration::from_secs(20), || async {
        let st = statuses(&consumer).await;
        (sim_s() > cut_until && active_faults_listed(&fleet, &st, sim_s(), 1.5).is_ok())
            .then_some(())
    })
    .await
    .expect("active faults listed during the partition");

    relay.heal();
    wait_members(&consumer, &["svc-a", "svc-b"]).await;
    let healed = owners(
        &consumer,
        &fleet,
        &["svc-a", "svc-b"],
        Duration::from_secs(15),
    )
    .await
    .expect("every vehicle owned by exactly one of two after the heal");
    assert_eq!(healed, two, "the healed group's owners");

    tokio::time::timeout(Duration::from_secs(90), sim)
        .await
        .expect("the run ends")
        .expect("the publisher task");
    let faulty_with_events = assert_one_gapless_stream_each(&consumer, &fleet, &events).await;
    assert!(
        faulty_with_events >= 30,
        "only {faulty_with_events} faulty thrusters had events"
    );
    a.kill();
    b.kill();
}
