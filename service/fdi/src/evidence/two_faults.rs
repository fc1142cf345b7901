//! The two-fault evidence of a tracked block (module docs of
//! [`crate::isolation`]): each kind's misfit alone, what changed since the
//! snapshot of the isolated kind, and the pairs' significant members.

use super::{Episode, Evidence, EvidenceDesign, Snapshot};
use crate::isolation::{FaultKind, FaultSet, RESIDUALS, SizeEvidence};

impl Evidence {
    /// The two-fault evidence of the block just tracked (module docs of
    /// [`crate::isolation`]): the misfit of each kind alone, what a change
    /// since the snapshot adds, the pairs' significant members.
    pub(super) fn assess(
        &mut self,
        d: &EvidenceDesign,
        t_ns: i64,
        speed: f64,
        current: f64,
        eta: f64,
        explains: bool,
    ) {
        let slope = d.params.load_slope(speed, eta);
        for (i, sig) in self.residual_signature.iter_mut().enumerate() {
            let m = d.residual_model[i];
            let s = &d.signatures[m];
            *sig = Self::kind_signatures(d, m, current, -s.j_ds - s.c_star * slope);
        }
        let Episode { level, slope, .. } = *self.tracked();
        let (q, variance) = self.residual_innovations(d, &level, false);
        let sig = self.residual_signature;
        // A residual's innovation is significant when it is 3 standard
        // errors and half the smallest fault of a kind it could come from.
        let significant = |i: usize, q: f64, variance: f64, except: usize| {
            let smallest = (0..3)
                .filter(|&k| k != except && sig[i][k] != 0.0)
                .map(|k| (sig[i][k] * d.min_size[k]).abs())
                .fold(f64::INFINITY, f64::min);
            q.is_finite() && q.abs() >= (3.0 * variance.sqrt()).max(0.5 * smallest)
        };
        let (torque, resistance, sensor) = (0, 1, 2);
        let flags = self.flags();
        let extra_torque = {
            let g = self.sensor_gain;
            (level[torque] - g * level[sensor]).abs() >= 0.5 * d.min_size[torque]
        };
        let q_large = [
            significant(0, q[0], variance[0], torque),
            significant(1, q[1], variance[1], resistance),
        ];
        let misfit = [
            flags[0] && q_large[0],
            flags[1] && q_large[1],
            !explains && extra_torque,
        ];
        let mut added = [FaultSet::EMPTY; 3];
        if let Some(kind) = self.isolated {
            let k = kind.column();
            if misfit[k] {
                added[k] = self.added_since_snapshot(d, kind, t_ns, q, variance);
            } else {
                let now = Snapshot {
                    t_ns,
                    kind: Some(kind),
                    q,
                    slope: self.residual_innovations(d, &slope, false).0,
                    variance,
                };
                self.keep_snapshot(now);
            }
        }
        let pair_significant = FaultKind::ALL.map(|excluded| {
            let mut set = FaultSet::EMPTY;
            let from_sensor = excluded == FaultKind::Resistance;
            let (q, variance) = self.residual_innovations(d, &level, from_sensor);
            if let Some((members, value, se)) = self.pair_solution(excluded, q, variance) {
                for ((kind, v), e) in members.into_iter().zip(value).zip(se) {
                    let min = d.min_size[kind.column()];
                    if v.is_finite() && v.abs() >= (3.0 * e).max(0.5 * min) {
                        set = set.with(kind);
                    }
                }
            }
            set
        });
        self.sizes = SizeEvidence {
            credible: self.sizes.credible,
            misfit,
            added,
            pair_significant,
            several: !explains && extra_torque && q_large[0] && q_large[1],
        };
    }

    /// Keeps `now` as the recent snapshot of its kind: both, when the last
    /// ones were of another kind; every 8 blocks the recent one ages.
    fn keep_snapshot(&mut self, now: Snapshot) {
        let blocks = self.blocks;
        let snapshots = &mut self.tracked_mut().snapshots;
        if snapshots[0].kind != now.kind {
            *snapshots = [now; 2];
        } else if blocks % 8 == 0 {
            *snapshots = [now, snapshots[0]];
        }
    }

    /// The kinds other than the isolated `kind` whose signature explains the
    /// change of q₁, q₂ since the older snapshot, `kind`'s own size held
    /// (extrapolated along its slope): Δq = q − σ_k θ_k,before must be
    /// σ_j φ for one φ, component by component within 4 standard errors
    /// (θ_k taken to 2 %) and 20 % of Δq (the sensor's signature is a
    /// tangent).
    pub(super) fn added_since_snapshot(
        &self,
        d: &EvidenceDesign,
        kind: FaultKind,
        t_ns: i64,
        q: [f64; RESIDUALS],
        variance: [f64; RESIDUALS],
    ) -> FaultSet {
        let snapshots = &self.tracked().snapshots;
        let Some(before) = snapshots.iter().rev().find(|s| s.kind == Some(kind)) else {
            return FaultSet::EMPTY;
        };
        let sig = &self.residual_signature;
        let k = kind.column();
        let dt = (t_ns - before.t_ns) as f64 * 1e-9;
        let q_before = [0, 1].map(|i| before.q[i] + before.slope[i] * dt);
        // θ_k before: weighted least squares of q_before on σ_k.
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..RESIDUALS {
            let w = 1.0 / before.variance[i].max(1e-300);
            num += w * sig[i][k] * q_before[i];
            den += w * sig[i][k] * sig[i][k];
        }
        let theta = if den > 0.0 { num / den } else { 0.0 };
        let change = [0, 1].map(|i| q[i] - sig[i][k] * theta);
        // The held size is known to its errors and to 2 % of itself (it
        // moves a little with the operating point).
        let change_var =
            [0, 1].map(|i| variance[i] + before.variance[i] + (0.02 * sig[i][k] * theta).powi(2));
        let mut added = FaultSet::EMPTY;
        for other in FaultKind::ALL.into_iter().filter(|&j| j != kind) {
            let j = other.column();
            let (mut num, mut den) = (0.0, 0.0);
            for i in 0..RESIDUALS {
                let w = 1.0 / (change_var[i] + (0.2 * change[i]).powi(2)).max(1e-300);
                num += w * sig[i][j] * change[i];
                den += w * sig[i][j] * sig[i][j];
            }
            if den <= 0.0 {
                continue;
            }
            let phi = num / den;
            let fits = (0..RESIDUALS).all(|i| {
                let residual = change[i] - sig[i][j] * phi;
                residual.abs() <= 4.0 * change_var[i].sqrt() + 0.2 * change[i].abs()
            });
            let large = phi.abs() >= 0.5 * d.min_size[j];
            if fits && large {
                added = added.with(other);
            }
        }
        added
    }
}
