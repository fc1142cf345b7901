//! [`Bank::step`]: one sample through validation, the observers' interval,
//! the residual tests, isolation and identification.

use crate::config::InputPath;
use crate::discrete::first_order_hold;
use crate::evidence::MODELS;
use crate::isolation::{DiagnosisState, RESIDUALS, Transition};

use super::Bank;
use super::kernel::*;
use super::types::*;

impl Bank {
    pub(super) fn validate(&self, s: &Sample) -> Result<(), SampleError> {
        let lim = &self.design.limits;
        let fields = [
            ("input_v", s.input_v, lim.max_input_v),
            ("omega_rad_s", s.omega_rad_s, lim.max_speed_rad_s),
            ("current_a", s.current_a, lim.max_current_a),
            ("eta_m_s", s.eta_m_s, lim.max_vehicle_speed_m_s),
        ];
        // The common case in one branch: every field finite and in range
        // (NaN fails `<=`, and an infinite limit still needs `is_finite`).
        let fine = fields.iter().fold(true, |fine, &(_, value, limit)| {
            fine & (value.abs() <= limit) & value.is_finite()
        });
        if fine {
            return self.validate_time(s);
        }
        for (field, value, limit) in fields {
            if !value.is_finite() {
                return Err(SampleError::NonFinite { field });
            }
            if value.abs() > limit {
                return Err(SampleError::OutOfRange { field, value });
            }
        }
        self.validate_time(s)
    }

    #[inline]
    pub(super) fn validate_time(&self, s: &Sample) -> Result<(), SampleError> {
        if let Some(prev) = self.prev {
            if s.t_ns == prev.t_ns {
                return Err(SampleError::DuplicateTime { t_ns: s.t_ns });
            }
            if s.t_ns < prev.t_ns {
                return Err(SampleError::TimeWentBackwards {
                    t_ns: s.t_ns,
                    last_ns: prev.t_ns,
                });
            }
        }
        Ok(())
    }

    #[inline]
    pub(super) fn coefficients(&mut self, h_ns: i64) -> f64 {
        if h_ns != self.cache_h_ns {
            self.recompute_coefficients(h_ns);
        }
        h_ns as f64 * 1e-9
    }

    /// The interval constants for a new interval length (a jittered stream:
    /// every sample).
    #[inline(never)]
    fn recompute_coefficients(&mut self, h_ns: i64) {
        let h = h_ns as f64 * 1e-9;
        {
            let d = &*self.design;
            let sharing = &d.interval_sharing;
            let channels = channel_tables(&d.f, h, sharing);
            for (lane, m) in d.models.iter().enumerate() {
                if let Some(twin) = sharing.twin[lane] {
                    for term in self.cache_innovation.iter_mut() {
                        term[lane] = term[twin];
                    }
                    continue;
                }
                let alpha_channel = sharing.alpha_channel[lane];
                let coefficients = interval_coefficients_with(
                    m,
                    &d.f,
                    h,
                    &channels,
                    alpha_channel,
                    d.shaft_rate_per_s,
                );
                let row = m.innovation_row(&coefficients, &d.g_input);
                for (term, coefficient) in self.cache_innovation.iter_mut().zip(row) {
                    term[lane] = coefficient;
                }
            }
            let k = d.config.observers.feedback_gain_per_s;
            for (cached, so) in self.cache_sliding.iter_mut().zip(&d.sliding) {
                *cached = so.interval(h, k);
            }
            self.cache_two_a = 2.0 * (1.0 + h * k);
            self.cache_diag = first_order_hold(d.config.observers.diagnostic_gain_per_s, h);
            self.cache_inv_h = 1.0 / h;
            self.cache_transient = super::transient::step_transient_allowance(h, d);
            self.cache_h_ns = h_ns;
        }
    }

    pub(super) fn reinitialise(&mut self, point: Point) {
        self.prev = Some(point);
        self.reinit_pending = false;
        self.residuals = [0.0; RESIDUALS];
        self.sliding_error = [0.0; 3];
        self.step_transient_a = 0.0;
        self.steady_current_change_a = 0.0;
        self.warm_until_ns = point.t_ns.saturating_add(self.design.warmup_ns);
        self.evidence.restart();
        self.estimates = Estimates::default();
    }

    /// Processes one sample. A rejected sample leaves the bank untouched.
    pub fn step(&mut self, sample: &Sample) -> Result<Output, SampleError> {
        self.validate(sample)?;
        // The sample after a clear resumes a commissioning the fault cut short.
        if self.isolator.state() == DiagnosisState::Cleared && self.commissioning_interrupted() {
            self.resume_commissioning();
        }
        let point = Point {
            t_ns: sample.t_ns,
            y: [sample.omega_rad_s, sample.current_a],
            u: sample.input_v,
            psi: self
                .design
                .params()
                .load_torque(sample.omega_rad_s, sample.eta_m_s),
        };
        let (reinitialised, closed_block) = self.take_point(point, sample.eta_m_s);
        let mut transition = None;
        if let Some(from) = self.announce_from.take() {
            transition = Some(Transition {
                from,
                to: DiagnosisState::Commissioning,
                at_ns: sample.t_ns,
                onset_ns: sample.t_ns,
                residuals: self.residuals,
                pattern: [0; RESIDUALS],
            });
        }
        if closed_block && self.learner.is_some() {
            transition = self.learn(sample.t_ns).or(transition);
        }
        let learning = !self.evidence.established();
        let frozen = learning || sample.t_ns < self.warm_until_ns || self.commissioning;
        let isolated = self.isolator.update(
            sample.t_ns,
            self.residuals,
            self.evidence.flags(),
            self.evidence.sizes(),
            frozen,
        );
        let transition = transition.or(isolated);
        let state = self.state();
        self.refresh_estimates(sample.t_ns, state);
        Ok(Output {
            t_ns: sample.t_ns,
            residuals: self.residuals,
            thresholds: self.evidence.thresholds(),
            state,
            estimates: self.estimates,
            transition,
            reinitialised,
            learning,
        })
    }

    /// The sample's point after the previous one: one interval of the
    /// observers and the evidence, or a restart (the first sample, a gap
    /// past `max_gap`, a new design). Returns whether the observers were
    /// re-initialised and whether an evidence block closed.
    fn take_point(&mut self, point: Point, eta: f64) -> (bool, bool) {
        let mut closed_block = false;
        let reinitialised = match self.prev {
            // Saturating: sample times an i64 apart (garbage clocks) are a
            // gap like any other, never an overflow.
            Some(prev)
                if !self.reinit_pending
                    && point.t_ns.saturating_sub(prev.t_ns) <= self.design.max_gap_ns =>
            {
                let h_ns = point.t_ns - prev.t_ns;
                let closed = self.interval(&prev, &point, h_ns, eta);
                self.prev = Some(point);
                if self.state_is_finite() {
                    closed_block = closed;
                    if closed {
                        self.update_transient_limits();
                        self.learn_inductance();
                        self.raise_trackers();
                        if self.design.input_path == InputPath::Auto {
                            self.close_input_ramp();
                        }
                    }
                    false
                } else {
                    // Last line of defence: an interval that produced a
                    // non-finite number (no input known to do so remains)
                    // restarts the observers here instead of poisoning them.
                    self.reinitialise(point);
                    true
                }
            }
            _ => {
                self.reinitialise(point);
                true
            }
        };
        (reinitialised, closed_block)
    }

    /// Recomputes the estimates if the evidence, the state or a slope
    /// moved them: a new state's first sample reports its sizes.
    fn refresh_estimates(&mut self, t_ns: i64, state: DiagnosisState) {
        // They change only with the evidence, the state, or along a slope.
        let key = (self.evidence.revision(), state);
        if self.estimates_at != Some(key) || self.evidence.extrapolates() {
            let (size, error) = self.evidence.sizes_at(&self.design.evidence, t_ns, state);
            self.estimates = Estimates {
                torque_nm: size[SO2_TORQUE],
                resistance_ohm: size[SO1_RESISTANCE],
                speed_bias_rad_s: size[SO3_SPEED],
                torque_std_nm: error[SO2_TORQUE],
                resistance_std_ohm: error[SO1_RESISTANCE],
                speed_bias_std_rad_s: error[SO3_SPEED],
            };
            self.estimates_at = Some(key);
        }
    }

    /// A residual's flag that rose at the block just closed, outside a
    /// fault episode, starts a new one: the trackers of the sizes it is
    /// sensitive to restart, so that they average only the fault's data.
    pub(super) fn raise_trackers(&mut self) {
        let flags = self.evidence.flags();
        let in_episode = self.isolator.state().is_active();
        for (i, (&now, was)) in flags.iter().zip(&mut self.flags_before).enumerate() {
            if now && !*was && !in_episode {
                self.evidence.residual_raised(&self.design.evidence, i);
            }
            *was = now;
        }
    }

    /// One interval's evidence on λ ([`InputPath::Auto`]): model (17)'s
    /// innovation is q(λ) = q(0) + a λ Δu, with a the ramp coefficient, and a
    /// healthy thruster has q(0) + a λ Δu = noise, so λ is the least-squares
    /// fit of −q(0) on x = a Δu. The sums of a block join the fit only if
    /// the block closed with no residual flagged (so the block in which a
    /// fault starts is left out); the fit forgets over about 10³ blocks and
    /// is used once its standard error s is below 0.05; a λ commissioning
    /// learned starts it as sums of its own precision. A fit within 3s of
    /// 0 is taken as 0 (a held input, the common case, stays exactly held:
    /// noise in λ would otherwise show at every input step).
    #[inline]
    pub(super) fn learn_input_ramp(&mut self, q: f64, x: f64) {
        let q0 = q - self.input_ramp * x;
        self.ramp_block[0] -= x * q0;
        self.ramp_block[1] += x * x;
    }

    /// Folds the closed block's λ sums into the fit if it was healthy.
    pub(super) fn close_input_ramp(&mut self) {
        let block = std::mem::take(&mut self.ramp_block);
        if !self.block_teaches() {
            return;
        }
        const FORGET: f64 = 1.0 - 1e-3;
        for (fit, b) in self.ramp_fit.iter_mut().zip(block) {
            *fit = FORGET * *fit + b;
        }
        let noise = self
            .evidence
            .per_sample_variance(MODEL_R1, self.typical_h_ns);
        if self.input_ramp_error.is_finite() {
            // The prior is weighed by the noise: it waits for an established
            // one (a restored baseline's first warm-up, where an early
            // estimate 8× too small gave it a third of its weight), and
            // λ stands until then.
            if !(self.evidence.established() && noise.is_finite() && noise > 0.0) {
                return;
            }
            // Commissioning's λ enters the fit as what it knows: sums of
            // its precision, which forget as the fit's own do.
            let prior_sxx = noise / f64::from(self.input_ramp_error).powi(2);
            self.ramp_fit[0] += self.input_ramp * prior_sxx;
            self.ramp_fit[1] += prior_sxx;
            self.input_ramp_error = f32::INFINITY;
        }
        let [sxy, sxx] = self.ramp_fit;
        if sxx > 0.0 && noise / sxx < 0.05 * 0.05 {
            let fit = sxy / sxx;
            let error = (noise / sxx).sqrt();
            self.input_ramp = if fit < 3.0 * error { 0.0 } else { fit.min(1.0) };
        }
    }

    /// Whether the block just closed may teach the bank's own fits (λ, the
    /// inductance). Not while commissioning: the datasheet's mismatch would
    /// be learned. A noise warm-up counts as healthy, as it does for the
    /// noise (a thinned stream needs λ before its tests start), except on a
    /// baseline that a change ended (the warm-up after commissioning, and
    /// any later one, restored or after a restart): a fault may then be in
    /// the data, no test can flag it yet, and its innovation (a level)
    /// leaks into a fit without an intercept whenever the input moves.
    /// After the warm-up, a block that surprises a residual (a fault
    /// starting before its test flags) is left out.
    pub(super) fn block_teaches(&self) -> bool {
        let ended_by_change = self.baseline.as_ref().is_some_and(|b| b.ended_by_change);
        self.block_may_teach(ended_by_change) && self.evidence.surprise() < 4.0
    }

    /// The part of [`Self::block_teaches`] the bank's fits share: not
    /// while commissioning, not in a warm-up where a fault may be in the
    /// data (`fault_seen`), and no fault episode or flag.
    pub(super) fn block_may_teach(&self, fault_seen: bool) -> bool {
        let barred = self.commissioning || fault_seen && self.evidence.warming();
        !barred && self.no_fault_in_sight()
    }

    /// Whether the block just closed looked healthy: no fault episode, no
    /// residual flagged, none surprised (what λ and the drift learn from).
    #[inline]
    pub(super) fn block_was_quiet(&self) -> bool {
        self.no_fault_in_sight() && self.evidence.surprise() < 4.0
    }

    /// No fault episode and no residual flagged.
    #[inline]
    fn no_fault_in_sight(&self) -> bool {
        !self.isolator.state().is_active() && !self.evidence.flags().iter().any(|&f| f)
    }

    /// Whether every observer state and output is a finite number.
    #[inline]
    pub(super) fn state_is_finite(&self) -> bool {
        // One test: a NaN or an infinity anywhere makes the sum non-finite.
        let sum = self.residuals[0]
            + self.residuals[1]
            + self.sliding_error[0]
            + self.sliding_error[1]
            + self.sliding_error[2];
        sum.is_finite()
    }

    /// One interval: the observers, then the evidence. Returns whether an
    /// evidence block closed.
    #[inline]
    pub(super) fn interval(&mut self, prev: &Point, next: &Point, h_ns: i64, eta: f64) -> bool {
        let Gaps {
            du,
            step,
            hole,
            mechanical_counted,
        } = self.gaps(prev, next, h_ns);
        let h = self.coefficients(h_ns);
        let (electrical_counted, steady_change) = self.transient_interval(prev, next, du, step);
        let (q, injected) = self.advance(
            prev,
            next,
            h,
            hole,
            (electrical_counted, steady_change),
            eta,
        );
        if hole {
            return false;
        }
        // The input path's regressor a·Δu of the residuals' models: λ's
        // own fit reads r₁'s, and the evidence keeps both for commissioning.
        let input_path = [MODEL_R1, MODEL_R2].map(|m| self.cache_innovation[RAMP_TERM][m] * du);
        if self.design.input_path == InputPath::Auto && electrical_counted {
            self.learn_input_ramp(q[MODEL_R1], input_path[0]);
        }
        self.evidence.in_episode = self.isolator.state().is_active();
        self.evidence.commissioning = self.commissioning;
        self.evidence.isolated = self.isolator.base_kind();
        let d = &*self.design;
        let current = next.y[1];
        let [torque, resistance, speed] = d.estimate_scale;
        let size = [
            torque * injected[SO2_TORQUE],
            if current.abs() >= d.min_current_a {
                resistance * injected[SO1_RESISTANCE] / current
            } else {
                f64::NAN
            },
            speed * injected[SO3_SPEED],
        ];
        let current_path = self.cache_innovation[1][MODEL_R1] * steady_change;
        let counted = d.mechanical.map(|m| {
            if m {
                mechanical_counted
            } else {
                electrical_counted
            }
        });
        self.evidence.add(
            &d.evidence,
            next.t_ns,
            h_ns,
            &q,
            &size,
            next.y,
            eta,
            self.typical_h_ns,
            counted,
            input_path,
            current_path,
        )
    }

    /// One interval of every observer (its constants cached for `h`, s, by
    /// [`Self::coefficients`]); returns the models' innovations and
    /// the sliding mode observers' v_eq − Ke. A hole's interval (samples
    /// missing) is given the last block's mean innovations instead of its
    /// own, which the unknown inputs in between would falsify; so are the
    /// current's models over an input step's transient (not `counted`,
    /// module `transient`), which the inductance's error would.
    #[inline]
    pub(super) fn advance(
        &mut self,
        prev: &Point,
        next: &Point,
        h: f64,
        hole: bool,
        (counted, steady_change): (bool, f64),
        eta: f64,
    ) -> ([f64; MODELS], [f64; 3]) {
        let inv_h = self.cache_inv_h;
        let mut q = self.innovations(prev, next, h, steady_change, eta);
        let d = &*self.design;
        if hole {
            q = self.evidence.last_innovation;
        } else if !counted {
            for ((lane, &mechanical), &last) in q
                .iter_mut()
                .zip(&d.mechanical)
                .zip(&self.evidence.last_innovation)
            {
                if !mechanical {
                    *lane = last;
                }
            }
        }
        // Diagnostic observers (19): r' = −K_D r + q, exact for held q.
        let (decay, gain) = self.cache_diag;
        for (r, &qi) in self.residuals.iter_mut().zip(&q) {
            *r = decay * *r + gain * qi;
        }
        let min_i = d.min_current_a;
        let current = next.y[1];
        // SO1's gain follows |I|, floored (module docs of the gain law).
        let gain_current = current.abs().max(min_i);
        let mut injected = [0.0; 3];
        for (((out, so), interval), error) in injected
            .iter_mut()
            .zip(&d.sliding)
            .zip(&self.cache_sliding)
            .zip(&mut self.sliding_error)
        {
            *out = interval.step(error, q[so.model], h, inv_h, self.cache_two_a, gain_current);
        }
        (q, injected)
    }

    /// The models' innovations over one interval of `h` s (the constants
    /// cached by [`Self::coefficients`]): the expanded form of the module
    /// docs of [`crate::discrete`], with what the inductance's error and a
    /// moving resistance add to the current's models.
    #[inline]
    fn innovations(
        &self,
        prev: &Point,
        next: &Point,
        h: f64,
        steady_change: f64,
        eta: f64,
    ) -> [f64; MODELS] {
        let inv_h = self.cache_inv_h;
        let d = &*self.design;
        // Each channel's known forcing drift: slower channels' changes
        // through F, and the load's (module docs of `discrete`).
        let mut drift = [0.0; 2];
        for (j, dj) in drift.iter_mut().enumerate() {
            if let Some(f_ji) = d.cross_drift[j] {
                let i = 1 - j;
                *dj = f_ji * (next.y[i] - prev.y[i]);
            }
            *dj += d.c_psi[j] * (next.psi - prev.psi);
        }
        let du = next.u - prev.u;
        // The load's slope at the interval's middle speed (module docs of
        // `discrete`: Ψ along the speed's path).
        let psi_slope = d.params().load_slope(0.5 * (prev.y[0] + next.y[0]), eta);
        let ramp = self.input_ramp * du;
        let terms = innovation_terms(prev, next, &drift, ramp, psi_slope);
        let mut lanes = [0.0; 3];
        for (coefficients, x) in self.cache_innovation.iter().zip(terms) {
            for (lane, c) in lanes.iter_mut().zip(coefficients) {
                *lane += c * x;
            }
        }
        let mut q = [
            lanes[MODEL_R1],
            lanes[MODEL_R2],
            if d.sliding[SO3_SPEED].model == MODEL_SO3 {
                lanes[MODEL_SO3]
            } else {
                0.0
            },
        ];
        // What the inductance's error adds to the current's model (module
        // `transient`): the fit's θ times this interval's regressor.
        q[MODEL_R1] -= self.evidence.inductance_fit
            * self.cache_innovation[1][MODEL_R1]
            * steady_change
            * inv_h;
        // A resistance that moves ramps its forcing −R̃I/Lm over the
        // interval instead of jumping with the current (module docs of
        // `discrete`): (18)'s current path would take the difference for a
        // torque, so its drift follows the resistance's tracked rate (in
        // (18) only: R̃'s own models would feed its estimate back to it).
        let rate = self.evidence.resistance_rate();
        let [alone, bent] = CURRENT_DRIFT_TERMS.map(|t| self.cache_innovation[t][MODEL_R2]);
        q[MODEL_R2] -= (alone + bent * psi_slope) * rate * h * next.y[1] * d.inv_lm;
        q
    }

    /// What an interval of `h_ns` leaves out: an input step (the mechanical
    /// model's and the learner's quiet spells after it), a hole (samples
    /// missing, or a step between samples that are not held); and the
    /// stream's typical interval, which only intervals that are not holes
    /// move.
    #[inline]
    fn gaps(&mut self, prev: &Point, next: &Point, h_ns: i64) -> Gaps {
        // An input step between samples of a stream that is not held
        // (λ > 0) happened at an unknown instant: its interval is a hole too.
        let du = next.u - prev.u;
        let step = du * du > 25.0 * self.input_change_ms + 1e-12;
        let jump = self.input_ramp > 0.0 && step;
        // After an input step the shaft's speed curves towards its new value
        // with τ = J/(kv + ∂M/∂ω); over intervals not short against τ the
        // load's linear interpolation misses that curvature, so the
        // mechanical model carries no evidence for 2τ.
        if step {
            // The learner's block model misses an input step's transients.
            self.learn_quiet_until_ns =
                next.t_ns.saturating_add(3 * self.design.mechanical_time_ns);
        }
        if step && h_ns * 20 > self.design.mechanical_time_ns {
            self.mechanical_quiet_until_ns =
                next.t_ns.saturating_add(2 * self.design.mechanical_time_ns);
        }
        let mechanical_counted = next.t_ns > self.mechanical_quiet_until_ns;
        self.input_change_ms += (du * du - self.input_change_ms) / 256.0;
        let hole = jump
            || self.typical_h_ns > 0
                && (h_ns as f64) > self.design.hole_factor * self.typical_h_ns as f64;
        if !hole {
            // The typical interval follows the stream slowly (1/16 per sample).
            self.typical_h_ns = if self.typical_h_ns == 0 {
                h_ns
            } else {
                self.typical_h_ns + ((h_ns - self.typical_h_ns) >> 4)
            };
        }
        Gaps {
            du,
            step,
            hole,
            mechanical_counted,
        }
    }
}

/// An interval's input change and what it leaves out ([`Bank::gaps`]).
struct Gaps {
    /// u's change over the interval, V.
    du: f64,
    /// The change is a step (against the input's typical change).
    step: bool,
    /// Samples are missing, or the step fell between samples not held.
    hole: bool,
    /// The mechanical models carry evidence over this interval.
    mechanical_counted: bool,
}
