use fleetdiag_fdi::{Bank, BankConfig, DiagnosisState, ThrusterParams};
use fleetdiag_sim::scenario::Noise;
use fleetdiag_sim::telemetry::{OTHER_THRUSTER, healthy_run};
#[test]
fn zz_mis() {
    let ten = Noise {
        speed_rad_s: 0.02,
        current_a: 0.1,
        ..Noise::LIGHT
    };
    let mut total = (0, 0, 0);
    for (pn, p) in [("paper", ThrusterParams::PAPER), ("other", OTHER_THRUSTER)] {
        // the plant: load shape and friction off the datasheet, J and Rm 5% high
        let mut plant = p;
        let var = std::env::var("VAR").unwrap_or_default();
        if var.contains('1') {
            let f: f64 = std::env::var("F")
                .map(|v| v.parse().unwrap())
                .unwrap_or(1.1);
            plant.k[0] *= f;
        }
        if var.contains('2') {
            plant.k[1] *= 0.8;
            plant.k[3] *= 1.2;
        }
        if var.contains('v') {
            plant.kv *= 1.3;
        }
        plant.j *= 1.05;
        plant.rm *= 1.05;
        for (nn, n) in [("light", Noise::LIGHT), ("ten", ten)] {
            for rate in [1000.0, 100.0] {
                for seed in 0..2u64 {
                    let mut run = healthy_run(plant, rate, 90.0, n, 800 + seed);
                    run.params = plant;
                    let mut bank = Bank::new(p, BankConfig::default()).unwrap();
                    let mut end = None;
                    let mut al = Vec::new();
                    run.simulate(|rec| {
                        let Ok(out) = bank.step(&rec.sample) else {
                            return;
                        };
                        if let Some(t) = out.transition {
                            if t.from == DiagnosisState::Commissioning {
                                end = Some((rec.t_s, bank.baseline().unwrap().ended_by_change));
                            }
                            if (t.from == DiagnosisState::Healthy
                                || t.from == DiagnosisState::Cleared)
                                && t.to != DiagnosisState::Commissioning
                            {
                                al.push(format!("{:.1}", rec.t_s));
                            }
                        }
                    });
                    total.0 += 1;
                    if end.is_some_and(|e| e.1) {
                        total.1 += 1;
                    }
                    total.2 += al.len();
                    println!(
                        "{pn} {nn} {rate} {seed}: end {end:.2?} alarms {} {:?}",
                        al.len(),
                        &al[..al.len().min(4)]
                    );
                }
            }
        }
    }
    println!("TOTAL runs/cuts/alarms {total:?}");
}
