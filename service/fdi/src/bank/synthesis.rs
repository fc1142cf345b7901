//! [`BankDesign`]: everything about a bank that follows from the model and
//! the configuration, synthesised once per model (Sections 2–4).

use crate::commissioning::LearnerDesign;
use crate::config::{BankConfig, Detection, FixedGain, InputPath, SampleLimits, SlidingGain};
use crate::design::{FaultRef, LinearSystem, RANK_TOLERANCE, ReducedModel, SyndromeMatrix};
use crate::evidence::{EvidenceDesign, ModelSignature};
use crate::isolation::{IsolationTiming, RESIDUALS};
use crate::model::{ThrusterParams, seconds_to_ns};
use crate::tracking::TrackerTuning;
use std::sync::Arc;

use super::kernel::*;
use super::sliding::*;
use super::types::*;

/// Everything about a bank that follows from the thruster's model and the
/// configuration alone: the synthesised reduced models (17), (18) and SO3's,
/// the gain laws checked against Theorems 1–2, the syndrome and the initial
/// thresholds. Built once per model and shared (an [`Arc`]) by every bank of
/// that model, so that a new thruster costs no synthesis and each bank keeps
/// only its own state.
#[derive(Debug)]
pub struct BankDesign {
    pub(super) config: Arc<BankConfig>,
    /// What the step reads of the configuration at every sample, kept here
    /// (the configuration is shared, one pointer away).
    pub(super) limits: SampleLimits,
    pub(super) min_current_a: f64,
    /// 1/Lm, 1/H: a moving resistance's drift of (18)'s current path.
    pub(super) inv_lm: f64,
    pub(super) models: [ScalarModel; 3],
    /// F and C of (1) for the inter-sample paths of the channels (u is held,
    /// so G adds no drift).
    pub(super) f: [[f64; 2]; 2],
    /// Which of an interval's tables and models are shared.
    pub(super) interval_sharing: IntervalSharing,
    /// G of (1): the input's entry in each channel.
    pub(super) g_input: [f64; 2],
    pub(super) input_path: InputPath,
    /// `F[j][i]` when channel j's drift carries the other channel i's change
    /// (only when i is the slower channel, module docs of `discrete`).
    pub(super) cross_drift: [Option<f64>; 2],
    pub(super) c_psi: [f64; 2],
    /// SO2 (torque), SO1 (resistance), SO3 (speed bias).
    pub(super) sliding: [SlidingObserver; 3],
    /// From v_eq − Ke to the physical estimate: −J/D*₁ (torque),
    /// −Lm/D*₂ (resistance, before dividing by I), −1/(J*D_s) (speed bias).
    pub(super) estimate_scale: [f64; 3],
    pub(super) syndrome: SyndromeMatrix,
    pub(super) evidence: EvidenceDesign,
    pub(super) timing: IsolationTiming,
    pub(super) hole_factor: f64,
    /// Which models are mechanical: not driven by u (G* = 0) but by the load.
    pub(super) mechanical: [bool; 3],
    /// The shaft's time constant J/(kv + ∂M/∂ω) at the nominal point, ns.
    pub(super) mechanical_time_ns: i64,
    /// The shaft's closed-loop rate with the current's back-EMF,
    /// (kv + ∂M/∂ω + km kw/Rm)/J at the nominal point, 1/s: how much its
    /// own response shortens the speed's bend (`kernel::bend_factor`).
    pub(super) shaft_rate_per_s: f64,
    /// The current's response to an input step, ku/Rm, A/V, and its time
    /// constant Lm/Rm, s: the transient an Lm error falsifies.
    pub(super) step_current_a_per_v: f64,
    /// kw/Rm: the steady current's change per rad/s of speed, A·s/rad.
    pub(super) current_per_speed_a_s: f64,
    pub(super) electrical_time_s: f64,
    pub(super) inductance_tolerance: f64,
    pub(super) max_gap_ns: i64,
    pub(super) warmup_ns: i64,
}

impl BankDesign {
    /// Synthesises the reduced models (17), (18) and SO3's model from the
    /// thruster's matrices, checks the gains against the envelope and
    /// derives the thresholds.
    pub fn new(params: ThrusterParams, config: BankConfig) -> Result<Arc<Self>, BankError> {
        Self::with_config(params, Arc::new(config))
    }

    /// [`Self::new`] on a configuration shared with other designs: a
    /// commissioned model keeps its datasheet's (432 bytes per bank).
    pub(crate) fn with_config(
        params: ThrusterParams,
        config: Arc<BankConfig>,
    ) -> Result<Arc<Self>, BankError> {
        params.validate().map_err(BankError::Params)?;
        crate::config::validate_config(&config)?;
        let system = params.linear_system();
        let DiagnosticModels {
            m17,
            m18,
            m_sensor,
            syndrome,
        } = DiagnosticModels::synthesise(&system)?;
        let models = [
            ScalarModel::from_design(&m17),
            ScalarModel::from_design(&m18),
            ScalarModel::from_design(&m_sensor),
        ];
        let sensor_model = if m_sensor.r_star == m17.r_star {
            MODEL_R1
        } else {
            MODEL_SO3
        };

        // |D* d| bounds over the envelope: d₁ = −M̃/J, d₂ = −R̃I/Lm, d_s = ω̃.
        let d_torque = m18.d_star[0];
        let d_resistance = m17.d_star[1];
        let jd_s = m_sensor.j_star_d_s[0];
        let sliding = sliding_observers(
            &params,
            &config,
            [d_torque, d_resistance, jd_s],
            sensor_model,
        )?;

        let reference = reference_drifts(&params, &config, &models);
        let det = config.detection;
        let (f_rows, cross_drift) = channel_drifts(&system);
        let c = &system.nonlinear[0].c;
        let estimate_scale = [-params.j / d_torque, -params.lm / d_resistance, -1.0 / jd_s];
        let evidence = evidence_design(
            &params,
            &config,
            &models,
            [sliding[0].model, sliding[1].model, sliding[2].model],
            reference,
            estimate_scale,
        );
        Ok(Arc::new(Self {
            models,
            f: f_rows,
            interval_sharing: IntervalSharing::of(&models, &f_rows),
            g_input: [system.g[(0, 0)], system.g[(1, 0)]],
            input_path: config.observers.input_path,
            cross_drift,
            c_psi: [c[0], c[1]],
            sliding,
            estimate_scale,
            syndrome,
            evidence,
            timing: isolation_timing(&det),
            hole_factor: det.hole_factor,
            mechanical: mechanical_models(&system, &models),
            mechanical_time_ns: mechanical_time_ns(&params, det.nominal_input_v),
            shaft_rate_per_s: shaft_rate_per_s(&params, det.nominal_input_v),
            step_current_a_per_v: params.ku / params.rm,
            current_per_speed_a_s: params.kw / params.rm,
            electrical_time_s: params.lm / params.rm,
            inductance_tolerance: det.inductance_tolerance,
            max_gap_ns: seconds_to_ns(det.max_gap_s),
            warmup_ns: seconds_to_ns(det.warmup_s),
            limits: config.limits,
            min_current_a: config.observers.min_current_a,
            inv_lm: 1.0 / params.lm,
            // Last: the fields above read it.
            config,
        }))
    }

    /// The thruster parameters (kept once, in the evidence's design).
    pub fn params(&self) -> &ThrusterParams {
        &self.evidence.params
    }

    /// What the commissioning and drift learner reads of this design.
    pub(super) fn learner(&self) -> LearnerDesign<'_> {
        LearnerDesign::new(
            self.params(),
            &self.config,
            self.models[MODEL_R1].r_star[1],
            self.models[MODEL_R2].r_star[0],
        )
    }

    /// The configuration.
    pub fn config(&self) -> &BankConfig {
        &self.config
    }
}

/// The isolation logic's hold times, ns.
fn isolation_timing(det: &Detection) -> IsolationTiming {
    IsolationTiming {
        debounce_ns: seconds_to_ns(det.debounce_s),
        clear_after_ns: seconds_to_ns(det.clear_after_s),
        relabel_ns: seconds_to_ns(det.relabel_s),
    }
}

/// F of (1) by rows, and for each channel j the entry F[j][i] through
/// which the other channel i's change drifts it, when i is the slower
/// channel (module docs of `discrete`).
fn channel_drifts(system: &LinearSystem) -> ([[f64; 2]; 2], [Option<f64>; 2]) {
    let f = &system.f;
    let f_rows = [[f[(0, 0)], f[(0, 1)]], [f[(1, 0)], f[(1, 1)]]];
    let cross_drift = [0usize, 1].map(|j| {
        let i = 1 - j;
        (f[(i, i)].abs() < f[(j, j)].abs()).then_some(f[(j, i)])
    });
    (f_rows, cross_drift)
}

/// Which models are mechanical: no input (G* = 0; zero at the synthesis'
/// rounding level is a structural zero) but the load (C* ≠ 0).
fn mechanical_models(system: &LinearSystem, models: &[ScalarModel; 3]) -> [bool; 3] {
    let input = system.g[(0, 0)].abs() + system.g[(1, 0)].abs();
    models.map(|m| m.g_star.abs() <= 1e-9 * input && m.c_star.abs() > 0.0)
}

/// A sliding mode observer's gain law (Theorems 1–2): a fixed gain is
/// checked against the envelope's bound `bound` (`holds` says it in
/// words); otherwise the gain adapts, `gain_margin` times the bound, per
/// ampere when `per_ampere_scale` is given (SO1).
fn gain_law(
    which: &'static str,
    cfg: &SlidingGain,
    d_star: f64,
    bound: f64,
    holds: String,
    per_ampere_scale: Option<f64>,
    gain_margin: f64,
) -> Result<GainLaw, BankError> {
    match cfg.fixed {
        Some(FixedGain { g, delta }) => {
            if g.partial_cmp(&bound) != Some(std::cmp::Ordering::Greater) {
                return Err(BankError::Gain {
                    observer: which,
                    gain: g,
                    required: bound,
                    theorem: if which.starts_with("SO3") { 2 } else { 1 },
                    holds,
                });
            }
            Ok(GainLaw::Fixed {
                gain: g * d_star.abs(),
                delta,
            })
        }
        None => Ok(match per_ampere_scale {
            Some(per_a) => GainLaw::Adaptive {
                scale: gain_margin * d_star.abs() * per_a,
                per_ampere: true,
                time_constant_s: 1.0 / cfg.bandwidth_per_s,
            },
            None => GainLaw::Adaptive {
                scale: gain_margin * d_star.abs() * bound,
                per_ampere: false,
                time_constant_s: 1.0 / cfg.bandwidth_per_s,
            },
        }),
    }
}

/// SO2 (torque, eq. 22), SO1 (resistance, eq. 20) and SO3 (speed sensor,
/// eq. 24), with `d_star` = [D*₁ of (18), D*₂ of (17), J*D_s of SO3's model].
fn sliding_observers(
    params: &ThrusterParams,
    config: &BankConfig,
    d_star: [f64; 3],
    sensor_model: usize,
) -> Result<[SlidingObserver; 3], BankError> {
    let env = config.envelope;
    let gains = config.observers;
    let i_max = env.current_limit_a(params);
    let [d_torque, d_resistance, jd_s] = d_star;
    let law = |which, cfg, d_star, bound, holds, per_ampere_scale| {
        gain_law(
            which,
            cfg,
            d_star,
            bound,
            holds,
            per_ampere_scale,
            gains.gain_margin,
        )
    };
    let torque_bound = env.max_torque_nm / params.j;
    let resistance_bound = env.max_resistance_ohm * i_max / params.lm;
    Ok([
        SlidingObserver {
            model: MODEL_R2,
            law: law(
                "SO2 (torque, eq. 22)",
                &gains.torque,
                d_torque,
                torque_bound,
                format!(
                    "M~ = {} N·m: |d1| = M~/J = {torque_bound:.6}",
                    env.max_torque_nm
                ),
                None,
            )?,
        },
        SlidingObserver {
            model: MODEL_R1,
            law: law(
                "SO1 (resistance, eq. 20)",
                &gains.resistance,
                d_resistance,
                resistance_bound,
                format!(
                    "R~ = {} Ω at I = {i_max:.1} A: |d2| = R~·I/Lm = {resistance_bound:.6}",
                    env.max_resistance_ohm
                ),
                Some(env.max_resistance_ohm / params.lm),
            )?,
        },
        SlidingObserver {
            model: sensor_model,
            law: law(
                "SO3 (speed sensor, eq. 24)",
                &gains.speed_bias,
                jd_s,
                env.max_speed_bias_rad_s,
                format!("ω~ = {} rad/s", env.max_speed_bias_rad_s),
                None,
            )?,
        },
    ])
}

/// The evidence's constants: the models' sensor signatures, the reference
/// drifts, and the trackers' tuning from `identification` and the smallest
/// faults (module docs of `tracking.rs`).
pub(super) fn evidence_design(
    params: &ThrusterParams,
    config: &BankConfig,
    models: &[ScalarModel; 3],
    kind_model: [usize; 3],
    reference: [f64; RESIDUALS],
    estimate_scale: [f64; 3],
) -> EvidenceDesign {
    let det = &config.detection;
    let id = &config.identification;
    let min_size = [
        det.min_torque_nm,
        det.min_resistance_ohm,
        det.min_speed_bias_rad_s,
    ];
    let gains = &config.observers;
    let bandwidth = [
        gains.torque.bandwidth_per_s,
        gains.resistance.bandwidth_per_s,
        gains.speed_bias.bandwidth_per_s,
    ];
    let tuning = [0, 1, 2].map(|k| {
        let min = min_size[k];
        TrackerTuning {
            level_rate: min * min / id.level_drift_time_s,
            acceleration_rate: min * min * id.agility_per_s.powi(3),
            to_trend_per_s: 1.0 / id.steady_time_s,
            to_level_per_s: 1.0 / id.moving_time_s,
            restart_sigma: id.restart_sigma,
            lag_s: 1.0 / bandwidth[k],
        }
    });
    EvidenceDesign {
        params: *params,
        block_ns: seconds_to_ns(det.block_s),
        residual_model: [MODEL_R1, MODEL_R2],
        kind_model,
        signatures: models.map(|m| {
            let r_star = structural_r_star(m.r_star);
            ModelSignature {
                r_star,
                j_ds: m.alpha * m.r_star[0] + m.j_perp[0],
                c_star: m.c_star,
                per_torque: -r_star[0] / params.j,
            }
        }),
        reference,
        min_size,
        estimate_scale,
        tuning,
        false_alarms_per_hour: det.false_alarms_per_hour,
        diagnostic_gain_per_s: config.observers.diagnostic_gain_per_s,
        warmup_ns: seconds_to_ns(det.noise_warmup_s),
        memory_s: det.noise_memory_s,
        detectable_within_s: det.detectable_within_s,
    }
}

/// The reduced models of the bank (Section 5) and their syndrome matrix.
struct DiagnosticModels {
    /// Model (17): insensitive to d₁, the torque.
    m17: ReducedModel,
    /// Model (18): insensitive to d₂, the resistance.
    m18: ReducedModel,
    /// SO3's model, with R* D_s = 0 (Section 3.2).
    m_sensor: ReducedModel,
    syndrome: SyndromeMatrix,
}

impl DiagnosticModels {
    /// One residual per actuator fault, insensitive to it, and the sensor's
    /// model; refused if two faults would share a syndrome column.
    fn synthesise(system: &LinearSystem) -> Result<Self, BankError> {
        let design = |decoupled: &[FaultRef], sensor| {
            system
                .reduced_model(decoupled, sensor, RANK_TOLERANCE)
                .map_err(BankError::Design)
        };
        let m17 = design(&[FaultRef::Actuator(0)], None)?;
        let m18 = design(&[FaultRef::Actuator(1)], None)?;
        let m_sensor = design(&[], Some(0))?;
        let syndrome = SyndromeMatrix::from_models(&[m17.clone(), m18.clone()]);
        if let Some(&(a, b)) = syndrome.indistinguishable().first() {
            return Err(BankError::Indistinguishable {
                first: a,
                second: b,
            });
        }
        Ok(Self {
            m17,
            m18,
            m_sensor,
            syndrome,
        })
    }
}
