//! Encoding and decoding of every fleetdiag message: the single choke point
//! of the wire format. Decoding validates what protobuf itself cannot
//! (column lengths, batch size).

use prost::Message;

use crate::batch_wire;

use crate::v1::{
    EstimateUpdate, FaultEvent, GroundTruth, MeasurementBatch, Recording, ThrusterModel,
    ThrusterStatus,
};

/// Largest number of samples in one batch.
pub const MAX_BATCH_SAMPLES: usize = 1000;

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DecodeError {
    /// Not a valid protobuf encoding of the message.
    Protobuf(String),
    /// The columns of a batch have different lengths.
    RaggedColumns,
    /// A batch with no samples, or more than [`MAX_BATCH_SAMPLES`].
    BatchSize(usize),
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DecodeError::Protobuf(e) => write!(f, "undecodable protobuf: {e}"),
            DecodeError::RaggedColumns => write!(f, "batch columns have different lengths"),
            DecodeError::BatchSize(n) => {
                write!(f, "batch of {n} samples (allowed 1..={MAX_BATCH_SAMPLES})")
            }
        }
    }
}

impl std::error::Error for DecodeError {}

impl DecodeError {
    /// Stable name for counters.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::Protobuf(_) => "undecodable",
            DecodeError::RaggedColumns => "ragged_columns",
            DecodeError::BatchSize(_) => "batch_size",
        }
    }
}

fn decode<M: Message + Default>(bytes: &[u8]) -> Result<M, DecodeError> {
    M::decode(bytes).map_err(|e| DecodeError::Protobuf(e.to_string()))
}

/// Encodes any fleetdiag message.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    message.encode_to_vec()
}

/// Decodes and validates a measurement batch.
pub fn decode_batch(bytes: &[u8]) -> Result<MeasurementBatch, DecodeError> {
    let mut b = MeasurementBatch::default();
    decode_batch_into(bytes, &mut b)?;
    Ok(b)
}

/// Decodes and validates a measurement batch into `b`, reusing its buffers:
/// no allocation once they have grown to the batch size. The canonical
/// encoding takes a direct path (`batch_wire`); everything else is decoded
/// by prost, with the same result.
pub fn decode_batch_into(bytes: &[u8], b: &mut MeasurementBatch) -> Result<(), DecodeError> {
    b.clear();
    if batch_wire::decode_canonical(bytes, b) == batch_wire::Outcome::NotCanonical {
        // Valid protobuf need not be canonical, and invalid protobuf gets
        // prost's own error: anything unusual is prost's to decode.
        b.clear();
        b.merge(bytes)
            .map_err(|e| DecodeError::Protobuf(e.to_string()))?;
    }
    let n = b.t_ns.len();
    if [
        b.input_v.len(),
        b.omega_rad_s.len(),
        b.current_a.len(),
        b.eta_m_s.len(),
    ]
    .iter()
    .any(|&len| len != n)
    {
        return Err(DecodeError::RaggedColumns);
    }
    if n == 0 || n > MAX_BATCH_SAMPLES {
        return Err(DecodeError::BatchSize(n));
    }
    Ok(())
}

/// Decodes a thruster model announcement.
pub fn decode_model(bytes: &[u8]) -> Result<ThrusterModel, DecodeError> {
    decode(bytes)
}

/// Decodes a fault event.
pub fn decode_event(bytes: &[u8]) -> Result<FaultEvent, DecodeError> {
    decode(bytes)
}

/// Decodes a baseline report.
pub fn decode_baseline(bytes: &[u8]) -> Result<crate::v1::Baseline, DecodeError> {
    decode(bytes)
}

/// Decodes an estimate update.
pub fn decode_estimate(bytes: &[u8]) -> Result<EstimateUpdate, DecodeError> {
    decode(bytes)
}

/// Decodes a simulator ground truth.
pub fn decode_truth(bytes: &[u8]) -> Result<GroundTruth, DecodeError> {
    decode(bytes)
}

/// Decodes a scorer's recording.
pub fn decode_recording(bytes: &[u8]) -> Result<Recording, DecodeError> {
    decode(bytes)
}

/// Decodes a thruster status.
pub fn decode_status(bytes: &[u8]) -> Result<ThrusterStatus, DecodeError> {
    decode(bytes)
}

/// Decodes a handover between the instances of a group.
pub fn decode_handover(bytes: &[u8]) -> Result<crate::v1::Handover, DecodeError> {
    decode(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize) -> MeasurementBatch {
        MeasurementBatch {
            vehicle_id: "auv-1".into(),
            thruster_id: "t0".into(),
            sequence: 7,
            t_ns: (0..n as i64).collect(),
            input_v: vec![5.0; n],
            omega_rad_s: vec![97.0; n],
            current_a: vec![190.0; n],
            eta_m_s: vec![0.0; n],
        }
    }

    #[test]
    fn round_trip_and_validation() {
        let b = batch(100);
        assert_eq!(decode_batch(&encode(&b)).expect("decodes"), b);
        let mut ragged = batch(3);
        ragged.current_a.pop();
        assert_eq!(
            decode_batch(&encode(&ragged)),
            Err(DecodeError::RaggedColumns)
        );
        assert_eq!(
            decode_batch(&encode(&batch(0))),
            Err(DecodeError::BatchSize(0))
        );
        assert_eq!(
            decode_batch(&encode(&batch(1001))),
            Err(DecodeError::BatchSize(1001))
        );
        assert!(matches!(
            decode_batch(&[0xff, 0xff, 0xff]),
            Err(DecodeError::Protobuf(_))
        ));
    }
}
