//! The numerical kernel of one sample interval: the scalar reduced models
//! (17), (18) and SO3's, their innovations over an interval (module docs of
//! [`crate::discrete`]), and the reference drifts of the residual tests.

use crate::config::BankConfig;
use crate::design::ReducedModel;
use crate::discrete::{PathIntegrals, PhiTable, channel_orders, channel_weights_with};
use crate::isolation::RESIDUALS;
use crate::model::{ThrusterParams, seconds_to_ns};

/// Runtime form of a one-dimensional reduced model for the two-channel
/// thruster: z = R*y, z' = αz + (J* − αR*)y + G*u + C*Ψ + q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ScalarModel {
    pub(super) r_star: [f64; 2],
    pub(super) alpha: f64,
    pub(super) j_perp: [f64; 2],
    pub(super) g_star: f64,
    pub(super) c_star: f64,
}

impl ScalarModel {
    pub(super) fn from_design(m: &ReducedModel) -> Self {
        let r = [m.r_star[0], m.r_star[1]];
        let norm2 = r[0] * r[0] + r[1] * r[1];
        let alpha = (m.j_star[0] * r[0] + m.j_star[1] * r[1]) / norm2;
        Self {
            r_star: r,
            alpha,
            j_perp: [m.j_star[0] - alpha * r[0], m.j_star[1] - alpha * r[1]],
            g_star: m.g_star[0],
            c_star: m.c_star.first().copied().unwrap_or(0.0),
        }
    }

    /// The innovation rate q over one interval in the form the module docs
    /// of [`crate::discrete`] derive it; `drift[j]` is the known drift c₁ of
    /// channel j's forcing over the interval. The step uses the same linear
    /// form expanded once per interval ([`Self::innovation_row`]); this one
    /// is its reference in the tests.
    #[cfg(test)]
    pub(super) fn innovation(
        &self,
        c: &IntervalCoefficients,
        prev: &Point,
        next: &Point,
        drift: &[f64; 2],
        psi_slope: f64,
    ) -> f64 {
        let z0 = self.r_star[0] * prev.y[0] + self.r_star[1] * prev.y[1];
        let z1 = self.r_star[0] * next.y[0] + self.r_star[1] * next.y[1];
        let beta0 = self.j_perp[0] * prev.y[0]
            + self.j_perp[1] * prev.y[1]
            + self.g_star * prev.u
            + self.c_star * prev.psi;
        let paths = self.j_perp[0]
            * (c.w_delta[0] * (next.y[0] - prev.y[0]) + c.w_drift[0] * drift[0])
            + self.j_perp[1] * (c.w_delta[1] * (next.y[1] - prev.y[1]) + c.w_drift[1] * drift[1]);
        let ramp = self.c_star * (next.psi - prev.psi) * c.gamma_ramp;
        // Ψ follows the speed's path, not a straight line in time, and so
        // does the current's back-EMF.
        let bend = c.w_drift[0] * drift[0]
            + c.w_settle[0] * (next.y[1] - prev.y[1])
            + c.w_settle[1] * drift[1];
        let curvature =
            (self.c_star * psi_slope + self.j_perp[1] * c.current_per_speed) * bend * c.bend_factor;
        (z1 - c.decay * z0 - c.gamma * beta0 - paths - ramp - curvature) * c.inv_gamma
    }
}

/// The innovation q of a model is linear in the interval's end points, so
/// its formula (module docs of [`crate::discrete`]) is expanded once per
/// interval length into one coefficient per term of [`innovation_terms`]:
/// the step then takes a dot product instead of the nested form. Rounding
/// differs from the nested form's only in the last digits (bank/tests.rs
/// bounds it).
impl ScalarModel {
    pub(super) fn innovation_row(
        &self,
        c: &IntervalCoefficients,
        input: &[f64; 2],
    ) -> [f64; INNOVATION_TERMS] {
        let [r0, r1] = self.r_star;
        let [j0, j1] = self.j_perp;
        let g = c.gamma;
        let psi_ramp = self.c_star * c.gamma_ramp;
        // Γ q = z(h) − e^{αh} z(0) − Γ β(0) − Σ_j J⊥_j (W_Δ,j Δy_j + W_c,j c₁,j) − C* Γ₁ ΔΨ
        //       − (C* Ψ_ω + J⊥_I κ) (W_c,ω c₁,ω + F_ωI (U_Δ ΔI + U_c c₁,I))
        // The current's quasi-static reaction κ·(ω − chord) to the speed's
        // bend, through J⊥_I: the bend's weights times −J⊥_I κ.
        let reaction = -j1 * c.current_per_speed * c.bend_factor;
        let row = [
            r0 - j0 * c.w_delta[0],
            r1 - j1 * c.w_delta[1] + reaction * c.w_settle[0],
            -c.decay * r0 - g * j0 + j0 * c.w_delta[0],
            -c.decay * r1 - g * j1 + j1 * c.w_delta[1] - reaction * c.w_settle[0],
            -g * self.g_star,
            -g * self.c_star + psi_ramp,
            -psi_ramp,
            -j0 * c.w_drift[0] + reaction * c.w_drift[0],
            -j1 * c.w_drift[1] + reaction * c.w_settle[1],
            // u ramping by λΔu over the interval: G* Γ₁ in the model's own
            // integral and G_j in each channel's forcing drift.
            -(self.g_star * c.gamma_ramp
                + j0 * c.w_drift[0] * input[0]
                + j1 * c.w_drift[1] * input[1]),
            // Ψ's departure from its chord along the speed's curved path.
            -self.c_star * c.w_drift[0] * c.bend_factor,
            -self.c_star * c.w_settle[0] * c.bend_factor,
            -self.c_star * c.w_settle[1] * c.bend_factor,
        ];
        row.map(|coefficient| coefficient * c.inv_gamma)
    }
}

/// Terms of the innovation's linear form, in this order: y(h) (2), y(0)
/// (2), u(0), Ψ(0), Ψ(h), the channels' drifts c₁ (2), λΔu, the part
/// of the next sample's input change applied over the interval
/// ([`InputPath`](crate::config::InputPath)), and Ψ_ω times c₁,ω, ΔI and c₁,I: the load's slope in
/// the shaft speed times what bends the speed's path between the samples,
/// which carries Ψ along that path instead of a chord in time (module docs
/// of [`crate::discrete`]).
pub(super) const INNOVATION_TERMS: usize = 13;

/// Index of λΔu in [`innovation_terms`].
pub(super) const RAMP_TERM: usize = 9;

/// Indices of the current's drift c₁,I in [`innovation_terms`]: alone, and
/// times the load's slope Ψ_ω.
pub(super) const CURRENT_DRIFT_TERMS: [usize; 2] = [8, 12];

/// The terms of [`ScalarModel::innovation_row`] for one interval.
#[inline]
pub(super) fn innovation_terms(
    prev: &Point,
    next: &Point,
    drift: &[f64; 2],
    ramp: f64,
    psi_slope: f64,
) -> [f64; INNOVATION_TERMS] {
    [
        next.y[0],
        next.y[1],
        prev.y[0],
        prev.y[1],
        prev.u,
        prev.psi,
        next.psi,
        drift[0],
        drift[1],
        ramp,
        psi_slope * drift[0],
        psi_slope * (next.y[1] - prev.y[1]),
        psi_slope * drift[1],
    ]
}

/// Interval constants of one model for one sample interval h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct IntervalCoefficients {
    pub(super) decay: f64,
    pub(super) gamma: f64,
    pub(super) inv_gamma: f64,
    pub(super) gamma_ramp: f64,
    /// [`channel_weights`](crate::discrete::channel_weights) of both channels.
    pub(super) w_delta: [f64; 2],
    pub(super) w_drift: [f64; 2],
    /// F_ωI (U_Δ, U_c) of [`PathIntegrals::settling_weights`]: the current's path in
    /// the speed's, read by the load's term (0 for a model without C*, or
    /// where the current is not the faster channel).
    pub(super) w_settle: [f64; 2],
    /// κ = −F_Iω/F_II where the current settles within the interval: its
    /// quasi-static departure per rad/s of the speed's departure from its
    /// chord (−kw/Rm), A·s/rad; 0 where [`Self::w_settle`] is.
    pub(super) current_per_speed: f64,
    /// [`bend_factor`] of h/τ, τ the shaft's closed-loop time constant
    /// (1 where [`Self::w_settle`] is 0).
    pub(super) bend_factor: f64,
}

/// The interval constants of model `m` for an interval of `h` s; `f` is
/// the F of (1) whose diagonal sets the channels' inter-sample paths, and
/// `shaft_rate_per_s` the shaft's closed-loop rate ([`shaft_rate_per_s`]).
#[cfg(test)]
pub(super) fn interval_coefficients(
    m: &ScalarModel,
    f: &[[f64; 2]; 2],
    h: f64,
    shaft_rate_per_s: f64,
) -> IntervalCoefficients {
    let channels = channel_tables(f, h, &IntervalSharing::default());
    interval_coefficients_with(m, f, h, &channels, None, shaft_rate_per_s)
}

/// Both channels' φ tables of f h for one interval, and the φ orders of
/// αh their weights read: shared by every model's
/// [`interval_coefficients_with`].
#[derive(Debug, Clone, Copy)]
pub(super) struct ChannelTables {
    of_f: [PhiTable; 2],
    alpha_orders: usize,
}

/// Which tables of an interval serve more than one purpose: computed once
/// per design ([`IntervalSharing::of`]), exact because equal inputs give
/// equal bits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct IntervalSharing {
    /// The earlier model identical to this one, whose coefficients it
    /// takes (SO3's model is (17)'s when R* D_s = 0 holds for (17)).
    pub(super) twin: [Option<usize>; 3],
    /// The channel j with F_jj equal to the model's α: the channel's table
    /// of f h is then the model's table of αh.
    pub(super) alpha_channel: [Option<usize>; 3],
}

impl IntervalSharing {
    pub(super) fn of(models: &[ScalarModel; 3], f: &[[f64; 2]; 2]) -> Self {
        let mut sharing = Self::default();
        for (i, m) in models.iter().enumerate() {
            sharing.twin[i] = models[..i].iter().position(|earlier| earlier == m);
            sharing.alpha_channel[i] = (0..2).find(|&j| f[j][j].to_bits() == m.alpha.to_bits());
        }
        sharing
    }

    /// Whether some model reads channel j's table as its table of αh.
    fn serves_alpha(&self, j: usize) -> bool {
        self.alpha_channel.contains(&Some(j))
    }
}

/// The [`ChannelTables`] for an interval of `h` s, each filled to the
/// orders of αh the weights read; a channel whose table is also a model's
/// table of αh ([`IntervalSharing`]) has its eˣ too.
#[inline]
pub(super) fn channel_tables(
    f: &[[f64; 2]; 2],
    h: f64,
    sharing: &IntervalSharing,
) -> ChannelTables {
    let fh = [f[0][0] * h, f[1][1] * h];
    // The settling weights read φ₃ of αh (to φ₅ in their Taylor form).
    let alpha_orders = channel_orders(fh[0]).max(channel_orders(fh[1])).max(3);
    // A channel's own weights read its φ₁ … φ₃; its eˣ only where it is
    // also a model's table of αh. Every table goes to the same order, so
    // that its φ₃ has the same bits whether it is shared or not.
    let table = |j: usize| {
        if sharing.serves_alpha(j) {
            PhiTable::new(fh[j], alpha_orders)
        } else {
            PhiTable::without_exp(fh[j], alpha_orders)
        }
    };
    ChannelTables {
        of_f: [table(0), table(1)],
        alpha_orders,
    }
}

/// The interval constants of model `m` from the channels' tables
/// ([`channel_tables`]): each φ of αh evaluated once; `alpha_channel` is
/// the channel whose table is the model's table of αh, if any.
pub(super) fn interval_coefficients_with(
    m: &ScalarModel,
    f: &[[f64; 2]; 2],
    h: f64,
    channels: &ChannelTables,
    alpha_channel: Option<usize>,
    shaft_rate_per_s: f64,
) -> IntervalCoefficients {
    let of_alpha = match alpha_channel {
        Some(j) => channels.of_f[j],
        None => PhiTable::new(m.alpha * h, channels.alpha_orders),
    };
    let w0 = channel_weights_with(m.alpha, f[0][0], h, &of_alpha, &channels.of_f[0]);
    let current_faster = f[1][1].abs() > f[0][0].abs();
    let settles = m.c_star != 0.0 && current_faster;
    let current = PathIntegrals {
        alpha: m.alpha,
        f: f[1][1],
        h,
        of_alpha: &of_alpha,
        of_f: &channels.of_f[1],
    };
    // The current's eˣ integral, shared by its weights and its settling's.
    let exp = (settles && (f[1][1] * h).abs() >= 1e-3).then(|| current.exp_integral());
    let w1 = current.channel_weights(exp);
    let gamma = h * of_alpha.phi(1);
    let (w_settle, current_per_speed, bend) = if settles {
        let (u_delta, u_drift) = current.settling_weights(exp);
        (
            [f[0][1] * u_delta, f[0][1] * u_drift],
            -f[1][0] / f[1][1],
            bend_factor(h * shaft_rate_per_s),
        )
    } else {
        ([0.0; 2], 0.0, 1.0)
    };
    IntervalCoefficients {
        decay: of_alpha.exp,
        gamma,
        inv_gamma: 1.0 / gamma,
        gamma_ramp: h * of_alpha.phi(2),
        w_delta: [w0.0, w1.0],
        w_drift: [w0.1, w1.1],
        w_settle,
        current_per_speed,
        bend_factor: bend,
    }
}

/// What the bank keeps of the previous sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Point {
    pub(super) t_ns: i64,
    pub(super) y: [f64; 2],
    pub(super) u: f64,
    pub(super) psi: f64,
}

/// Index of the models: r₁ model (17), r₂ model (18), and the model of SO3.
pub(super) const MODEL_R1: usize = 0;
pub(super) const MODEL_R2: usize = 1;
pub(super) const MODEL_SO3: usize = 2;

/// Index of the sliding mode observers (and of the estimates they give):
/// SO2 identifies the torque M̃, SO1 the resistance R̃, SO3 the speed error ω̃.
pub(super) const SO2_TORQUE: usize = 0;
pub(super) const SO1_RESISTANCE: usize = 1;
pub(super) const SO3_SPEED: usize = 2;

/// R* with entries at the synthesis's rounding level (|x| < 10⁻⁹ of a
/// row normalised to a unit entry) as the structural zeros they are: a
/// model invariant to a fault has R*D = 0 for it, not 2·10⁻¹⁶.
pub(super) fn structural_r_star(r_star: [f64; 2]) -> [f64; 2] {
    r_star.map(|x| if x.abs() < 1e-9 { 0.0 } else { x })
}

/// Half the innovation of the smallest fault each residual must see, at
/// the nominal operating point (steady state at the nominal input): the
/// reference drift of each residual's CUSUM (`sequential.rs`).
pub(super) fn reference_drifts(
    params: &ThrusterParams,
    config: &BankConfig,
    models: &[ScalarModel; 3],
) -> [f64; RESIDUALS] {
    let det = &config.detection;
    let (omega0, current0) = params.steady_state(det.nominal_input_v, 0.0);
    let mut out = [f64::INFINITY; RESIDUALS];
    for (i, m) in models.iter().take(RESIDUALS).enumerate() {
        // q of each fault at its minimum size: actuator faults enter as R*D d.
        // The invariant model's rounding-level entry would otherwise be its
        // smallest fault wherever I₀/Lm is large (R̃I/Lm times 2·10⁻¹⁶).
        let d1 = -det.min_torque_nm / params.j;
        let d2 = -det.min_resistance_ohm * current0 / params.lm;
        let r_star = structural_r_star(m.r_star);
        let torque = r_star[0] * d1;
        let resistance = r_star[1] * d2;
        // A sensor error ω̃ shifts y₁: q = −J*D_s ω̃ − C*(Ψ(ω+ω̃) − Ψ(ω)).
        let w = det.min_speed_bias_rad_s;
        let j_ds = m.alpha * m.r_star[0] + m.j_perp[0];
        let sensor = -j_ds * w
            - m.c_star * (params.load_torque(omega0 + w, 0.0) - params.load_torque(omega0, 0.0));
        for q in [torque, resistance, sensor] {
            if q.abs() > 1e-12 {
                out[i] = out[i].min(0.5 * q.abs());
            }
        }
    }
    out
}

/// The shaft's time constant J/(kv + ∂M/∂ω) at the nominal operating
/// point, ns (capped at 1 s).
pub(super) fn mechanical_time_ns(params: &ThrusterParams, input_v: f64) -> i64 {
    let tau = params.j / shaft_damping(params, input_v).max(1e-12);
    seconds_to_ns(tau.min(1.0))
}

/// kv + ∂M/∂ω at the nominal operating point (steady state at `input_v`,
/// η = 0), N·m·s/rad: the shaft's own damping, without the back-EMF's.
fn shaft_damping(params: &ThrusterParams, input_v: f64) -> f64 {
    let (omega, _) = params.steady_state(input_v, 0.0);
    params.kv + params.load_slope(omega, 0.0)
}

/// How much the shaft's own response shortens its bend over an interval:
/// the speed's departure from its chord under a forcing that ramps over
/// the interval, integrated, with the closed loop's pole −1/τ (load and
/// back-EMF: the departure feeds back through both) over the same without
/// it, for x = h/τ:
///
/// ```text
/// r(x) = (6x eˣ + 6x − 12eˣ + 12) / (x²(eˣ − 1)) = 1 − x²/60 + x⁴/2520 − …
/// ```
///
/// (even in x; 0.98 at x = 1, 0.94 at x = 2, 6/x far out). The series
/// below x = 1, where the closed form cancels.
pub(super) fn bend_factor(x: f64) -> f64 {
    let x = x.abs();
    if x < 1.0 {
        // To x¹², within 5·10⁻¹² at x = 1.
        let y = x * x;
        1.0 + y
            * (-1.0 / 60.0
                + y * (1.0 / 2520.0
                    + y * (-1.0 / 100_800.0
                        + y * (1.0 / 3_991_680.0
                            + y * (-691.0 / 108_972_864_000.0 + y / 6_227_020_800.0)))))
    } else if x < 40.0 {
        let e = x.exp();
        (6.0 * x * e + 6.0 * x - 12.0 * e + 12.0) / (x * x * (e - 1.0))
    } else {
        // eˣ would overflow past x ≈ 709 (a long gap); e⁻⁴⁰ is below f64's reach.
        (6.0 - 12.0 / x) / x
    }
}

/// 1/τ of the shaft at the nominal operating point (steady state at
/// `input_v`, η = 0), the current settled: (kv + ∂M/∂ω + km kw/Rm)/J, 1/s.
pub(super) fn shaft_rate_per_s(params: &ThrusterParams, input_v: f64) -> f64 {
    let rate = (shaft_damping(params, input_v) + params.km * params.kw / params.rm) / params.j;
    if rate.is_finite() { rate.max(0.0) } else { 0.0 }
}
