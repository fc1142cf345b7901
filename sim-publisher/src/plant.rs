//! The simulated thruster: the full nonlinear model (16) with the physical
//! faults, integrated with classical RK4 at an internal step of at most
//! [`MAX_INTERNAL_STEP_S`], the control input held between samples.
//!
//! This is the plant, not the observer: it knows the true faults and the
//! true state, and it is what the diagnosis core is scored against.

use fleetdiag_fdi::ThrusterParams;

/// Largest RK4 step, s (the electrical time constant Lm/Rm is 400 µs).
pub const MAX_INTERNAL_STEP_S: f64 = 20e-6;

/// The physical faults acting at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FaultValues {
    /// External shaft torque M̃, N·m (d₁ = −M̃/J).
    pub torque_nm: f64,
    /// Armature-resistance deviation R̃, Ω (d₂ = −R̃ I/Lm).
    pub resistance_ohm: f64,
    /// Speed-sensor error ω̃, rad/s (d_s = ω̃).
    pub speed_bias_rad_s: f64,
}

/// State of the simulated thruster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    /// Parameters of model (16).
    pub params: ThrusterParams,
    /// True shaft speed ω, rad/s.
    pub omega_rad_s: f64,
    /// True armature current I, A.
    pub current_a: f64,
}

impl Plant {
    /// A plant resting at the healthy equilibrium for `input_v` and `eta_m_s`.
    pub fn at_equilibrium(params: ThrusterParams, input_v: f64, eta_m_s: f64) -> Self {
        let (omega_rad_s, current_a) = params.steady_state(input_v, eta_m_s);
        Self {
            params,
            omega_rad_s,
            current_a,
        }
    }

    /// Integrates over [t, t + h] with the input `input_v` held, the vehicle
    /// speed and the faults evaluated continuously at the RK4 stages.
    pub fn advance(
        &mut self,
        t_s: f64,
        h_s: f64,
        input_v: f64,
        eta_m_s: impl Fn(f64) -> f64,
        faults: impl Fn(f64) -> FaultValues,
    ) {
        let steps = (h_s / MAX_INTERNAL_STEP_S).ceil().max(1.0) as usize;
        let dt = h_s / steps as f64;
        let p = self.params;
        let rhs = |t: f64, w: f64, i: f64| {
            let f = faults(t);
            p.derivatives(w, i, input_v, eta_m_s(t), f.torque_nm, f.resistance_ohm)
        };
        let (mut w, mut i) = (self.omega_rad_s, self.current_a);
        for k in 0..steps {
            let t = t_s + k as f64 * dt;
            let (k1w, k1i) = rhs(t, w, i);
            let (k2w, k2i) = rhs(t + 0.5 * dt, w + 0.5 * dt * k1w, i + 0.5 * dt * k1i);
            let (k3w, k3i) = rhs(t + 0.5 * dt, w + 0.5 * dt * k2w, i + 0.5 * dt * k2i);
            let (k4w, k4i) = rhs(t + dt, w + dt * k3w, i + dt * k3i);
            w += dt / 6.0 * (k1w + 2.0 * k2w + 2.0 * k3w + k4w);
            i += dt / 6.0 * (k1i + 2.0 * k2i + 2.0 * k3i + k4i);
        }
        self.omega_rad_s = w;
        self.current_a = i;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rk4_stays_at_equilibrium_and_matches_a_finer_run_under_a_step() {
        let p = ThrusterParams::PAPER;
        let mut plant = Plant::at_equilibrium(p, 5.0, 0.0);
        let start = plant;
        plant.advance(0.0, 0.01, 5.0, |_| 0.0, |_| FaultValues::default());
        assert!((plant.omega_rad_s - start.omega_rad_s).abs() < 1e-9);
        // A voltage step: 20 µs steps vs 2 µs steps agree closely.
        let mut coarse = start;
        let mut fine = start;
        coarse.advance(0.0, 0.01, 6.0, |_| 0.0, |_| FaultValues::default());
        for k in 0..5000 {
            fine.advance(
                k as f64 * 2e-6,
                2e-6,
                6.0,
                |_| 0.0,
                |_| FaultValues::default(),
            );
        }
        assert!((coarse.current_a - fine.current_a).abs() < 1e-9 * fine.current_a.abs());
        assert!((coarse.omega_rad_s - fine.omega_rad_s).abs() < 1e-9 * fine.omega_rad_s.abs());
    }
}
