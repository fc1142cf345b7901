//! Conversions between the diagnosis core's types and the wire messages
//! that both the service and the simulator need.

use fleetdiag_fdi::FaultEnvelope;
use fleetdiag_fdi::{
    Baseline, DiagnosisState, FaultKind, LearnedParameter, PARAMETERS, Parameter, ThrusterParams,
};

use crate::keys::ThrusterId;
use crate::v1;

/// The wire enum of a diagnosis state.
pub fn state_to_wire(state: DiagnosisState) -> v1::DiagnosisState {
    match state {
        DiagnosisState::Healthy => v1::DiagnosisState::Healthy,
        DiagnosisState::Commissioning => v1::DiagnosisState::Commissioning,
        DiagnosisState::Detected => v1::DiagnosisState::Detected,
        DiagnosisState::Isolated(_) => v1::DiagnosisState::Isolated,
        DiagnosisState::Multiple(_) => v1::DiagnosisState::Multiple,
        DiagnosisState::Unisolable(_) => v1::DiagnosisState::Unisolable,
        DiagnosisState::Cleared => v1::DiagnosisState::Cleared,
    }
}

/// The wire enum of a fault kind.
pub fn kind_to_wire(kind: Option<FaultKind>) -> v1::FaultKind {
    match kind {
        None => v1::FaultKind::None,
        Some(FaultKind::Torque) => v1::FaultKind::Torque,
        Some(FaultKind::Resistance) => v1::FaultKind::Resistance,
        Some(FaultKind::SpeedSensor) => v1::FaultKind::SpeedSensor,
    }
}

/// The fault kind of a wire enum.
pub fn kind_from_wire(kind: v1::FaultKind) -> Option<FaultKind> {
    match kind {
        v1::FaultKind::None => None,
        v1::FaultKind::Torque => Some(FaultKind::Torque),
        v1::FaultKind::Resistance => Some(FaultKind::Resistance),
        v1::FaultKind::SpeedSensor => Some(FaultKind::SpeedSensor),
    }
}

/// Why an announced model was refused.
#[derive(Debug, thiserror::Error)]
#[error("announced model refused: {0}")]
pub struct ModelError(pub String);

/// Thruster parameters and envelope from an announcement; each envelope
/// field left at 0 (proto3's unset) keeps `base`'s value.
pub fn model_from_wire(
    m: &v1::ThrusterModel,
    base: &FaultEnvelope,
) -> Result<(ThrusterParams, FaultEnvelope), ModelError> {
    let p = m
        .parameters
        .as_ref()
        .ok_or_else(|| ModelError("no parameters".into()))?;
    let params = params_from_wire(p)?;
    params.validate().map_err(|e| ModelError(e.to_string()))?;
    let envelope = match &m.envelope {
        None => *base,
        Some(e) => {
            let or = |wire: f64, base: f64| if wire == 0.0 { base } else { wire };
            FaultEnvelope {
                max_torque_nm: or(e.max_torque_nm, base.max_torque_nm),
                max_resistance_ohm: or(e.max_resistance_ohm, base.max_resistance_ohm),
                max_speed_bias_rad_s: or(e.max_speed_bias_rad_s, base.max_speed_bias_rad_s),
                max_input_v: or(e.max_input_v, base.max_input_v),
                max_current_a: if e.max_current_a == 0.0 {
                    base.max_current_a
                } else {
                    Some(e.max_current_a)
                },
            }
        }
    };
    Ok((params, envelope))
}

/// The wire form of a parameter set.
pub fn params_to_wire(p: &ThrusterParams) -> v1::ThrusterParameters {
    v1::ThrusterParameters {
        kv_nm_s_per_rad: p.kv,
        j_kg_m2: p.j,
        rm_ohm: p.rm,
        lm_h: p.lm,
        kw_v_s_per_rad: p.kw,
        ku: p.ku,
        km_nm_per_a: p.km,
        diameter_m: p.diameter,
        k: p.k.to_vec(),
        rho_kg_m3: p.rho,
    }
}

/// A parameter set from its wire form (not validated).
pub fn params_from_wire(p: &v1::ThrusterParameters) -> Result<ThrusterParams, ModelError> {
    let k: [f64; 4] =
        p.k.as_slice()
            .try_into()
            .map_err(|_| ModelError(format!("{} load coefficients, expected 4", p.k.len())))?;
    Ok(ThrusterParams {
        kv: p.kv_nm_s_per_rad,
        j: p.j_kg_m2,
        rm: p.rm_ohm,
        lm: p.lm_h,
        kw: p.kw_v_s_per_rad,
        ku: p.ku,
        km: p.km_nm_per_a,
        diameter: p.diameter_m,
        k,
        rho: p.rho_kg_m3,
    })
}

/// What a bank says of its baseline, for [`baseline_to_wire`].
#[derive(Debug, Clone, Copy)]
pub enum BaselineView<'a> {
    /// Being learned, with its progress 0–1.
    Commissioning(f64),
    /// Learned.
    Commissioned(&'a Baseline),
    /// Commissioning off.
    Datasheet,
}

/// Finite or 0, for the wire: no NaN or infinity reaches a message.
pub fn finite(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}

/// The Baseline message of a thruster; `datasheet` is the model it was
/// announced or configured with, `t_ns` the sample time of the report.
pub fn baseline_to_wire(
    id: &ThrusterId,
    instance: &str,
    datasheet: &ThrusterParams,
    view: BaselineView<'_>,
    t_ns: i64,
) -> v1::Baseline {
    let mut b = v1::Baseline {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        instance_id: instance.to_string(),
        datasheet: Some(params_to_wire(datasheet)),
        commissioned: Some(params_to_wire(datasheet)),
        t_ns,
        ..Default::default()
    };
    match view {
        BaselineView::Commissioning(progress) => {
            b.state = v1::BaselineState::Commissioning as i32;
            b.progress = finite(progress);
        }
        BaselineView::Datasheet => {
            b.state = v1::BaselineState::Datasheet as i32;
            b.progress = 1.0;
        }
        BaselineView::Commissioned(base) => {
            b.state = v1::BaselineState::Commissioned as i32;
            b.progress = 1.0;
            b.commissioned_ns = base.commissioned_at_ns;
            b.window_s = base.window_s;
            b.ended_by_change = base.ended_by_change;
            b.input_ramp = base.input_ramp;
            b.commissioned = Some(params_to_wire(&base.commissioned));
            b.parameters = base
                .parameters
                .iter()
                .map(|p| v1::LearnedParameter {
                    name: p.parameter.as_str().to_string(),
                    datasheet: p.datasheet,
                    learned: p.learned,
                    std_error: finite(p.std_error),
                    determined: p.determined,
                    deviation: finite(p.deviation()),
                    beyond_tolerance: p.beyond_tolerance,
                    in_use: p.in_use(),
                    drift: finite(p.drift),
                    drift_std_error: finite(p.drift_std_error),
                })
                .collect();
        }
    }
    b
}

/// A stored baseline back in the core's form, if it is a commissioned one
/// of the model `datasheet` (a baseline of another model is not used).
pub fn baseline_from_wire(b: &v1::Baseline, datasheet: &ThrusterParams) -> Option<Baseline> {
    if b.state != v1::BaselineState::Commissioned as i32 {
        return None;
    }
    let stored = params_from_wire(b.datasheet.as_ref()?).ok()?;
    if stored != *datasheet {
        return None;
    }
    let mut parameters = Vec::with_capacity(Parameter::ALL.len());
    for parameter in Parameter::ALL {
        let known = |x: f64| if x > 0.0 { x } else { f64::INFINITY };
        let Some(w) = b.parameters.iter().find(|w| w.name == parameter.as_str()) else {
            // A baseline stored before s_λ was learned on its own: its one
            // load scale was all of k₁..k₄'s.
            let fixed: &LearnedParameter = parameters.last()?;
            if parameter != Parameter::AdvanceLoadScale {
                return None;
            }
            parameters.push(LearnedParameter {
                parameter,
                ..*fixed
            });
            continue;
        };
        parameters.push(LearnedParameter {
            parameter,
            datasheet: w.datasheet,
            learned: w.learned,
            std_error: known(w.std_error),
            determined: w.determined,
            beyond_tolerance: w.beyond_tolerance,
            drift: w.drift,
            drift_std_error: known(w.drift_std_error),
        });
    }
    let parameters: [LearnedParameter; PARAMETERS] = parameters.try_into().ok()?;
    let mut baseline =
        Baseline::from_parameters(*datasheet, parameters, b.commissioned_ns, b.window_s);
    baseline.ended_by_change = b.ended_by_change;
    // An out-of-range λ (another writer's) is not used.
    baseline.input_ramp = Some(b.input_ramp)
        .filter(|l| (0.0..=1.0).contains(l))
        .unwrap_or(0.0);
    baseline.commissioned.validate().ok()?;
    Some(baseline)
}

/// The announcement message of a parameter set.
pub fn model_to_wire(
    id: &ThrusterId,
    p: &ThrusterParams,
    envelope: Option<&FaultEnvelope>,
) -> v1::ThrusterModel {
    v1::ThrusterModel {
        vehicle_id: id.vehicle.clone(),
        thruster_id: id.thruster.clone(),
        parameters: Some(params_to_wire(p)),
        envelope: envelope.map(|e| v1::FaultEnvelope {
            max_torque_nm: e.max_torque_nm,
            max_resistance_ohm: e.max_resistance_ohm,
            max_speed_bias_rad_s: e.max_speed_bias_rad_s,
            max_input_v: e.max_input_v,
            max_current_a: e.max_current_a.unwrap_or(0.0),
        }),
    }
}

/// Whether a wire state is an active fault (detected, isolated, multiple
/// or unisolable).
pub fn is_active_state(state: i32) -> bool {
    matches!(
        v1::DiagnosisState::try_from(state),
        Ok(v1::DiagnosisState::Detected
            | v1::DiagnosisState::Isolated
            | v1::DiagnosisState::Multiple
            | v1::DiagnosisState::Unisolable)
    )
}

/// The estimate of one fault kind in an estimate update, in its unit.
pub fn estimate_of(e: &v1::EstimateUpdate, kind: FaultKind) -> f64 {
    match kind {
        FaultKind::Torque => e.torque_nm,
        FaultKind::Resistance => e.resistance_ohm,
        FaultKind::SpeedSensor => e.speed_bias_rad_s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_envelope_field_left_unset_keeps_the_configured_value() {
        let id = ThrusterId::new("auv-1", "t0").expect("id");
        let base = FaultEnvelope::default();
        let mut m = model_to_wire(&id, &ThrusterParams::PAPER, None);
        let (_, absent) = model_from_wire(&m, &base).expect("accepted");
        assert_eq!(absent, base);
        m.envelope = Some(v1::FaultEnvelope {
            max_torque_nm: 0.5,
            ..Default::default()
        });
        let (params, partial) = model_from_wire(&m, &base).expect("accepted");
        assert_eq!(params, ThrusterParams::PAPER);
        assert_eq!(partial.max_torque_nm, 0.5);
        assert_eq!(partial.max_resistance_ohm, base.max_resistance_ohm);
        assert_eq!(partial.max_speed_bias_rad_s, base.max_speed_bias_rad_s);
        assert_eq!(partial.max_input_v, base.max_input_v);
        assert_eq!(partial.max_current_a, base.max_current_a);
    }

    #[test]
    fn a_stored_baseline_comes_back_with_its_input_path() {
        use fleetdiag_fdi::{LearnedParameter, Parameter};
        let id = ThrusterId::new("auv-1", "t0").expect("id");
        let p = ThrusterParams::PAPER;
        let parameters = Parameter::ALL.map(|parameter| LearnedParameter {
            parameter,
            datasheet: 1.0,
            learned: 1.0,
            std_error: 0.01,
            determined: true,
            beyond_tolerance: false,
            drift: 0.0,
            drift_std_error: f64::INFINITY,
        });
        let mut baseline = Baseline::from_parameters(p, parameters, 7, 12.5);
        baseline.ended_by_change = true;
        baseline.input_ramp = 0.93;
        let view = BaselineView::Commissioned(&baseline);
        let mut wire = baseline_to_wire(&id, "a", &p, view, 9);
        let back = baseline_from_wire(&wire, &p).expect("restored");
        assert!(back.ended_by_change);
        assert_eq!(back.input_ramp, 0.93);
        // Another writer's λ outside 0–1 is not used.
        wire.input_ramp = 1.5;
        assert_eq!(
            baseline_from_wire(&wire, &p).expect("restored").input_ramp,
            0.0
        );
    }

    #[test]
    fn a_baseline_stored_with_one_load_scale_keeps_it_on_all_of_the_load() {
        use fleetdiag_fdi::{LearnedParameter, Parameter};
        let id = ThrusterId::new("auv-1", "t0").expect("id");
        let p = ThrusterParams::PAPER;
        let parameters = Parameter::ALL.map(|parameter| {
            let datasheet = match parameter {
                Parameter::ArmatureResistance => p.rm,
                Parameter::BackEmf => p.kw,
                Parameter::Inertia => p.j,
                _ => 1.0,
            };
            let learned = if parameter == Parameter::LoadScale {
                1.04
            } else {
                datasheet
            };
            LearnedParameter {
                parameter,
                datasheet,
                learned,
                std_error: 0.01,
                determined: true,
                beyond_tolerance: false,
                drift: 0.0,
                drift_std_error: f64::INFINITY,
            }
        });
        let baseline = Baseline::from_parameters(p, parameters, 7, 12.5);
        let mut wire = baseline_to_wire(&id, "a", &p, BaselineView::Commissioned(&baseline), 9);
        // What a writer before "advance_load_scale" stored.
        wire.parameters.retain(|w| w.name != "advance_load_scale");
        let back = baseline_from_wire(&wire, &p).expect("restored");
        for (k, datasheet) in back.commissioned.k.iter().zip(p.k) {
            assert!(
                (k - 1.04 * datasheet).abs() <= 1e-15,
                "{k} against {datasheet}"
            );
        }
        let advance = back.parameters[Parameter::AdvanceLoadScale as usize];
        assert_eq!(advance.parameter, Parameter::AdvanceLoadScale);
        assert_eq!(advance.learned, 1.04);
        // Without the load's own scale it is no baseline.
        wire.parameters.retain(|w| w.name != "load_scale");
        assert!(baseline_from_wire(&wire, &p).is_none());
    }
}
