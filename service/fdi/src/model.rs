//! The thruster model (16) of the paper: a DC motor driving a screw propeller.
//!
//! ```text
//! ω' = −(kv/J) ω + (km/J) I − M(ω, η)/J + d₁          (16)
//! I' = −(kw/Lm) ω − (Rm/Lm) I + (ku/Lm) u + d₂
//! y₁ = ω + d_s,   y₂ = I
//! M(ω, η) = (k₁ + k₂λ + k₃λ² + k₄λ³) ρ |ω| ω D⁵,   λ = η / (ω D)
//! ```
//!
//! with the faults `d₁ = −M̃/J` (external shaft torque M̃), `d₂ = −R̃ I/Lm`
//! (armature-resistance deviation R̃) and `d_s = ω̃` (speed-sensor error).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::design::{FaultColumn, LinearSystem, NonlinearChannel};

/// Largest magnitude of the advance ratio λ = η/(ωD) used in the load polynomial.
///
/// As ω → 0 with η ≠ 0 the ratio diverges and the cubic term of M grows like
/// η³/(D³|ω|). Real propellers operate at |λ| well below 1 (the advance ratio
/// η/(nD) = 2πλ is typically below 1.5), so the polynomial is only trusted up
/// to this bound and λ is clamped to it. At ω = 0 exactly, M = 0 because of
/// the |ω|ω factor, whatever λ is.
pub const MAX_ADVANCE_RATIO: f64 = 1.0;

/// Parameters of one thruster, SI units, in exactly the TOML shape of the
/// `[thruster]` section. The [`Default`] is the paper's thruster (Section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterParams {
    /// Viscous friction kv, N·m·s/rad.
    pub kv: f64,
    /// Moment of inertia J of the rotor plus the added fluid, kg·m².
    pub j: f64,
    /// Armature resistance Rm, Ω.
    pub rm: f64,
    /// Armature inductance Lm, H.
    pub lm: f64,
    /// Back-EMF coefficient kw, V·s/rad.
    pub kw: f64,
    /// Power-amplifier gain ku, dimensionless (V/V).
    pub ku: f64,
    /// Torque coefficient km, N·m/A.
    pub km: f64,
    /// Propeller diameter D, m.
    pub diameter: f64,
    /// Load polynomial coefficients k₁..k₄, dimensionless.
    pub k: [f64; 4],
    /// Water density ρ, kg/m³.
    pub rho: f64,
}

impl Default for ThrusterParams {
    fn default() -> Self {
        Self::PAPER
    }
}

/// Why a parameter set was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct InvalidParams(pub String);

impl std::fmt::Display for InvalidParams {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "invalid thruster parameters: {}", self.0)
    }
}

impl std::error::Error for InvalidParams {}

impl ThrusterParams {
    /// The thruster of Section 5 of the paper.
    pub const PAPER: ThrusterParams = ThrusterParams {
        kv: 67.5610e-5,
        j: 0.025,
        rm: 0.65,
        lm: 0.00026,
        kw: 0.135,
        ku: 27.71,
        km: 0.135,
        diameter: 0.178,
        k: [0.015, 0.02, 0.0002, -0.02],
        rho: 1030.0,
    };

    /// Checks that every parameter is finite and physically meaningful.
    pub fn validate(&self) -> Result<(), InvalidParams> {
        let positive = [
            ("j", self.j),
            ("rm", self.rm),
            ("lm", self.lm),
            ("kw", self.kw),
            ("ku", self.ku),
            ("km", self.km),
            ("diameter", self.diameter),
            ("rho", self.rho),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(InvalidParams(format!(
                    "{name} = {value} must be finite and > 0"
                )));
            }
        }
        if !(self.kv.is_finite() && self.kv >= 0.0) {
            return Err(InvalidParams(format!(
                "kv = {} must be finite and >= 0",
                self.kv
            )));
        }
        if let Some(bad) = self.k.iter().find(|k| !k.is_finite()) {
            return Err(InvalidParams(format!(
                "load coefficient {bad} is not finite"
            )));
        }
        Ok(())
    }

    /// Propeller load torque M(ω, η) of model (16), N·m.
    ///
    /// `omega_rad_s` is the shaft speed, `eta_m_s` the vehicle speed. The
    /// advance ratio λ = η/(ωD) is clamped to ±1 (`MAX_ADVANCE_RATIO`), which
    /// keeps M bounded and continuous as ω → 0.
    #[inline]
    pub fn load_torque(&self, omega_rad_s: f64, eta_m_s: f64) -> f64 {
        let d = self.diameter;
        let (lambda, _) = self.advance_ratio(omega_rad_s, eta_m_s);
        let poly = self.load_polynomial(lambda);
        let d2 = d * d;
        poly * self.rho * omega_rad_s.abs() * omega_rad_s * d2 * d2 * d
    }

    /// The load torque's two parts, N·m: ρD⁵|ω|ω·k₁ (the load at zero
    /// advance ratio) and ρD⁵|ω|ω·(k₂λ + k₃λ² + k₄λ³) (the advance ratio's
    /// share). They sum to [`Self::load_torque`] up to rounding.
    #[inline]
    pub fn load_torque_parts(&self, omega_rad_s: f64, eta_m_s: f64) -> [f64; 2] {
        let d = self.diameter;
        let (lambda, _) = self.advance_ratio(omega_rad_s, eta_m_s);
        let [k1, k2, k3, k4] = self.k;
        let d2 = d * d;
        let scale = self.rho * omega_rad_s.abs() * omega_rad_s * d2 * d2 * d;
        [
            k1 * scale,
            lambda * (k2 + lambda * (k3 + lambda * k4)) * scale,
        ]
    }

    /// The advance ratio λ = η/(ωD) clamped to ±[`MAX_ADVANCE_RATIO`], and
    /// whether it is inside the clamp (so that it moves with ω).
    #[inline]
    fn advance_ratio(&self, omega_rad_s: f64, eta_m_s: f64) -> (f64, bool) {
        // ω·D can underflow to 0 for a denormal ω (found by the fuzzer):
        // 0/0 is taken as λ = 0, x/0 clamps like any large advance ratio.
        let ratio = eta_m_s / (omega_rad_s * self.diameter);
        if ratio.is_nan() {
            (0.0, true)
        } else {
            (
                ratio.clamp(-MAX_ADVANCE_RATIO, MAX_ADVANCE_RATIO),
                ratio.abs() <= MAX_ADVANCE_RATIO,
            )
        }
    }

    /// P(λ) = k₁ + k₂λ + k₃λ² + k₄λ³ of the load.
    #[inline]
    fn load_polynomial(&self, lambda: f64) -> f64 {
        let [k1, k2, k3, k4] = self.k;
        k1 + lambda * (k2 + lambda * (k3 + lambda * k4))
    }

    /// ∂M/∂ω of [`Self::load_torque`] at (ω, η), N·m·s/rad: with
    /// M = ρD⁵|ω|ω P(λ) and λ = η/(ωD), ∂M/∂ω = ρD⁵|ω|(2P − λP′) where λ is
    /// inside its clamp, 2ρD⁵|ω|P where it is clamped (λ no longer moves).
    #[inline]
    pub fn load_slope(&self, omega_rad_s: f64, eta_m_s: f64) -> f64 {
        let d = self.diameter;
        let (lambda, moving) = self.advance_ratio(omega_rad_s, eta_m_s);
        let poly = self.load_polynomial(lambda);
        let [_, k2, k3, k4] = self.k;
        let slope = if moving {
            k2 + lambda * (2.0 * k3 + lambda * 3.0 * k4)
        } else {
            0.0
        };
        let d2 = d * d;
        (2.0 * poly - lambda * slope) * self.rho * omega_rad_s.abs() * d2 * d2 * d
    }

    /// Right-hand side of model (16) for the plant state `(ω, I)`, with the
    /// physical faults: external torque `torque_nm` (M̃) and resistance
    /// deviation `resistance_ohm` (R̃). Returns `(ω', I')`.
    #[inline]
    pub fn derivatives(
        &self,
        omega_rad_s: f64,
        current_a: f64,
        input_v: f64,
        eta_m_s: f64,
        torque_nm: f64,
        resistance_ohm: f64,
    ) -> (f64, f64) {
        let d1 = -torque_nm / self.j;
        let d2 = -resistance_ohm * current_a / self.lm;
        let omega_dot = -self.kv / self.j * omega_rad_s + self.km / self.j * current_a
            - self.load_torque(omega_rad_s, eta_m_s) / self.j
            + d1;
        let current_dot = -self.kw / self.lm * omega_rad_s - self.rm / self.lm * current_a
            + self.ku / self.lm * input_v
            + d2;
        (omega_dot, current_dot)
    }

    /// The healthy equilibrium `(ω, I)` for a constant input voltage and
    /// vehicle speed, found by Newton's method on ω (I follows from the
    /// electrical equation). Used as the plant's initial state and as the
    /// nominal operating point for default thresholds.
    pub fn steady_state(&self, input_v: f64, eta_m_s: f64) -> (f64, f64) {
        // I = (ku u − kw ω)/Rm; mechanical balance f(ω) = km I − kv ω − M = 0.
        let current = |w: f64| (self.ku * input_v - self.kw * w) / self.rm;
        let balance = |w: f64| self.km * current(w) - self.kv * w - self.load_torque(w, eta_m_s);
        // Stall speed without load as a starting point, then Newton with a
        // numerical derivative and bisection-style damping.
        let mut w = self.ku * input_v / self.kw * 0.5;
        for _ in 0..100 {
            let f = balance(w);
            let step = 1e-6 * (1.0 + w.abs());
            let df = (balance(w + step) - balance(w - step)) / (2.0 * step);
            if df == 0.0 || !df.is_finite() {
                break;
            }
            let next = w - f / df;
            if (next - w).abs() < 1e-12 * (1.0 + w.abs()) {
                w = next;
                break;
            }
            w = next;
        }
        (w, current(w))
    }

    /// The linear part of model (16) in the form (1) of the paper, with
    /// H = I, the load torque as the single nonlinear channel
    /// `C Ψ = (−1/J, 0)ᵀ M(A₁x, η)`, A₁ = (1 0), and the fault columns
    /// D₁ = (1 0)ᵀ, D₂ = (0 1)ᵀ, D_s = (1 0)ᵀ. (The paper writes C = 1/J with
    /// the sign of −M/J kept in (16); here the sign lives in C.)
    pub fn linear_system(&self) -> LinearSystem {
        let f = DMatrix::from_row_slice(
            2,
            2,
            &[
                -self.kv / self.j,
                self.km / self.j,
                -self.kw / self.lm,
                -self.rm / self.lm,
            ],
        );
        let g = DMatrix::from_row_slice(2, 1, &[0.0, self.ku / self.lm]);
        LinearSystem {
            f,
            g,
            nonlinear: vec![NonlinearChannel {
                name: "load torque M(ω, η)",
                c: DVector::from_column_slice(&[-1.0 / self.j, 0.0]),
                a: DVector::from_column_slice(&[1.0, 0.0]),
            }],
            disturbance: DMatrix::zeros(2, 0),
            actuator_faults: vec![
                FaultColumn::new("d1 (shaft torque)", &[1.0, 0.0]),
                FaultColumn::new("d2 (armature resistance)", &[0.0, 1.0]),
            ],
            sensor_faults: vec![FaultColumn::new("ds (speed sensor)", &[1.0, 0.0])],
        }
    }
}

/// A time in seconds as the samples' unit, ns (rounded to the nearest).
#[inline]
pub fn seconds_to_ns(seconds: f64) -> i64 {
    (seconds * 1e9).round() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_values_parse_from_the_documented_toml_shape() {
        #[derive(Deserialize)]
        struct File {
            thruster: ThrusterParams,
        }
        let text = r#"
            [thruster]
            kv = 67.5610e-5   # viscous friction, N·m·s/rad
            j = 0.025         # rotor + added fluid inertia, kg·m²
            rm = 0.65         # armature resistance, Ω
            lm = 0.00026      # armature inductance, H
            kw = 0.135        # back-EMF coefficient, V·s/rad
            ku = 27.71        # power amplifier gain
            km = 0.135        # torque coefficient, N·m/A
            diameter = 0.178  # propeller diameter, m
            k = [0.015, 0.02, 0.0002, -0.02]   # load polynomial k1..k4
            rho = 1030.0      # water density, kg/m³
        "#;
        let file: File = toml::from_str(text).expect("parses");
        assert_eq!(file.thruster, ThrusterParams::PAPER);
        assert!(toml::from_str::<File>("[thruster]\nkv = 1.0\nbogus = 2.0").is_err());
    }

    #[test]
    fn the_load_parts_sum_to_the_load_and_the_first_is_k1s() {
        let p = ThrusterParams::PAPER;
        for (omega, eta) in [(100.0_f64, 0.0), (80.0, 1.5), (-60.0, 2.0), (3.0, 2.0)] {
            let [fixed, advance] = p.load_torque_parts(omega, eta);
            let total = p.load_torque(omega, eta);
            assert!(
                (fixed + advance - total).abs() <= 1e-12 * total.abs(),
                "{omega} {eta}"
            );
            let only_k1 = ThrusterParams {
                k: [p.k[0], 0.0, 0.0, 0.0],
                ..p
            };
            let k1_load = only_k1.load_torque(omega, eta);
            assert!(
                (fixed - k1_load).abs() <= 1e-14 * k1_load.abs(),
                "{omega} {eta}"
            );
        }
        assert_eq!(p.load_torque_parts(50.0, 0.0)[1], 0.0);
    }

    #[test]
    fn load_slope_is_the_derivative_of_the_load_in_speed() {
        for p in [
            ThrusterParams::PAPER,
            ThrusterParams {
                k: [0.012, 0.025, 0.004, -0.018],
                diameter: 0.3,
                ..ThrusterParams::PAPER
            },
        ] {
            // Inside the clamp, both signs of ω and η, and clamped (|η| > |ω|D).
            for (omega, eta) in [
                (100.0_f64, 0.0),
                (80.0, 1.5),
                (-60.0, 2.0),
                (40.0, -3.0),
                (5.0, 2.0),
                (-3.0, -1.0),
            ] {
                let step = 1e-5 * omega.abs();
                let numeric = (p.load_torque(omega + step, eta) - p.load_torque(omega - step, eta))
                    / (2.0 * step);
                let analytic = p.load_slope(omega, eta);
                assert!(
                    (analytic - numeric).abs() <= 1e-6 * numeric.abs().max(1e-9),
                    "ω {omega} η {eta}: {analytic} against {numeric}"
                );
            }
        }
        assert_eq!(ThrusterParams::PAPER.load_slope(0.0, 0.0), 0.0);
        assert_eq!(ThrusterParams::PAPER.load_slope(0.0, 2.0), 0.0);
    }

    #[test]
    fn load_is_bounded_and_continuous_near_zero_speed() {
        let p = ThrusterParams::PAPER;
        assert_eq!(p.load_torque(0.0, 2.0), 0.0);
        let tiny = p.load_torque(1e-9, 2.0);
        assert!(tiny.is_finite() && tiny.abs() < 1e-12, "{tiny}");
        // Odd in ω for η = 0: M = k1 ρ |ω| ω D⁵.
        let m = p.load_torque(100.0, 0.0);
        assert!((m + p.load_torque(-100.0, 0.0)).abs() < 1e-12);
        let expected = 0.015 * 1030.0 * 100.0 * 100.0 * 0.178f64.powi(5);
        assert!((m - expected).abs() < 1e-12 * expected);
    }

    #[test]
    fn steady_state_balances_model_16() {
        let p = ThrusterParams::PAPER;
        let (w, i) = p.steady_state(5.0, 0.0);
        let (dw, di) = p.derivatives(w, i, 5.0, 0.0, 0.0, 0.0);
        assert!(dw.abs() < 1e-9 && di.abs() < 1e-6, "{dw} {di}");
        assert!(w > 50.0 && w < 150.0 && i > 100.0 && i < 250.0, "{w} {i}");
    }

    #[test]
    fn validation_refuses_nonsense() {
        let mut p = ThrusterParams::PAPER;
        p.lm = 0.0;
        assert!(p.validate().is_err());
        p = ThrusterParams::PAPER;
        p.k[2] = f64::NAN;
        assert!(p.validate().is_err());
        assert!(ThrusterParams::PAPER.validate().is_ok());
    }
}
