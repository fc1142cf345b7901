//! The identified sizes: the trackers fed with each block's scaled
//! injections, the kinds' credibility (module docs of `evidence`), and the
//! sizes read at a sample, fused (the sensor) or solved in pairs (two
//! kinds isolated).

use super::{Block, Episode, Evidence, EvidenceDesign, MODELS, PerKind};
use crate::isolation::{DiagnosisState, FaultKind, RESIDUALS};

impl Evidence {
    /// Sizes and standard errors at `t_ns` (extrapolated along the slope).
    ///
    /// With `sensor_isolated`, the speed-sensor error is the one fault, and
    /// SO2's injection measures it too (as g ω̃, module docs): the two
    /// estimates of ω̃, from SO3 and from SO2, are combined by their inverse
    /// variances. Otherwise SO2's injection is a torque and ω̃ is SO3's alone.
    ///
    /// With two kinds isolated, those two are solved jointly from both
    /// residuals' innovations ([`Self::pair_solution`]).
    #[inline]
    pub fn sizes_at(
        &self,
        d: &EvidenceDesign,
        t_ns: i64,
        state: DiagnosisState,
    ) -> (PerKind, PerKind) {
        let dt = (t_ns - self.tracked_at_ns) as f64 * 1e-9;
        let tracked = self.tracked();
        let mut size = tracked.level;
        for (s, slope) in size.iter_mut().zip(&tracked.slope) {
            *s += slope * dt;
        }
        let mut error = self.standard_error;
        match state {
            DiagnosisState::Isolated(FaultKind::SpeedSensor) => {
                let [level, slope, se] = self.fused_speed;
                size[2] = level + slope * dt;
                error[2] = se;
            }
            DiagnosisState::Multiple(set) => {
                if let Some(excluded) = FaultKind::ALL.into_iter().find(|&k| !set.contains(k)) {
                    let from_sensor = !set.contains(FaultKind::Resistance);
                    let (q, variance) = self.residual_innovations(d, &size, from_sensor);
                    if let Some((members, value, se)) = self.pair_solution(excluded, q, variance) {
                        for ((k, v), e) in members.into_iter().zip(value).zip(se) {
                            size[k.column()] = v;
                            error[k.column()] = e;
                        }
                    }
                }
            }
            _ => {}
        }
        (size, error)
    }

    /// q₁ and q₂, the innovations of the residuals' models (17), (18), as
    /// the sizes of the kinds on them say (q₂ from M̃ on (18); q₁ from R̃ on
    /// (17), or from ω̃ when `q1_from_sensor` and SO3 runs on (17) too),
    /// with their variances.
    pub(super) fn residual_innovations(
        &self,
        d: &EvidenceDesign,
        size: &PerKind,
        q1_from_sensor: bool,
    ) -> ([f64; RESIDUALS], [f64; RESIDUALS]) {
        let sig = &self.residual_signature;
        let variance = &self.tracked().variance;
        let speed = FaultKind::SpeedSensor.column();
        let first = if q1_from_sensor && d.kind_model[speed] == d.residual_model[0] {
            speed
        } else {
            FaultKind::Resistance.column()
        };
        let t = FaultKind::Torque.column();
        (
            [size[first] * sig[0][first], size[t] * sig[1][t]],
            [
                variance[first] * sig[0][first] * sig[0][first],
                variance[t] * sig[1][t] * sig[1][t],
            ],
        )
    }

    /// The pair of kinds without `excluded` solved from q₁, q₂:
    /// Σ_k σ_ik θ_k = q_i for the two members k, with σ_ik the innovation of
    /// one unit of kind k on residual i's model. Returns the members, their
    /// sizes and standard errors; None when the two signatures are
    /// (nearly) parallel and the pair is not determined.
    pub(super) fn pair_solution(
        &self,
        excluded: FaultKind,
        q: [f64; RESIDUALS],
        variance: [f64; RESIDUALS],
    ) -> Option<([FaultKind; 2], [f64; 2], [f64; 2])> {
        let mut members = FaultKind::ALL.into_iter().filter(|&k| k != excluded);
        let (a, b) = (members.next()?, members.next()?);
        let sig = &self.residual_signature;
        let m = [
            [sig[0][a.column()], sig[0][b.column()]],
            [sig[1][a.column()], sig[1][b.column()]],
        ];
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        let scale = (m[0][0] * m[1][1]).abs() + (m[0][1] * m[1][0]).abs();
        if det.is_nan() || det.abs() <= 1e-9 * scale {
            return None;
        }
        // M⁻¹ = [[m11, −m01], [−m10, m00]] / det.
        let inv = [
            [m[1][1] / det, -m[0][1] / det],
            [-m[1][0] / det, m[0][0] / det],
        ];
        let value = inv.map(|row| row[0] * q[0] + row[1] * q[1]);
        let se =
            inv.map(|row| (row[0] * row[0] * variance[0] + row[1] * row[1] * variance[1]).sqrt());
        Some(([a, b], value, se))
    }

    /// The per-sample outputs of the block just closed.
    pub(super) fn publish(&mut self) {
        let Episode {
            level,
            slope,
            variance,
            ..
        } = *self.tracked();
        self.standard_error = variance.map(f64::sqrt);
        let speed = FaultKind::SpeedSensor.column();
        let torque = FaultKind::Torque.column();
        self.fused_speed = [level[speed], slope[speed], self.standard_error[speed]];
        let g = self.sensor_gain;
        if g.abs() > 0.0 && variance[torque].is_finite() && variance[speed].is_finite() {
            let from_torque = level[torque] / g;
            let var_torque = variance[torque] / (g * g);
            // Only two estimates that agree are one measurement (a step of
            // ω̃ is an impulse in SO2's injection for a block).
            if (from_torque - level[speed]).powi(2) <= 16.0 * (var_torque + variance[speed]) {
                let w = var_torque / (var_torque + variance[speed]);
                self.fused_speed = [
                    w * level[speed] + (1.0 - w) * from_torque,
                    w * slope[speed] + (1.0 - w) * slope[torque] / g,
                    (w * variance[speed]).sqrt(),
                ];
            }
        }
        self.extrapolating = slope != [0.0; 3] || self.fused_speed[1] != 0.0;
        // Resistance isolated (before isolation: credible) with its tracker
        // running drifts the current's forcing in (18)'s path.
        let resistance = FaultKind::Resistance.column();
        let candidate = match self.isolated {
            Some(kind) => kind == FaultKind::Resistance,
            None => self.sizes.credible[resistance],
        };
        let moves = candidate && self.tracked().trackers[resistance].started();
        self.resistance_rate_per_s = if moves { slope[resistance] } else { 0.0 };
    }

    /// −J*D_s − C*(Ψ(y₁) − Ψ(y₁ − ω̃))/ω̃ of every model at the block's
    /// operating point: the innovation per rad/s of a speed-sensor error
    /// ω̃, by the secant at the tracked ω̃ (the tangent while it is small).
    pub(super) fn sensor_signatures(
        &self,
        d: &EvidenceDesign,
        speed: f64,
        eta: f64,
    ) -> [f64; MODELS] {
        let tracked = self.tracked().level[FaultKind::SpeedSensor.column()];
        let small = 1e-3 * (1.0 + speed.abs());
        let slope = if tracked.is_finite() && tracked.abs() > small {
            (d.params.load_torque(speed, eta) - d.params.load_torque(speed - tracked, eta))
                / tracked
        } else {
            d.params.load_slope(speed, eta)
        };
        d.signatures.map(|s| -s.j_ds - s.c_star * slope)
    }

    /// The innovation of one unit of each kind on model `m`.
    pub(super) fn kind_signatures(
        d: &EvidenceDesign,
        m: usize,
        current: f64,
        sensor: f64,
    ) -> PerKind {
        let s = &d.signatures[m];
        let p = &d.params;
        [s.per_torque, -s.r_star[1] * current / p.lm, sensor]
    }

    /// g of the module docs: the torque SO2 sees of a speed-sensor error
    /// of 1 rad/s, N·m, for the models' sensor signatures `sensor`.
    pub(super) fn torque_per_sensor_error(d: &EvidenceDesign, sensor: &[f64; MODELS]) -> f64 {
        let torque = FaultKind::Torque.column();
        d.estimate_scale[torque] * sensor[d.kind_model[torque]]
    }

    /// The size trackers and the kinds' credibility; returns whether the
    /// sensor alone explains SO2's torque (module docs).
    pub(super) fn track(
        &mut self,
        d: &EvidenceDesign,
        t: f64,
        block: &Block,
        current: f64,
        sensor: &[f64; MODELS],
    ) -> bool {
        for k in 0..3 {
            let span = if k == FaultKind::Resistance.column() {
                block.size_s[k]
            } else {
                t
            };
            if span <= 0.0 {
                continue;
            }
            let r = self.size_block_variance(d, k, span, current).max(1e-300);
            let mean = block.size[k] / span;
            let episode = self.tracked_mut();
            episode.trackers[k].update(mean, r, t, &d.tuning[k]);
            let (level, slope, variance) = episode.trackers[k].estimate();
            episode.level[k] = level;
            episode.slope[k] = slope;
            episode.variance[k] = variance;
        }
        let torque = FaultKind::Torque.column();
        let speed = FaultKind::SpeedSensor.column();
        let g = Self::torque_per_sensor_error(d, sensor);
        self.sensor_gain = g;
        let tracked = self.tracked();
        let se = tracked.variance.map(f64::sqrt);
        let level = tracked.level;
        let predicted = g * level[speed];
        let explains = (level[torque] - predicted).abs()
            <= 4.0 * (se[torque].powi(2) + (g * se[speed]).powi(2)).sqrt() + 0.2 * predicted.abs();
        self.sizes.credible = [0, 1, 2].map(|k| {
            let size = level[k].abs();
            let large = size.is_finite()
                && se[k].is_finite()
                && size >= (3.0 * se[k]).max(0.5 * d.min_size[k]);
            let consistent = if k == speed { explains } else { !explains };
            large && consistent && !tracked.trackers[k].rests_on_one_block()
        });
        explains
    }
}
