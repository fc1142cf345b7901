//! The simulator, the service and the scorer together over real Zenoh.

use fleetdiag_proto::codec;
use fleetdiag_proto::keys;
use fleetdiag_sim::fleet::Scenario;
use fleetdiag_sim::publish::{Pacing, publish_fleet_with};
use fleetdiag_sim::score::{Gate, ScoringRules, score};
use fleetdiag_sim::score_table::table;
use fleetdiag_testkit::{Service, TIMEOUT, collect, snapshot, wait_accepted, wait_events};

async fn run_and_score(scenario: &Scenario, instance: &str) -> fleetdiag_sim::score::ScoreReport {
    let dir = tempfile::tempdir().expect("dir");
    let service = Service::start(
        dir.path(),
        &format!("[service]\ninstance_id = \"{instance}\"\n"),
    )
    .await;
    let scorer = service.peer().await;
    let (_t, truths) = collect(&scorer, keys::ALL_TRUTH, codec::decode_truth).await;
    let (_e, events) = collect(&scorer, keys::ALL_EVENTS, codec::decode_event).await;
    let (_s, estimates) = collect(&scorer, keys::ALL_ESTIMATES, codec::decode_estimate).await;
    let sim = service.peer().await;
    let fleet = scenario.thrusters().expect("fleet");
    let report = tokio::time::timeout(
        TIMEOUT * 4,
        publish_fleet_with(
            &sim,
            &fleet,
            scenario.batch,
            Pacing::MaxRate,
            scenario.fleet.announce_models,
            |_| {},
        ),
    )
    .await
    .expect("published in time")
    .expect("published");
    assert_eq!((report.failed, report.unmatched), (0, 0));
    let statuses = wait_accepted(&scorer, keys::ALL_STATUS, report.samples).await;
    assert_eq!(
        statuses.iter().map(|s| s.samples_accepted).sum::<u64>(),
        report.samples
    );
    wait_events(&events, &statuses).await;
    service.stop().await;
    let r = score(
        &snapshot(&truths),
        &snapshot(&events),
        &snapshot(&estimates),
        ScoringRules::default(),
    );
    println!("{}", table(&r));
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_scenario_on_a_fleet_scores_full_isolation_and_no_false_alarm() {
    let scenario = Scenario::paper(3, 4);
    let r = run_and_score(&scenario, "e2e-sim-paper").await;
    assert_eq!(r.thrusters, 12);
    assert_eq!(r.faults.len(), 3);
    let gate = Gate {
        min_detection: Some(1.0),
        min_isolation: Some(1.0),
        max_false_alarms: Some(0),
        max_error_pct: Some(2.0),
        max_delay_s: Some(0.5),
    };
    assert_eq!(gate.violations(&r), Vec::<String>::new());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_example_scenario_file_scores_full_isolation_and_no_false_alarm() {
    let text = include_str!("../../sim-publisher/scenarios/example.toml");
    let scenario = Scenario::parse(text).expect("example parses");
    let r = run_and_score(&scenario, "e2e-sim-example").await;
    assert_eq!(r.thrusters, 24);
    // One torque, six resistance (auv-2/t*), one intermittent speed sensor.
    assert_eq!(r.faults.len(), 8);
    let gate = Gate {
        min_detection: Some(1.0),
        min_isolation: Some(1.0),
        max_false_alarms: Some(0),
        max_error_pct: Some(5.0),
        ..Gate::default()
    };
    assert_eq!(gate.violations(&r), Vec::<String>::new());
}
