use fleetdiag_fdi::{Bank, BankConfig, FaultKind};
use fleetdiag_sim::scenario::{FaultShape, FaultSpec, Noise, ThrusterRun};
use fleetdiag_sim::telemetry::OTHER_THRUSTER;
fn main() {
    let kind = match std::env::args().nth(1).as_deref() {
        Some("s") => FaultKind::SpeedSensor,
        _ => FaultKind::Torque,
    };
    let fault = FaultSpec {
        kind,
        shape: FaultShape::Step,
        magnitude: 0.2,
        start_s: 4.0,
        end_s: Some(9.0),
    };
    let run = ThrusterRun {
        noise: Noise::LIGHT,
        seed: 77,
        params: OTHER_THRUSTER,
        ..ThrusterRun::paper(vec![fault], 1000.0)
    };
    let mut bank = Bank::new(run.params, BankConfig::default()).unwrap();
    run.simulate(|rec| {
        let out = bank.step(&rec.sample).unwrap();
        if let Some(t) = out.transition {
            println!(
                "{:.3} {:?} -> {:?} est {:?}",
                rec.t_s, t.from, t.to, out.estimates
            );
        }
        if rec.t_s > 3.98 && rec.t_s < 4.2 && (rec.t_s * 1000.0).round() as i64 % 10 == 0 {
            println!(
                "  t {:.3} levels {:?} r {:?} T {:.4} w {:.4}",
                rec.t_s,
                out.test_levels,
                out.residuals,
                out.estimates.torque_nm,
                out.estimates.speed_bias_rad_s
            );
        }
    });
}
