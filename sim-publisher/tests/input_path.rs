//! A small input path (λ of `observers.input_path = "auto"`) learned by
//! commissioning is kept across the baseline's adoption: it starts the
//! bank's own fit, restarted on the commissioned model, as a prior; and a
//! bank restored on the stored baseline refines the stored λ likewise.

use fleetdiag_fdi::{Bank, BankConfig, BankDesign, DiagnosisState, Sample};
use fleetdiag_sim::plant::{FaultValues, Plant};
use fleetdiag_sim::scenario::{small_mission_input, small_thruster};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// Pieces of an interval over which the plant's input follows its path.
const PIECES: usize = 10;

/// A driver whose input moves a fraction `lambda` of the next sample's
/// change over each interval (the path the bank models, in ten held
/// pieces), on the small thruster under a moving command and vehicle
/// speed at 200 Hz with 5% jitter, 0.5% of samples dropped, sensor noise
/// and quantisation, through `bank`. Calls `sink` with each sample and the
/// bank after it; returns the bank.
fn drive(
    mut bank: Bank,
    lambda: f64,
    seed: u64,
    duration_s: f64,
    mut sink: impl FnMut(&Sample, &Bank),
) -> Bank {
    let params = small_thruster();
    let input = small_mission_input(duration_s, seed);
    let eta = |t: f64| 0.6 * (t / 20.0).min(1.0);
    let mut plant = Plant::at_equilibrium(params, input.at(0.0), 0.0);
    let mut rng = StdRng::seed_from_u64(seed);
    let speed_noise = Normal::new(0.0, 0.005).expect("σ");
    let current_noise = Normal::new(0.0, 0.02).expect("σ");
    let period_s = 5e-3;
    let mut t_s = 0.0;
    while t_s < duration_s {
        let h = period_s * (1.0 + 0.05 * (rng.random::<f64>() * 2.0 - 1.0));
        let (u, u_next) = (input.at(t_s), input.at(t_s + h));
        let sample = Sample {
            t_ns: 1_700_000_000_000_000_000 + (t_s * 1e9).round() as i64,
            input_v: u,
            omega_rad_s: ((plant.omega_rad_s + speed_noise.sample(&mut rng)) * 1e3).round() / 1e3,
            current_a: ((plant.current_a + current_noise.sample(&mut rng)) * 1e3).round() / 1e3,
            eta_m_s: eta(t_s),
        };
        // 0.5% of samples lost on the way (the plant goes on).
        let lost = rng.random::<f64>() < 0.005;
        if !lost && bank.step(&sample).is_ok() {
            sink(&sample, &bank);
        }
        for piece in 0..PIECES {
            let share = (piece as f64 + 0.5) / PIECES as f64;
            let start = t_s + h * piece as f64 / PIECES as f64;
            plant.advance(
                start,
                h / PIECES as f64,
                u + lambda * (u_next - u) * share,
                eta,
                |_| FaultValues::default(),
            );
        }
        t_s += h;
    }
    bank
}

/// λ = 0.08 is below three of the first standard errors the bank's own fit
/// reaches (it is used from 0.05): read alone, that fit took λ to 0 after
/// the adoption, or to 0.2, and the current's model then carried the
/// input path's error until the fit settled. Commissioning's λ now starts
/// the fit as a prior: after the adoption λ stays within 0.04 of the
/// driver's, and no alarm is raised.
#[test]
fn a_small_input_path_learned_by_commissioning_stays_after_the_adoption() {
    let lambda = 0.08;
    for seed in [3, 4] {
        let mut adopted: Option<(f64, f64)> = None;
        let (mut lowest_after, mut highest_after) = (f64::INFINITY, 0.0_f64);
        let mut alarms = Vec::new();
        let mut state = DiagnosisState::Commissioning;
        let fresh = Bank::new(small_thruster(), BankConfig::default()).expect("bank");
        let bank = drive(fresh, lambda, seed, 120.0, |sample, bank| {
            let t_s = (sample.t_ns - 1_700_000_000_000_000_000) as f64 * 1e-9;
            let now = bank.state();
            if state == DiagnosisState::Commissioning && now != state {
                adopted = Some((t_s, bank.input_ramp()));
            }
            if adopted.is_some() {
                lowest_after = lowest_after.min(bank.input_ramp());
                highest_after = highest_after.max(bank.input_ramp());
                if now != state && now != DiagnosisState::Healthy {
                    alarms.push((t_s, now));
                }
            }
            state = now;
        });
        let (at_s, learned) = adopted.expect("commissioned");
        println!(
            "seed {seed}: adopted at {at_s:.1} s with λ {learned:.3}, after it {lowest_after:.3} to {highest_after:.3}"
        );
        assert!((learned - lambda).abs() < 0.03, "seed {seed}: λ {learned}");
        assert!(
            lowest_after > 0.04 && highest_after < 0.12,
            "seed {seed}: λ {lowest_after} to {highest_after}"
        );
        assert!(alarms.is_empty(), "seed {seed}: {alarms:?}");
        // A bank restored on the baseline starts from its λ and refines it
        // once the noise is known (its first warm-up): λ moves, and stays.
        let baseline = bank.baseline().cloned().expect("a baseline");
        let design = BankDesign::new(small_thruster(), BankConfig::default()).expect("design");
        let restored = Bank::with_baseline(design, baseline).expect("restored");
        let stored = restored.input_ramp();
        let (mut lowest, mut highest) = (f64::INFINITY, 0.0_f64);
        let restored = drive(restored, lambda, seed + 10, 30.0, |_, bank| {
            lowest = lowest.min(bank.input_ramp());
            highest = highest.max(bank.input_ramp());
        });
        println!("seed {seed}: restored with λ {stored:.3}, then {lowest:.3} to {highest:.3}");
        assert_ne!(
            restored.input_ramp(),
            stored,
            "seed {seed}: λ never refined"
        );
        assert!(
            lowest > 0.04 && highest < 0.12,
            "seed {seed}: restored λ {lowest} to {highest}"
        );
        assert_eq!(restored.state(), DiagnosisState::Healthy, "seed {seed}");
    }
}
