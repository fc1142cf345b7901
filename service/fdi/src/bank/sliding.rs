//! The sliding mode observers (9) with the equivalent output injection
//! (10): their gain laws (Theorems 1–2) and the step of one interval.

/// A sliding mode observer's gain law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum GainLaw {
    /// g|D*| = scale × max(|I|, I_min) (resistance) or scale (others); δ = g|D*|/bandwidth.
    Adaptive {
        scale: f64,
        per_ampere: bool,
        time_constant_s: f64,
    },
    /// Fixed g|D*| and δ.
    Fixed { gain: f64, delta: f64 },
}

/// A sliding mode observer's design: which model's innovation it takes and
/// its gain law. Its sliding variable (the error) is per bank.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SlidingObserver {
    pub(super) model: usize,
    pub(super) law: GainLaw,
}

impl SlidingObserver {
    /// The constants of
    /// [`implicit_injection_step`](crate::discrete::implicit_injection_step)
    /// for an interval of `h` s with feedback gain `k`, per unit of the gain
    /// law's multiplier (max(|I|, I_min) for the per-ampere law, else 1): G
    /// and δ are both proportional to it.
    pub(super) fn interval(&self, h: f64, k: f64) -> SlidingInterval {
        let a = 1.0 + h * k;
        let (gain, delta) = self.gain_and_width(1.0);
        SlidingInterval {
            p_per_unit: a * delta + h * gain,
            disc_per_unit: 4.0 * a * delta,
            numerator_per_unit: 2.0 * delta,
            per_ampere: matches!(
                self.law,
                GainLaw::Adaptive {
                    per_ampere: true,
                    ..
                }
            ),
        }
    }

    /// G = g|D*| and δ of the gain law at `gain_current_a` = max(|I|,
    /// I_min), A (used by the per-ampere law only).
    pub(super) fn gain_and_width(&self, gain_current_a: f64) -> (f64, f64) {
        match self.law {
            GainLaw::Adaptive {
                scale,
                per_ampere,
                time_constant_s,
            } => {
                let g = if per_ampere {
                    scale * gain_current_a
                } else {
                    scale
                };
                (g, g * time_constant_s)
            }
            GainLaw::Fixed { gain, delta } => (gain, delta),
        }
    }
}

/// [`implicit_injection_step`](crate::discrete::implicit_injection_step)
/// factored for one interval length and gain law: with a = 1 + hK,
/// c = e₀ − hq and G, δ = m·(G₁, δ₁) for the law's multiplier m,
/// p = m(aδ₁ + hG₁) − |c| and the discriminant is p² + m·4aδ₁·|c|.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct SlidingInterval {
    pub(super) p_per_unit: f64,
    pub(super) disc_per_unit: f64,
    pub(super) numerator_per_unit: f64,
    pub(super) per_ampere: bool,
}

impl SlidingInterval {
    /// One interval; returns v_eq − K e at the new error, which by the
    /// implicit equation equals q + (e₁ − e₀)/h exactly (no second division).
    /// `gain_current_a` is max(|I|, I_min), A, for the per-ampere law;
    /// `two_a` is 2(1 + hK).
    #[inline]
    pub(super) fn step(
        &self,
        error: &mut f64,
        q: f64,
        h: f64,
        inv_h: f64,
        two_a: f64,
        gain_current_a: f64,
    ) -> f64 {
        let m = if self.per_ampere { gain_current_a } else { 1.0 };
        let e0 = *error;
        let c = e0 - h * q;
        let mag = c.abs();
        let p = m * self.p_per_unit - mag;
        let disc = (p * p + m * self.disc_per_unit * mag).sqrt();
        // The cancellation-free root of `implicit_injection_step`.
        let root = if p > 0.0 {
            m * self.numerator_per_unit * mag / (p + disc)
        } else {
            (disc - p) / two_a
        };
        // Beyond 4δ the observer is not sliding (an innovation the gain
        // cannot hold, such as another kind's fault far outside this one's
        // envelope): the error is held there, so that the output is the
        // innovation itself and it slides again as soon as the gain holds.
        let root = root.min(2.0 * m * self.numerator_per_unit);
        *error = root.copysign(c);
        q + (*error - e0) * inv_h
    }
}
