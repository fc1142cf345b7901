//! Arbitrary bytes never panic the decoder; whatever decodes is a valid
//! batch, and decoding into a reused buffer gives the same batch.

use fleetdiag_proto::codec;
use fleetdiag_proto::keys;
use proptest::prelude::*;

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
    fn arbitrary_keys_never_panic(key in "[a-z/*$#?_.0-9-]{0,60}") {
        let _ = keys::split_fleet_key(&key);
        let _ = keys::parse_diag_key(&key);
    }
}
