use super::*;

use crate::test_noise::normals;

/// A bank holds six: the flag's side and block count sit beside the
/// enum's tag.
#[test]
fn a_cusum_is_seven_words() {
    assert_eq!(std::mem::size_of::<Cusum>(), 56);
}

#[test]
fn threshold_solves_siegmund() {
    for (k, arl) in [(0.5, 1e4), (0.1, 1e8), (2.0, 1e9), (1e-3, 1e6)] {
        let h = cusum_threshold(k, arl);
        let b = h + OVERSHOOT;
        let y = 2.0 * k * b;
        let approx = ((y.exp() - 1.0 - y) / (2.0 * k * k)).max(1.0);
        assert!(
            (approx / arl - 1.0).abs() < 1e-6 || h == 0.5,
            "k {k} arl {arl}: h {h} gives {approx}"
        );
    }
    // From a nearby solution, above or below the root, the same root.
    for (k, arl) in [(0.5, 1e4), (0.1, 1e8), (2.0, 1e9), (3.7, 2.9e6)] {
        let (h, y) = threshold_solution(k, arl, 0.0);
        for near in [y * 0.7, y * 0.97, y, y * 1.03, y * 1.6] {
            let (warm, _) = threshold_solution(k, arl, near);
            assert!(
                (warm / h - 1.0).abs() < 1e-12,
                "k {k} arl {arl} from {near}"
            );
        }
    }
    // Larger run lengths need larger thresholds.
    assert!(cusum_threshold(0.5, 1e8) > cusum_threshold(0.5, 1e4));
}

/// The measured run length of a two-sided CUSUM on white noise is of
/// the order Siegmund's approximation promises: half the one-sided run
/// length, since either side can alarm.
#[test]
fn run_length_on_white_noise_is_about_the_target() {
    let (k, arl) = (0.5, 2000.0);
    let mut runs = Vec::new();
    let mut noise = normals(3);
    for _ in 0..200 {
        let mut c = Cusum::default();
        let mut n = 0u32;
        loop {
            n += 1;
            let s = noise.next().unwrap_or(0.0);
            if c.update(s, k, 1.0, arl) || n > 200_000 {
                break;
            }
        }
        runs.push(f64::from(n));
    }
    let mean = runs.iter().sum::<f64>() / runs.len() as f64;
    assert!(
        (0.25 * arl..=1.5 * arl).contains(&mean),
        "mean run length {mean} for a target of {arl}"
    );
}

#[test]
fn a_shift_is_detected_in_about_the_promised_delay_and_released() {
    let (k, arl) = (0.5, 1e8);
    let mut c = Cusum::default();
    let mut noise = normals(9);
    for _ in 0..1000 {
        assert!(!c.update(noise.next().unwrap_or(0.0), k, 1.0, arl));
    }
    let shift = 2.0;
    let mut delay = 0;
    while !c.update(shift + noise.next().unwrap_or(0.0), k, 1.0, arl) {
        delay += 1;
        assert!(delay < 200, "not detected");
    }
    let expected = (c.threshold + OVERSHOOT) / (shift - k);
    assert!(
        f64::from(delay) < 2.0 * expected,
        "{delay} against {expected}"
    );
    // The mirror test releases a shift of 2σ about as fast as a shift
    // of 2σ is detected.
    for _ in 0..1000 {
        c.update(shift + noise.next().unwrap_or(0.0), k, 1.0, arl);
    }
    assert!(
        c.release_level() < 0.5,
        "a steady shift is not being released"
    );
    let mut release = 0;
    let mut level = 0.0;
    while c.update(noise.next().unwrap_or(0.0), k, 1.0, arl) {
        release += 1;
        assert!(release < 200, "not released");
        level = c.release_level();
        assert!((0.0..1.0).contains(&level), "release level {level}");
    }
    assert!(level > 0.3, "the level rose towards its release: {level}");
    assert_eq!(c.release_level(), 0.0, "released");
    let reference = 0.5 * shift;
    let expected = (cusum_threshold(reference, arl) + OVERSHOOT) / reference;
    assert!(
        f64::from(release) <= 2.0 * expected,
        "{release} against {expected}"
    );
}

#[test]
fn noise_from_differences_ignores_a_steady_offset_and_a_step() {
    let mut n = NoiseEstimate::default();
    let mut noise = normals(5);
    for i in 0..2000 {
        let offset = if i < 1000 { 3.0 } else { 50.0 };
        n.push(
            offset + 0.2 * noise.next().unwrap_or(0.0),
            0.01,
            1.0 / 500.0,
            i < 100,
        );
    }
    let sigma = n.sigma(0.01);
    assert!((sigma / 0.2 - 1.0).abs() < 0.15, "σ {sigma}");
}

/// A carried estimate stands in at its upper bound while the fresh one
/// has under a third of its warm-up, then the larger of the two, and
/// leaves the fresh one alone once dropped.
#[test]
fn a_carried_estimate_stands_in_until_the_fresh_one_is_established() {
    let mut noise = normals(7);
    let mut old = NoiseEstimate::default();
    for i in 0..500 {
        old.push(
            0.3 * noise.next().unwrap_or(0.0),
            0.01,
            1.0 / 500.0,
            i < 100,
        );
    }
    let old_bound = old.sigma_bound(0.01, 500.0);
    let mut fresh = old.carried(500.0);
    assert!(fresh.has_prior() && fresh.has_terms(MIN_WARMUP_BLOCKS));
    assert!(!fresh.established());
    assert_eq!(fresh.sigma_bound(0.01, 500.0), old_bound);
    // Fresh data with a tenth of the noise: the prior stays the floor
    // (the first block has no difference).
    for _ in 0..=MIN_WARMUP_BLOCKS {
        fresh.push(0.03 * noise.next().unwrap_or(0.0), 0.01, 1.0 / 500.0, true);
    }
    assert!(fresh.established());
    assert_eq!(fresh.sigma_bound(0.01, 500.0), old_bound);
    // Fresh data with ten times the noise: the fresh estimate rules.
    let mut louder = old.carried(500.0);
    for _ in 0..=MIN_WARMUP_BLOCKS / 3 {
        louder.push(3.0 * noise.next().unwrap_or(0.0), 0.01, 1.0 / 500.0, true);
    }
    assert!(louder.sigma_bound(0.01, 500.0) > 3.0 * old_bound);
    fresh.drop_prior();
    assert!(!fresh.has_prior());
    let sigma = fresh.sigma(0.01);
    assert!((sigma / 0.03 - 1.0).abs() < 0.5, "σ {sigma}");
}
