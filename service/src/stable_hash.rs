//! FNV-1a, 64 bits, and SplitMix64's finaliser: written out so that every
//! build of fleetdiag, on every machine, hashes the same way (std's hashers
//! promise no stable output). Group ownership ranks members by both and a
//! model's content hash is FNV-1a.

/// FNV-1a of `bytes`.
pub fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0100_0000_01b3;
    bytes
        .into_iter()
        .fold(OFFSET, |h, b| (h ^ u64::from(b)).wrapping_mul(PRIME))
}

/// SplitMix64's finaliser: every input bit moves every output bit.
pub fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_the_published_test_vectors() {
        assert_eq!(fnv1a(*b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(*b"foobar"), 0x8594_4171_f739_67e8);
    }

    /// SplitMix64's first outputs from seed 0 (the generator adds the
    /// golden gamma, then mixes).
    #[test]
    fn the_mixer_gives_splitmix64s_sequence() {
        const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;
        assert_eq!(splitmix64_mix(GAMMA), 0xe220_a839_7b1d_cdaf);
        assert_eq!(splitmix64_mix(GAMMA.wrapping_mul(2)), 0x6e78_9e6a_a1b9_65f4);
    }
}
