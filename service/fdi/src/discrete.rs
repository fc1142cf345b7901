//! Sampled-data discretisation of the observers.
//!
//! # Why not forward Euler
//!
//! Model (17) contains the measured current multiplied by Rm/Lm = 2500 s⁻¹
//! (an electrical time constant of 0.4 ms), while samples arrive every
//! 0.1–20 ms. Evaluating the right-hand side of (19)–(24) once per sample
//! integrates the current as if it jumped at the sample instants: after a
//! control step the real current settles within 0.4 ms, the Euler sum keeps
//! the whole step for the whole interval, and the difference looks like a
//! fault. At 1 kHz this error is about half of the speed-sensor signature
//! (kw/Lm)·ω̃, and with the injection gains Theorem 1 requires, Euler is not
//! even stable.
//!
//! # What is done instead
//!
//! Every reduced model m of the bank is a scalar equation in its output
//! z = R* y (Section 2, H = I, F* = 0):
//!
//! ```text
//! z' = α z + β(t) + q(t),    α = J* R*ᵀ / |R*|²,
//! β  = (J* − α R*) y + G* u + C* Ψ(y, η),
//! ```
//!
//! where q collects what the nominal model does not explain: q = D* d for an
//! actuator fault and q = −J* D_s d_s for a sensor fault (13)–(14). Over one
//! sample interval [0, h] the variation of constants gives exactly
//!
//! ```text
//! z(h) = e^{αh} z(0) + ∫₀ʰ e^{α(h−s)} (β(s) + q) ds.
//! ```
//!
//! with q held over the interval. The inputs are reconstructed between the
//! samples as follows:
//!
//! * u is held (zero-order hold: the sample at t_k carries the voltage
//!   applied from t_k on);
//! * every measured channel y_j moves from its sample to the next along the
//!   path of its own dynamics y_j' = f_j y_j + c₀ + c₁ s/h, f_j = F_jj
//!   ([`channel_weights`]), with the held forcing c₀ fixed by the next
//!   sample. The drift c₁ collects what is known to ramp over the interval:
//!   the coupling to channels *slower* than this one (F_ji Δy_i for
//!   |F_ii| < |F_jj|: the back-EMF of the slow shaft speed in the current's
//!   row) and the load's chord. A fault's unexplained forcing is not
//!   extrapolated. The faster channel's (a resistance fault's −R̃I/Lm)
//!   jumps with the current at every sample instead of ramping, and a
//!   sampled moving command makes those jumps agree in sign from one
//!   interval to the next, which a trend through a minmod limiter
//!   extrapolates (at 50 Hz that flickered r₂ during a resistance fault).
//!   The slower channel's (a torque that grows) changes by a small part of
//!   itself per interval: its trend, extrapolated so, moved the accuracy
//!   tests' figures in their sixth digit. Faster channels are not a ramp but a jump
//!   that settles within their own time constant, so they stay in the held
//!   forcing. After a control step the current thus settles within 0.4 ms
//!   instead of ramping over the interval, and the shaft speed, whose
//!   forcing follows the settled current, moves almost linearly. One fault's
//!   forcing is known to ramp: while resistance is the isolated kind (before
//!   isolation: the credible one), (18)'s current path also drifts by
//!   −(dR̃/dt) h I/Lm, R̃'s tracked rate. A resistance rising at 0.03 Ω/s
//!   (the paper's shape) otherwise drifts the current between the samples,
//!   and (18) took the settled jumps' difference from that drift for a
//!   torque of ~0.005 N·m at 100 Hz: the paper's scenario went `multiple`
//!   (torque and resistance) for 1.4 s;
//! * Ψ(y, η) follows the speed's path, not a straight line in time. Its
//!   chord ΔΨ s/h is kept (it meets both samples), and its departure from
//!   the chord is the load's slope Ψ_ω = ∂M/∂ω at the interval's middle times
//!   the speed's departure from its own chord. That departure has two
//!   causes: the load's own change, which bends the speed by C_ω ΔΨ over the
//!   interval (the drift c₁ of the speed's channel above), and the current,
//!   which settles after every sample instead of jumping, so the shaft's
//!   torque km I rises over the first electrical time constant
//!   ([`PathIntegrals::settling_weights`]). Below ~100 Hz the shaft's time constant
//!   J/(kv + ∂M/∂ω) is a few intervals, and a chord in time misses
//!   h² Ψ_ω ω''/12 per interval: on the paper's thruster at 50 Hz, under a
//!   command moving at ~1 Hz, about a third of the smallest torque's
//!   signature (what the first form, a chord, gave);
//! * the current's back-EMF follows the same bent path: the current's
//!   forcing F_Iω ω(s) departs from its ramp by F_Iω times the speed's
//!   departure from its chord, and the current, settled within Lm/Rm,
//!   departs from its own path by κ = −F_Iω/F_II = −kw/Rm times it. A
//!   model reading the current (J⊥_I ≠ 0: (18)'s km/J) takes that in with
//!   the load's term, (C* Ψ_ω + J⊥_I κ) in place of C* Ψ_ω. Without it, a
//!   thruster whose back-EMF torque km kw/Rm is a fifth of its load's
//!   slope (the paper's km and kw ×1.9) read 0.47–0.61 of r₂'s threshold
//!   at 50 Hz on a healthy moving command, where the paper's reads 0.3;
//! * that departure feeds back on itself through the load and the
//!   back-EMF: the shaft's closed loop, with the rate
//!   1/τ = (kv + ∂M/∂ω + km kw/Rm)/J at the nominal point, shortens it by
//!   the factor r(h/τ) = 1 − (h/τ)²/60 + … (`bank::kernel::bend_factor`),
//!   which multiplies both terms. It matters where an interval is about a
//!   time constant: at 20 Hz on a shaft of 33 ms (an interval of 1.5 time
//!   constants, whose bend it shortens by 3.7%), 24–36 alarms a minute
//!   without it, none with.
//!
//! The integral then has closed forms in terms of φ₁(x) = (eˣ−1)/x and
//! φ₂(x) = (eˣ−1−x)/x²:
//!
//! ```text
//! ∫₀ʰ e^{α(h−s)} ds            = h φ₁(αh)                 =: Γ
//! ∫₀ʰ e^{α(h−s)} s/h ds        = h φ₂(αh)                 =: Γ₁
//! ∫₀ʰ e^{α(h−s)} (y_j(s) − y_j(0)) ds = W_Δ,j Δy_j + W_c,j c₁,j    (channel_weights)
//! ```
//!
//! and solving for the held q gives the model's innovation rate over the
//! interval,
//!
//! ```text
//! q = [z(h) − e^{αh} z(0) − Γ β(0) − Σ_j (J*−αR*)_j (W_Δ,j Δy_j + W_c,j c₁,j) − C* ΔΨ Γ₁
//!      − (C* Ψ_ω + J⊥_I κ) (W_c,ω c₁,ω + F_ωI (U_Δ ΔI + U_c c₁,I))] / Γ,
//! ```
//!
//! (the last line is Ψ's and the current's departure from their chords; the speed's own pole
//! F_ωω = −kv/J bends its path too, by kv/(∂M/∂ω) ≈ 0.1% of the load's
//! bend, and is left out),
//!
//! which is exact for held faults and inputs and reduces to the continuous
//! value as h → 0. Both kinds of observer are then scalar ODEs driven by q:
//!
//! * the diagnostic observer (19) has r' = −K_D r + q, discretised exactly
//!   ([`first_order_hold`]);
//! * the sliding mode observer (8)/(14) with the injection (10) has
//!   e' = −G e/(|e|+δ) − K e − q, G = g|D*|, solved by the implicit
//!   (backward Euler) step of [`implicit_injection_step`], whose root is in
//!   closed form. That step is unconditionally stable for every h, G and δ,
//!   and its fixed point is the continuous one, so a held fault is identified
//!   without bias at any rate.

/// φₙ(x) = Σₖ xᵏ/(k+n)!, the functions of exponential integrators:
/// φ₀ = eˣ, φₙ₊₁(x) = (φₙ(x) − 1/n!)/x, and
/// ∫₀ʰ e^{α(h−s)} sⁿ ds = n! hⁿ⁺¹ φₙ₊₁(αh).
///
/// The series is used for |x| < 1/2 (where the recurrence would cancel),
/// the recurrence elsewhere.
pub fn phi(n: u32, x: f64) -> f64 {
    if x.abs() < 0.5 {
        let mut term = match SERIES_START.get(n as usize) {
            Some(&start) => start,
            None => (1..=n).fold(1.0, |term, k| term / f64::from(k)),
        };
        // The term's divisor k + n + 1 as a float, counted up exactly.
        let mut divisor = f64::from(n) + 1.0;
        let mut sum = 0.0;
        for _ in 0..20 {
            sum += term;
            if term.abs() <= f64::EPSILON * 0.25 * sum.abs() {
                break;
            }
            term *= x / divisor;
            divisor += 1.0;
        }
        sum
    } else {
        let mut value = x.exp();
        let mut factorial = 1.0;
        for k in 0..n {
            if k > 0 {
                factorial *= f64::from(k);
            }
            value = (value - 1.0 / factorial) / x;
        }
        value
    }
}

/// φ₁(x) and φ₂(x) of one |x| < ½ by their series together: the term
/// ratio x/(k + 3) of φ₂ at term k is φ₁'s at term k + 1, so each quotient
/// is divided once. Each series sums and stops exactly as [`phi`]'s own.
#[inline]
fn phi_series_1_2(x: f64) -> (f64, f64) {
    const SMALL: f64 = f64::EPSILON * 0.25;
    let (mut term1, mut term2) = (SERIES_START[1], SERIES_START[2]);
    let (mut sum1, mut sum2) = (0.0_f64, 0.0_f64);
    let (mut done1, mut done2) = (false, false);
    let mut quotient = x / 2.0;
    let mut divisor = 3.0;
    for _ in 0..20 {
        // x/(k + 3): φ₂'s ratio now, φ₁'s at the next term.
        let next = x / divisor;
        divisor += 1.0;
        if !done1 {
            sum1 += term1;
            done1 = term1.abs() <= SMALL * sum1.abs();
            term1 *= quotient;
        }
        if !done2 {
            sum2 += term2;
            done2 = term2.abs() <= SMALL * sum2.abs();
            term2 *= next;
        }
        if done1 && done2 {
            break;
        }
        quotient = next;
    }
    (sum1, sum2)
}

/// The first term 1/n! of φₙ's series for n = 0 … 7, by the divisions
/// 1/1/2/…/n that [`phi`] made at every call (bit for bit the same).
const SERIES_START: [f64; 8] = {
    let mut start = [1.0; 8];
    let mut n = 1;
    while n < start.len() {
        start[n] = start[n - 1] / n as f64;
        n += 1;
    }
    start
};

/// φ₁(x) = (eˣ − 1)/x, with φ₁(0) = 1.
#[inline]
pub fn phi1(x: f64) -> f64 {
    phi(1, x)
}

/// φ₂(x) = (eˣ − 1 − x)/x², with φ₂(0) = 1/2.
#[cfg_attr(not(test), allow(dead_code))]
#[inline]
pub fn phi2(x: f64) -> f64 {
    phi(2, x)
}

/// Mₙ = ∫₀ʰ e^{α(h−s)} sⁿ ds.
#[cfg_attr(not(test), allow(dead_code))]
fn moment(n: u32, alpha: f64, h: f64) -> f64 {
    moment_from(n, h, phi(n + 1, alpha * h))
}

/// Mₙ from φₙ₊₁(αh).
#[inline]
fn moment_from(n: u32, h: f64, phi_next: f64) -> f64 {
    let factorial: f64 = (1..=n).map(f64::from).product();
    factorial * h.powi(n as i32 + 1) * phi_next
}

/// 1/n! for n = 0 … [`PhiTable::MAX`].
const INVERSE_FACTORIAL: [f64; PhiTable::MAX + 1] =
    [1.0, 1.0, 1.0 / 2.0, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0];

/// φ₁ … φₙ of one argument x, and eˣ: an interval's coefficients need the
/// same φ of αh and of each channel's f h many times, and a stream with
/// jittered sample times has a new h at every sample. φ₁ and φ₂, and every
/// order for |x| ≥ ½, are exactly what [`phi`] gives; φ₃ … below ½ within a
/// few ulp of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhiTable {
    /// eˣ.
    pub exp: f64,
    /// φₙ(x) at index n (index 0 unused); filled up to the `n_max` asked.
    phi: [f64; PhiTable::MAX + 1],
}

impl PhiTable {
    /// The highest order a table holds.
    pub const MAX: usize = 5;

    /// The table of x up to φ_{n_max} (n_max ≤ [`Self::MAX`]).
    pub fn new(x: f64, n_max: usize) -> Self {
        let mut table = Self::without_exp(x, n_max);
        if table.exp.is_nan() {
            table.exp = x.exp();
        }
        table
    }

    /// [`Self::new`] for a table whose eˣ is not read: for |x| < ½, where
    /// no φ needs it, `exp` is NaN (a channel's weights read only its φ₁, φ₂).
    pub fn without_exp(x: f64, n_max: usize) -> Self {
        let n_max = n_max.clamp(1, Self::MAX);
        let mut exp = f64::NAN;
        let mut phi = [f64::NAN; Self::MAX + 1];
        if x.abs() < 0.5 {
            // φ₁ and φ₂ by their own series (the channel weights cancel to
            // about f h and amplify their last bits); above, the highest order
            // by its series and the others down the recurrence
            // φₙ = 1/n! + x φₙ₊₁ (no cancellation for |x| < ½), within a few
            // ulp of their own series.
            (phi[1], phi[2]) = phi_series_1_2(x);
            if n_max > 2 {
                phi[n_max] = self::phi(n_max as u32, x);
                for n in (3..n_max).rev() {
                    phi[n] = INVERSE_FACTORIAL[n] + x * phi[n + 1];
                }
            }
        } else {
            // The recurrence of `phi`, step by step: after step k its value
            // is φₖ₊₁, so each entry is what `phi(k + 1, x)` returns.
            exp = x.exp();
            let mut value = exp;
            let mut factorial = 1.0;
            for k in 0..n_max {
                if k > 0 {
                    factorial *= k as f64;
                }
                value = (value - 1.0 / factorial) / x;
                phi[k + 1] = value;
            }
        }
        Self { exp, phi }
    }

    /// φₙ(x).
    #[inline]
    pub fn phi(&self, n: usize) -> f64 {
        self.phi[n]
    }
}

/// Weights of a channel's inter-sample path in a model's exact integral.
///
/// Channel j obeys y' = f y + c₀ + c₁ s/h on the interval, with f = F_jj, a
/// held forcing c₀ (unknown: it is whatever makes the path meet the next
/// sample) and a known forcing drift c₁:
///
/// ```text
/// y(s) − y(0) = s φ₁(fs) a + (s²/h) φ₂(fs) c₁,   a = f y(0) + c₀,
/// y(h) − y(0) = Δy  ⇒  a = (Δy − h φ₂(fh) c₁) / (h φ₁(fh)).
/// ```
///
/// Returns (W_Δ, W_c) with ∫₀ʰ e^{α(h−s)} (y(s) − y(0)) ds = W_Δ Δy + W_c c₁:
/// W_Δ = K₁/(h φ₁(fh)), W_c = K₂ − K₁ φ₂(fh)/φ₁(fh), where
/// K₁ = ∫ e^{α(h−s)} s φ₁(fs) ds and K₂ = ∫ e^{α(h−s)} (s²/h) φ₂(fs) ds.
// The bank evaluates it through shared tables (`channel_weights_with`).
#[cfg_attr(not(test), allow(dead_code))]
pub fn channel_weights(alpha: f64, f: f64, h: f64) -> (f64, f64) {
    let fh = f * h;
    let orders = channel_orders(fh);
    channel_weights_with(
        alpha,
        f,
        h,
        &PhiTable::new(alpha * h, orders),
        &PhiTable::new(fh, 2),
    )
}

/// The φ orders of αh that [`channel_weights_with`] reads for a channel of
/// `fh` = f h.
#[inline]
pub fn channel_orders(fh: f64) -> usize {
    if fh.abs() < 1e-3 { 5 } else { 2 }
}

/// [`channel_weights`] from the tables of αh (to [`channel_orders`]) and
/// of f h (to 2): the same operations on the same values.
pub fn channel_weights_with(
    alpha: f64,
    f: f64,
    h: f64,
    of_alpha: &PhiTable,
    of_f: &PhiTable,
) -> (f64, f64) {
    PathIntegrals {
        alpha,
        f,
        h,
        of_alpha,
        of_f,
    }
    .channel_weights(None)
}

/// The integrals of one channel's path (pole f) against a model's kernel
/// e^{α(h−s)} over an interval of h s, from the tables of αh and of f h.
#[derive(Debug, Clone, Copy)]
pub struct PathIntegrals<'a> {
    /// The model's α, 1/s.
    pub alpha: f64,
    /// The channel's pole F_jj, 1/s.
    pub f: f64,
    /// The interval, s.
    pub h: f64,
    /// φ table of αh (to [`channel_orders`], and eˣ where |f h| ≥ 10⁻³).
    pub of_alpha: &'a PhiTable,
    /// φ table of f h (to 2 for the channel's weights, 3 for its settling).
    pub of_f: &'a PhiTable,
}

impl PathIntegrals<'_> {
    /// ∫₀ʰ e^{α(h−s)} e^{fs} ds = e^{αh} h φ₁((f−α)h), which the closed
    /// forms of both weights share (one eˣ); read only where |f h| ≥ 10⁻³.
    #[inline]
    pub fn exp_integral(&self) -> f64 {
        self.of_alpha.exp * self.h * phi1((self.f - self.alpha) * self.h)
    }

    /// [`channel_weights`], given the [`Self::exp_integral`] if it was
    /// already evaluated.
    #[inline]
    pub fn channel_weights(&self, exp: Option<f64>) -> (f64, f64) {
        let (f, h, of_alpha, of_f) = (self.f, self.h, self.of_alpha, self.of_f);
        let fh = f * h;
        let m = |n: u32| moment_from(n, h, of_alpha.phi(n as usize + 1));
        let (k1, k2) = if fh.abs() < 1e-3 {
            // Taylor in f: s φ₁(fs) = s + f s²/2 + f² s³/6 + …
            (
                m(1) + f * m(2) / 2.0 + f * f * m(3) / 6.0,
                (m(2) / 2.0 + f * m(3) / 6.0 + f * f * m(4) / 24.0) / h,
            )
        } else {
            let p0 = exp.unwrap_or_else(|| self.exp_integral());
            let gamma = h * of_alpha.phi(1);
            let m1 = m(1);
            ((p0 - gamma) / f, (p0 - gamma - f * m1) / (f * f * h))
        };
        let (p1, p2) = (of_f.phi(1), of_f.phi(2));
        (k1 / (h * p1), k2 - k1 * p2 / p1)
    }

    /// Weights of a faster channel's path in the path of a slower one that it
    /// drives: the speed ω is driven by the current I through F_ωI, and the
    /// current settles towards its held forcing within its own time constant
    /// after every sample instead of jumping. With P(s) = ∫₀ˢ (I(σ) − I(0)) dσ
    /// and I on its path of [`channel_weights`] (f = F_II),
    ///
    /// ```text
    /// P(s) = a s² φ₂(fs) + c₁ s³ φ₃(fs)/h,   a = (ΔI − h φ₂(fh) c₁)/(h φ₁(fh)),
    /// ```
    ///
    /// returns (U_Δ, U_c) with
    /// ∫₀ʰ e^{α(h−s)} (P(s) − P(h) s/h) ds = U_Δ ΔI + U_c c₁: what the current's
    /// path adds to the slower channel's departure from its chord, per unit of
    /// F_ωI. The tables are of αh (to [`channel_orders`] + 1, and eˣ) and of
    /// f h (to 3).
    /// Given the [`Self::exp_integral`] if it was already evaluated.
    #[inline]
    pub fn settling_weights(&self, exp: Option<f64>) -> (f64, f64) {
        let (f, h, of_alpha, of_f) = (self.f, self.h, self.of_alpha, self.of_f);
        let fh = f * h;
        let m = |n: u32| moment_from(n, h, of_alpha.phi(n as usize + 1));
        // L₂ = ∫ e^{α(h−s)} s² φ₂(fs) ds and L₃ = ∫ e^{α(h−s)} s³ φ₃(fs)/h ds.
        let (l2, l3) = if fh.abs() < 1e-3 {
            // Taylor in f: s² φ₂(fs) = s²/2 + f s³/6 + f² s⁴/24 + …
            (
                m(2) / 2.0 + f * m(3) / 6.0 + f * f * m(4) / 24.0,
                (m(3) / 6.0 + f * m(4) / 24.0) / h,
            )
        } else {
            // ∫ e^{α(h−s)} e^{fs} ds less its series' head.
            let p0 = exp.unwrap_or_else(|| self.exp_integral());
            let head = p0 - h * of_alpha.phi(1) - f * m(1);
            (
                head / (f * f),
                (head - f * f * m(2) / 2.0) / (f * f * f * h),
            )
        };
        let ramp = h * of_alpha.phi(2);
        let h2 = h * h;
        let (p1, p2, p3) = (of_f.phi(1), of_f.phi(2), of_f.phi(3));
        let along_a = l2 - ramp * h2 * p2;
        let along_c = l3 - ramp * h2 * p3;
        (along_a / (h * p1), along_c - along_a * p2 / p1)
    }
}

/// Exact discretisation of r' = −k r + q with q held over h:
/// returns (e^{−kh}, (1 − e^{−kh})/k).
#[inline]
pub fn first_order_hold(k: f64, h: f64) -> (f64, f64) {
    let x = -k * h;
    (x.exp(), h * phi1(x))
}

/// One backward-Euler step of e' = −G e/(|e|+δ) − K e − q over h.
///
/// The new error solves `a e + b e/(|e|+δ) = c` with a = 1 + hK, b = hG and
/// c = e₀ − hq. The left side is odd and strictly increasing in e, so the
/// root is unique and has the sign of c; for c ≥ 0 it is the positive root of
/// `a e² + (aδ + b − c) e − cδ = 0`, taken in the cancellation-free form.
// The reference the bank's factored step is tested against (bank/tests.rs).
#[cfg_attr(not(test), allow(dead_code))]
#[inline]
pub fn implicit_injection_step(e0: f64, q: f64, h: f64, gain: f64, delta: f64, k: f64) -> f64 {
    let a = 1.0 + h * k;
    let b = h * gain;
    let c = e0 - h * q;
    let mag = c.abs();
    let p = a * delta + b - mag;
    let disc = (p * p + 4.0 * a * mag * delta).sqrt();
    let root = if p > 0.0 {
        2.0 * mag * delta / (p + disc)
    } else {
        (disc - p) / (2.0 * a)
    };
    root.copysign(c)
}

/// The equivalent output injection (10) less the linear feedback, v_eq − K e:
/// at the sliding equilibrium it equals q.
#[cfg_attr(not(test), allow(dead_code))]
#[inline]
pub fn equivalent_injection(e: f64, gain: f64, delta: f64, k: f64) -> f64 {
    -gain * e / (e.abs() + delta) - k * e
}

#[cfg(test)]
mod tests;
