//! Streams below 100 Hz: the shaft's time constant (50 ms on the paper's
//! thruster) is then a few sample intervals, and the load's torque must
//! follow the speed's bent path between samples (module docs of
//! `fleetdiag_fdi::discrete`), or a moving command alone raises alarms.

use fleetdiag_fdi::{BankConfig, FaultKind, ThrusterParams};
use fleetdiag_sim::paper::score_run;
use fleetdiag_sim::scenario::{FaultSpec, Noise};
use fleetdiag_sim::telemetry::{OTHER_THRUSTER, count_alarms, healthy_run};

/// Healthy runs of a minute on the dynamic input (sines, steps, vehicle
/// speed) and the datasheet model: the chord of the load in time gave the
/// paper's thruster 55 alarms at 50 Hz and 80 transitions at 20 Hz.
#[test]
fn a_moving_command_at_50_and_20_hz_raises_no_alarm() {
    for (name, params) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        for rate_hz in [50.0, 20.0] {
            let run = healthy_run(params, rate_hz, 60.0, Noise::LIGHT, 5);
            let count = count_alarms(&run, BankConfig::default().datasheet()).expect("bank");
            println!(
                "{name} at {rate_hz} Hz: {} alarms, worst level {:.2}",
                count.alarms, count.worst_level
            );
            assert!(count.samples > (50.0 * rate_hz) as u64, "{name}: diagnosed");
            assert_eq!(count.alarms, 0, "{name} at {rate_hz} Hz");
        }
    }
}

/// Steps of each kind under the same input at 50 Hz and 20 Hz are isolated
/// as their kind, in one episode, within a second; the torque within 5%
/// RMS. (The resistance episode broke into 10–25 while the current's
/// innovation trend was extrapolated: module docs of `discrete`.)
#[test]
fn faults_at_50_and_20_hz_are_isolated_as_their_kind_in_one_episode() {
    for rate_hz in [50.0, 20.0] {
        for (kind, size) in [
            (FaultKind::Torque, 0.1),
            (FaultKind::Resistance, 0.05),
            (FaultKind::SpeedSensor, 0.3),
        ] {
            let fault = FaultSpec::step(kind, size, 20.0, Some(30.0));
            let mut run = healthy_run(ThrusterParams::PAPER, rate_hz, 34.0, Noise::LIGHT, 31);
            run.faults = vec![fault];
            let (score, _) =
                score_run(&run, &fault, BankConfig::default().datasheet()).expect("bank");
            println!("{kind:?} at {rate_hz} Hz: {score:?}");
            assert_eq!(score.isolated_as, vec![kind], "{kind:?} at {rate_hz} Hz");
            assert_eq!(score.early_events, 0);
            let delay = score.isolation_delay_s.expect("isolated");
            assert!(delay < 1.0, "{kind:?} at {rate_hz} Hz: {delay} s");
            if kind == FaultKind::Torque {
                assert!(score.rms_error_pct < 5.0, "{}", score.rms_error_pct);
            }
        }
    }
}

/// A thruster whose back-EMF torque km kw/Rm is a fifth of its load's slope
/// (the paper's km and kw ×1.9, alone and with J ×0.76 and Rm ×1.2) at
/// 50 Hz on the same healthy input: the current follows the speed's bent
/// path through its back-EMF, so (18) reads it there too (module docs of
/// `fleetdiag_fdi::discrete`). Without it r₂'s test reached 0.47–0.61 of
/// its threshold, where the paper's thruster reaches 0.3.
#[test]
fn a_strong_back_emf_leaves_the_speed_model_at_its_noise_at_50_hz() {
    for (j, rm) in [(1.0, 1.0), (0.76, 1.2)] {
        let params = strong_back_emf(j, rm);
        for seed in [5, 6] {
            let run = healthy_run(params, 50.0, 60.0, Noise::LIGHT, seed);
            let count = count_alarms(&run, BankConfig::default().datasheet()).expect("bank");
            println!(
                "J ×{j}, Rm ×{rm}, seed {seed}: worst level {:.2}",
                count.worst_level
            );
            assert_eq!(count.alarms, 0);
            assert!(
                count.worst_level < 0.4,
                "worst level {:.2}",
                count.worst_level
            );
        }
    }
}

/// The same strong back-EMF with J ×0.76 and Rm ×1.2 at 20 Hz: an interval
/// of 1.5 time constants of the shaft, J/(kv + ∂M/∂ω + km kw/Rm) = 33 ms.
/// The speed's departure from its chord then feeds back on itself through
/// the load and the back-EMF, which shortens it by 3.7%
/// (`kernel::bend_factor`). Without that, 24–36 alarms in a minute; with
/// neither that nor the back-EMF's path, 47.
#[test]
fn an_interval_of_one_and_a_half_shaft_time_constants_raises_no_alarm() {
    let params = strong_back_emf(0.76, 1.2);
    for seed in [5, 6] {
        let run = healthy_run(params, 20.0, 60.0, Noise::LIGHT, seed);
        let count = count_alarms(&run, BankConfig::default().datasheet()).expect("bank");
        println!(
            "seed {seed}: {} alarms, worst level {:.2}",
            count.alarms, count.worst_level
        );
        assert!(count.samples > 50 * 20, "diagnosed");
        assert_eq!(count.alarms, 0, "seed {seed}");
    }
}

/// The paper's thruster with km and kw ×1.9 (a back-EMF torque km kw/Rm a
/// fifth of the load's slope), J and Rm scaled by `j` and `rm`.
fn strong_back_emf(j: f64, rm: f64) -> ThrusterParams {
    let paper = ThrusterParams::PAPER;
    ThrusterParams {
        kw: paper.kw * 1.9,
        km: paper.km * 1.9,
        j: paper.j * j,
        rm: paper.rm * rm,
        ..paper
    }
}
