//! Arbitrary bytes never panic the decoder; whatever decodes is a valid
//! batch, and decoding into a reused buffer gives the same batch. The
//! batch decoder's direct path gives exactly prost's answer, on valid
//! batches and on every kind of damage to them.

use fleetdiag_proto::codec::{self, DecodeError};
use fleetdiag_proto::keys;
use fleetdiag_proto::v1::MeasurementBatch;
use proptest::prelude::*;
use prost::Message;

/// Batches with columns of independent lengths (mostly equal), any values
/// (NaN included) and any text.
fn batches() -> impl Strategy<Value = MeasurementBatch> {
    let column = |n: usize| prop::collection::vec(any::<f64>(), n..=n);
    (0usize..40, prop::collection::vec(0usize..3, 5))
        .prop_flat_map(move |(n, skew)| {
            let len = |i: usize| if skew[i] == 2 { n / 2 } else { n };
            (
                "\\PC{0,12}",
                "\\PC{0,12}",
                any::<u64>(),
                prop::collection::vec(any::<i64>(), len(0)..=len(0)),
                column(len(1)),
                column(len(2)),
                column(len(3)),
                column(len(4)),
            )
        })
        .prop_map(
            |(v, t, sequence, t_ns, input_v, omega_rad_s, current_a, eta_m_s)| MeasurementBatch {
                vehicle_id: v,
                thruster_id: t,
                sequence,
                t_ns,
                input_v,
                omega_rad_s,
                current_a,
                eta_m_s,
            },
        )
}

/// Damage to an encoding: truncation, a flipped byte, an inserted byte, or
/// extra bytes appended (which may form valid unknown or unpacked fields).
#[derive(Debug, Clone)]
enum Damage {
    None,
    Truncate(usize),
    Flip(usize, u8),
    Insert(usize, u8),
    Append(Vec<u8>),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        Just(Damage::None),
        any::<usize>().prop_map(Damage::Truncate),
        (any::<usize>(), 1u8..=255).prop_map(|(i, x)| Damage::Flip(i, x)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, x)| Damage::Insert(i, x)),
        prop::collection::vec(any::<u8>(), 1..12).prop_map(Damage::Append),
    ]
}

fn apply(mut bytes: Vec<u8>, d: &Damage) -> Vec<u8> {
    let at = |i: usize, len: usize| if len == 0 { 0 } else { i % len };
    match d {
        Damage::None => {}
        Damage::Truncate(i) => bytes.truncate(at(*i, bytes.len())),
        Damage::Flip(i, x) => {
            if !bytes.is_empty() {
                let k = at(*i, bytes.len());
                bytes[k] ^= x;
            }
        }
        Damage::Insert(i, x) => {
            let k = at(*i, bytes.len() + 1);
            bytes.insert(k, *x);
        }
        Damage::Append(tail) => bytes.extend_from_slice(tail),
    }
    bytes
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4096, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        let _ = codec::decode_model(&bytes);
        let _ = codec::decode_event(&bytes);
        let _ = codec::decode_status(&bytes);
        let _ = codec::decode_truth(&bytes);
        let mut reused = fleetdiag_proto::v1::MeasurementBatch::default();
        if let Ok(b) = codec::decode_batch(&bytes) {
            prop_assert!(!b.t_ns.is_empty() && b.t_ns.len() <= codec::MAX_BATCH_SAMPLES);
            prop_assert_eq!(b.t_ns.len(), b.current_a.len());
            codec::decode_batch_into(&bytes, &mut reused).expect("same bytes decode again");
            prop_assert_eq!(reused, b);
        }
    }

    #[test]
    fn batch_decoding_is_exactly_prosts(b in batches(), d in damage()) {
        let bytes = apply(b.encode_to_vec(), &d);
        let ours = codec::decode_batch(&bytes);
        match MeasurementBatch::decode(bytes.as_slice()) {
            Err(_) => prop_assert!(matches!(ours, Err(DecodeError::Protobuf(_))), "{:?}", ours),
            Ok(reference) => {
                let n = reference.t_ns.len();
                let ragged = [
                    reference.input_v.len(),
                    reference.omega_rad_s.len(),
                    reference.current_a.len(),
                    reference.eta_m_s.len(),
                ]
                .iter()
                .any(|&len| len != n);
                match ours {
                    // Encodings compare NaN payloads bit for bit.
                    Ok(got) => {
                        prop_assert!(!ragged && n > 0 && n <= codec::MAX_BATCH_SAMPLES);
                        prop_assert_eq!(got.encode_to_vec(), reference.encode_to_vec());
                    }
                    Err(DecodeError::RaggedColumns) => prop_assert!(ragged),
                    Err(DecodeError::BatchSize(m)) => prop_assert!(!ragged && m == n),
                    Err(e) => prop_assert!(false, "prost decodes it, we said {e}"),
                }
            }
        }
        // Decoding into a buffer that held another batch changes nothing.
        let mut reused = codec::decode_batch(&b.encode_to_vec()).unwrap_or_default();
        let again = codec::decode_batch_into(&bytes, &mut reused);
        if let Ok(first) = codec::decode_batch(&bytes) {
            prop_assert!(again.is_ok());
            prop_assert_eq!(reused.encode_to_vec(), first.encode_to_vec());
        }
    }

    /// A fleet key splits exactly when both ids are valid and the channel is
    /// known, into the ids it was made of: ids drawn to include slashes,
    /// `thruster` and empty strings.
    #[test]
    fn fleet_keys_split_into_their_ids(
        vehicle in "(thruster|[a-z0-9]{0,3}|/){0,4}",
        thruster in "(thruster|[a-z0-9]{0,3}|/){0,4}",
        channel in "measurements|model|truth|meas|",
    ) {
        let key = format!("fleet/{vehicle}/thruster/{thruster}/{channel}");
        let valid = keys::valid_id(&vehicle)
            && keys::valid_id(&thruster)
            && ["measurements", "model", "truth"].contains(&channel.as_str());
        match keys::split_fleet_key(&key) {
            Ok(k) => {
                prop_assert!(valid, "{key} accepted");
                prop_assert_eq!(k.vehicle, vehicle.as_str());
                prop_assert_eq!(k.thruster, thruster.as_str());
                prop_assert_eq!(k.stream, format!("{vehicle}/thruster/{thruster}"));
            }
            Err(_) => prop_assert!(!valid, "{key} refused"),
        }
    }

    #[test]
    fn arbitrary_keys_never_panic(key in "[a-z/*$#?_.0-9-]{0,60}") {
        let _ = keys::split_fleet_key(&key);
        let _ = keys::parse_diag_key(&key);
    }
}
