//! Conversions between the diagnosis core's types and the wire messages
//! that both the service and the simulator need.

use fleetdiag_fdi::config::FaultEnvelope;
use fleetdiag_fdi::{DiagnosisState, FaultKind, ThrusterParams};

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

/// Thruster parameters and envelope from an announcement.
pub fn model_from_wire(
    m: &v1::ThrusterModel,
) -> Result<(ThrusterParams, Option<FaultEnvelope>), ModelError> {
    let p = m
        .parameters
        .as_ref()
        .ok_or_else(|| ModelError("no parameters".into()))?;
    let k: [f64; 4] =
        p.k.as_slice()
            .try_into()
            .map_err(|_| ModelError(format!("{} load coefficients, expected 4", p.k.len())))?;
    let params = ThrusterParams {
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
    };
    params.validate().map_err(|e| ModelError(e.to_string()))?;
    let envelope = m.envelope.as_ref().map(|e| FaultEnvelope {
        max_torque_nm: e.max_torque_nm,
        max_resistance_ohm: e.max_resistance_ohm,
        max_speed_bias_rad_s: e.max_speed_bias_rad_s,
        max_input_v: e.max_input_v,
        max_current_a: (e.max_current_a > 0.0).then_some(e.max_current_a),
    });
    Ok((params, envelope))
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
        parameters: Some(v1::ThrusterParameters {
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
        }),
        envelope: envelope.map(|e| v1::FaultEnvelope {
            max_torque_nm: e.max_torque_nm,
            max_resistance_ohm: e.max_resistance_ohm,
            max_speed_bias_rad_s: e.max_speed_bias_rad_s,
            max_input_v: e.max_input_v,
            max_current_a: e.max_current_a.unwrap_or(0.0),
        }),
    }
}
