//! Deterministic noise for the unit tests of the statistics.

/// A deterministic standard-normal sequence (Box–Muller on an LCG).
pub fn normals(seed: u64) -> impl Iterator<Item = f64> {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
    let mut uniform = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    std::iter::from_fn(move || {
        let (a, b) = (uniform(), uniform());
        Some((-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos())
    })
}
