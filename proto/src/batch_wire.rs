//! A direct reader of the canonical wire form of `MeasurementBatch`, the one
//! message the service decodes at full telemetry rate.
//!
//! prost decodes a packed `repeated double` one element at a time, through a
//! generic merge per element; for a batch of 100 samples that was about a
//! tenth of the service's CPU. This reader copies packed doubles eight bytes
//! at a time and decodes the packed varints in one tight loop.
//!
//! It only ever *accepts*: on anything outside the canonical form (an unknown
//! field, an unpacked repeated field, a wrong wire type, a malformed varint,
//! invalid UTF-8, a truncated buffer) it answers [`Outcome::NotCanonical`] and
//! the caller decodes the payload with prost instead. So the set of payloads
//! accepted, and every error reported, is exactly prost's; on the canonical
//! form the decoded batch is the same, which `tests/properties.rs` checks
//! against prost on generated and mutated payloads.

use crate::v1::MeasurementBatch;

/// What the fast reader made of a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// Decoded in full into the batch.
    Decoded,
    /// Not the canonical form; the batch is left in an unspecified state and
    /// must be cleared and decoded by prost.
    NotCanonical,
}

/// Wire types of the protobuf encoding.
const VARINT: u64 = 0;
const LENGTH_DELIMITED: u64 = 2;

/// Reads a varint at `*at`, advancing it. `None` if it runs off the end or
/// is longer than ten bytes, or its tenth byte overflows 64 bits (prost
/// rejects those).
///
/// Eight bytes at a time where eight are left: the first byte without its
/// continuation bit ends the varint, and the 7-bit groups are packed
/// together by three shift-and-mask steps. Nanosecond times take nine bytes,
/// so this is most of the decoding of a batch.
#[inline]
fn varint(buf: &[u8], at: &mut usize) -> Option<u64> {
    let Some(&[b0, b1, b2, b3, b4, b5, b6, b7]) = buf.get(*at..at.wrapping_add(8)) else {
        return varint_bytewise(buf, at);
    };
    let word = u64::from_le_bytes([b0, b1, b2, b3, b4, b5, b6, b7]);
    let ends = !word & CONTINUATIONS;
    if ends != 0 {
        let len = (ends.trailing_zeros() / 8 + 1) as usize;
        let kept = if len == 8 {
            word
        } else {
            word & ((1u64 << (8 * len)) - 1)
        };
        *at += len;
        return Some(pack_groups(kept));
    }
    // Nine or ten bytes: the eight give the low 56 bits.
    let low = pack_groups(word);
    let ninth = *buf.get(*at + 8)?;
    if ninth < 0x80 {
        *at += 9;
        return Some(low | u64::from(ninth) << 56);
    }
    let tenth = *buf.get(*at + 9)?;
    if tenth > 1 {
        return None;
    }
    *at += 10;
    Some(low | u64::from(ninth & 0x7f) << 56 | u64::from(tenth) << 63)
}

/// The continuation bit of each of eight bytes.
const CONTINUATIONS: u64 = 0x8080_8080_8080_8080;

/// The low 7 bits of each of the eight bytes of `word`, packed into 56 bits
/// (byte 0 lowest).
#[inline]
fn pack_groups(word: u64) -> u64 {
    let x = word & 0x7f7f_7f7f_7f7f_7f7f;
    let x = (x & 0x007f_007f_007f_007f) | ((x & 0x7f00_7f00_7f00_7f00) >> 1);
    let x = (x & 0x0000_3fff_0000_3fff) | ((x & 0x3fff_0000_3fff_0000) >> 2);
    (x & 0x0000_0000_0fff_ffff) | ((x & 0x0fff_ffff_0000_0000) >> 4)
}

/// [`varint`] one byte at a time, for the last bytes of a buffer.
#[inline]
fn varint_bytewise(buf: &[u8], at: &mut usize) -> Option<u64> {
    let mut value = 0u64;
    for shift in 0..10 {
        let byte = *buf.get(*at)?;
        *at += 1;
        if shift == 9 && byte > 1 {
            return None;
        }
        value |= u64::from(byte & 0x7f) << (7 * shift);
        if byte < 0x80 {
            return Some(value);
        }
    }
    None
}

/// The bytes of a length-delimited field at `*at`, advancing past them.
#[inline]
fn delimited<'a>(buf: &'a [u8], at: &mut usize) -> Option<&'a [u8]> {
    let len = usize::try_from(varint(buf, at)?).ok()?;
    let end = at.checked_add(len)?;
    let bytes = buf.get(*at..end)?;
    *at = end;
    Some(bytes)
}

/// Appends a packed run of little-endian doubles.
#[inline]
fn packed_doubles(bytes: &[u8], out: &mut Vec<f64>) -> Option<()> {
    if bytes.len() % 8 != 0 {
        return None;
    }
    let start = out.len();
    out.resize(start + bytes.len() / 8, 0.0);
    for (value, c) in out[start..].iter_mut().zip(bytes.chunks_exact(8)) {
        *value = f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]);
    }
    Some(())
}

/// Appends a packed run of varint-encoded int64 (two's complement, as
/// protobuf's `int64`).
#[inline]
fn packed_int64(bytes: &[u8], out: &mut Vec<i64>) -> Option<()> {
    // At least one byte per value: reserve for the upper bound of the
    // common case (9-byte nanosecond times) without over-allocating.
    out.reserve(bytes.len() / 9);
    let mut at = 0;
    // Nine-byte varints (nanosecond times from 1972 to 2262) in one step
    // each: eight continuation bytes then a last one, told apart by one mask
    // test.
    while let Some(&[b0, b1, b2, b3, b4, b5, b6, b7, ninth]) = bytes.get(at..at + 9) {
        let word = u64::from_le_bytes([b0, b1, b2, b3, b4, b5, b6, b7]);
        if word & CONTINUATIONS == CONTINUATIONS && ninth < 0x80 {
            out.push((pack_groups(word) | u64::from(ninth) << 56) as i64);
            at += 9;
        } else {
            out.push(varint(bytes, &mut at)? as i64);
        }
    }
    while at < bytes.len() {
        out.push(varint(bytes, &mut at)? as i64);
    }
    Some(())
}

/// Replaces a string field's value, reusing its buffer.
#[inline]
fn string(bytes: &[u8], out: &mut String) -> Option<()> {
    let s = std::str::from_utf8(bytes).ok()?;
    out.clear();
    out.push_str(s);
    Some(())
}

/// Decodes `buf` into the cleared batch `b` if it is in canonical form:
/// fields 1–8 of `MeasurementBatch`, scalars as varints and strings,
/// repeated fields packed, in any order and repeated as protobuf allows
/// (a scalar's last value wins, packed runs append).
pub(crate) fn decode_canonical(buf: &[u8], b: &mut MeasurementBatch) -> Outcome {
    match read(buf, b) {
        Some(()) => Outcome::Decoded,
        None => Outcome::NotCanonical,
    }
}

fn read(buf: &[u8], b: &mut MeasurementBatch) -> Option<()> {
    let mut at = 0;
    while at < buf.len() {
        let key = varint(buf, &mut at)?;
        let (field, wire_type) = (key >> 3, key & 7);
        match (field, wire_type) {
            (3, VARINT) => b.sequence = varint(buf, &mut at)?,
            (1..=8, LENGTH_DELIMITED) => {
                let bytes = delimited(buf, &mut at)?;
                match field {
                    1 => string(bytes, &mut b.vehicle_id)?,
                    2 => string(bytes, &mut b.thruster_id)?,
                    4 => packed_int64(bytes, &mut b.t_ns)?,
                    5 => packed_doubles(bytes, &mut b.input_v)?,
                    6 => packed_doubles(bytes, &mut b.omega_rad_s)?,
                    7 => packed_doubles(bytes, &mut b.current_a)?,
                    8 => packed_doubles(bytes, &mut b.eta_m_s)?,
                    // Field 3 length-delimited is a wrong wire type.
                    _ => return None,
                }
            }
            _ => return None,
        }
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn varints_match_the_protobuf_rules() {
        let cases: [(&[u8], Option<u64>); 6] = [
            (&[0x00], Some(0)),
            (&[0x96, 0x01], Some(150)),
            (
                &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
                Some(u64::MAX),
            ),
            // A tenth byte beyond bit 64, an eleventh byte, a truncation.
            (
                &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x02],
                None,
            ),
            (
                &[
                    0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00,
                ],
                None,
            ),
            (&[0x80], None),
        ];
        for (bytes, want) in cases {
            // Alone (the bytewise path) and followed by padding (the
            // word-at-a-time path): the same answer and the same length. A
            // bad varint is padded with continuation bytes, so that it stays
            // bad.
            for pad in [0, 12] {
                let mut padded = bytes.to_vec();
                padded.resize(bytes.len() + pad, if want.is_some() { 0x55 } else { 0x80 });
                let mut at = 0;
                assert_eq!(varint(&padded, &mut at), want, "{bytes:?} + {pad}");
                if want.is_some() {
                    assert_eq!(at, bytes.len(), "{bytes:?} + {pad}");
                }
            }
        }
    }

    #[test]
    fn word_and_bytewise_varints_agree_on_every_length() {
        // Every length 1..=10 with varied bits, at every offset in a buffer.
        let mut values = vec![0u64, 1, u64::MAX, 1_700_000_000_000_000_000];
        for bits in 1..64 {
            values.push((1u64 << bits) - 1);
            values.push(1u64 << bits);
            values.push(0x5555_5555_5555_5555 >> (64 - bits));
        }
        for value in values {
            let mut encoded = Vec::new();
            prost::encoding::encode_varint(value, &mut encoded);
            for lead in 0..3 {
                for tail in 0..10 {
                    let mut buf = vec![0x80; lead];
                    let start = buf.len();
                    buf.extend_from_slice(&encoded);
                    buf.resize(buf.len() + tail, 0xff);
                    let (mut fast, mut slow) = (start, start);
                    assert_eq!(varint(&buf, &mut fast), Some(value));
                    assert_eq!(varint_bytewise(&buf, &mut slow), Some(value));
                    assert_eq!((fast, slow), (start + encoded.len(), start + encoded.len()));
                }
            }
        }
    }

    #[test]
    fn canonical_batches_decode_like_prost_and_others_are_referred() {
        let b = MeasurementBatch {
            vehicle_id: "auv-1".into(),
            thruster_id: "t0".into(),
            sequence: u64::MAX,
            t_ns: vec![i64::MIN, -1, 0, 1_700_000_000_000_000_000, i64::MAX],
            input_v: vec![5.0, -0.0, f64::MAX, f64::MIN_POSITIVE, 1e-310],
            omega_rad_s: vec![f64::NAN; 5],
            current_a: vec![f64::INFINITY; 5],
            eta_m_s: vec![0.5; 5],
        };
        let bytes = b.encode_to_vec();
        let mut fast = MeasurementBatch::default();
        assert_eq!(decode_canonical(&bytes, &mut fast), Outcome::Decoded);
        // NaN != NaN: compare the encodings.
        assert_eq!(fast.encode_to_vec(), bytes);
        // Malformed: packed doubles of 7 bytes, packed varints cut short,
        // field 3 length-delimited, a string that is not UTF-8. prost's to
        // refuse.
        for bad in [
            &[0x2a, 0x07, 0, 0, 0, 0, 0, 0, 0][..],
            &[0x22, 0x02, 0x01, 0x80],
            &[0x1a, 0x01, 0x00],
            &[0x0a, 0x01, 0xff],
        ] {
            let mut out = MeasurementBatch::default();
            assert_eq!(
                decode_canonical(bad, &mut out),
                Outcome::NotCanonical,
                "{bad:?}"
            );
            assert!(MeasurementBatch::decode(bad).is_err(), "{bad:?}");
        }
        // An unknown field 9 (varint), and field 5 unpacked (fixed64): both
        // valid protobuf, both left to prost.
        for extra in [&[0x48, 0x01][..], &[0x29, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f]] {
            let mut odd = bytes.clone();
            odd.extend_from_slice(extra);
            let mut out = MeasurementBatch::default();
            assert_eq!(decode_canonical(&odd, &mut out), Outcome::NotCanonical);
            assert!(MeasurementBatch::decode(odd.as_slice()).is_ok());
        }
    }
}
