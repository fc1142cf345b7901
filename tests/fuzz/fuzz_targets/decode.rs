//! Arbitrary bytes through every decoder and the key parser: no panic;
//! whatever decodes as a batch is valid and decodes the same into a reused
//! buffer.
#![no_main]

use fleetdiag_proto::{codec, keys, v1};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let _ = codec::decode_model(bytes);
    let _ = codec::decode_event(bytes);
    let _ = codec::decode_status(bytes);
    let _ = codec::decode_truth(bytes);
    if let Ok(text) = std::str::from_utf8(bytes) {
        let _ = keys::split_fleet_key(text);
        let _ = keys::parse_diag_key(text);
    }
    if let Ok(b) = codec::decode_batch(bytes) {
        let n = b.t_ns.len();
        assert!(n >= 1 && n <= codec::MAX_BATCH_SAMPLES);
        assert!([b.input_v.len(), b.omega_rad_s.len(), b.current_a.len(), b.eta_m_s.len()]
            .iter()
            .all(|&m| m == n));
        let mut reused = v1::MeasurementBatch {
            t_ns: vec![7; 3],
            ..Default::default()
        };
        codec::decode_batch_into(bytes, &mut reused).expect("decodes again");
        assert_eq!(reused, b);
    }
});
