//! Which member of a group owns a vehicle: rendezvous (highest random
//! weight) hashing. Every member computes the same answer from the same
//! member set, with no coordination; a join or leave moves only the
//! vehicles whose highest-weight member changed (about 1/n of them).
//!
//! The weight is FNV-1a over `member \0 vehicle`, finished by SplitMix64's
//! mixer: written out here so that every build of fleetdiag, on every
//! machine, ranks the same way (std's hashers promise no stable output).

/// The weight of `member` for `vehicle`.
pub fn weight(member: &str, vehicle: &str) -> u64 {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0100_0000_01b3;
    let mut h = OFFSET;
    for b in member.bytes().chain([0u8]).chain(vehicle.bytes()) {
        h ^= u64::from(b);
        h = h.wrapping_mul(PRIME);
    }
    // SplitMix64's finaliser: FNV alone clusters on ids that differ in the
    // last character (auv-1, auv-2, …).
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// The members ranked for `vehicle`, highest weight first (ties by name):
/// the first owns it, the second keeps its replica (the runner-up).
pub fn ranked<'a, I>(members: I, vehicle: &str) -> Vec<&'a str>
where
    I: IntoIterator<Item = &'a str>,
{
    let mut ranked: Vec<(u64, &str)> = members
        .into_iter()
        .map(|m| (weight(m, vehicle), m))
        .collect();
    ranked.sort_unstable_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(b.1)));
    ranked.dedup_by(|a, b| a.1 == b.1);
    ranked.into_iter().map(|(_, m)| m).collect()
}

/// The owner and the runner-up of `vehicle` among `members`.
pub fn roles<'a, I>(members: I, vehicle: &str) -> (Option<&'a str>, Option<&'a str>)
where
    I: IntoIterator<Item = &'a str>,
{
    let r = ranked(members, vehicle);
    (r.first().copied(), r.get(1).copied())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn vehicles(n: usize) -> Vec<String> {
        (0..n).map(|i| format!("auv-{i}")).collect()
    }

    fn owners<'a>(members: &[&'a str], fleet: &[String]) -> HashMap<String, &'a str> {
        fleet
            .iter()
            .map(|v| {
                (
                    v.clone(),
                    roles(members.iter().copied(), v).0.expect("a member"),
                )
            })
            .collect()
    }

    #[test]
    fn every_member_computes_the_same_owner_whatever_the_order() {
        for v in vehicles(50) {
            let a = ranked(["svc-a", "svc-b", "svc-c"], &v);
            let b = ranked(["svc-c", "svc-a", "svc-b", "svc-a"], &v);
            assert_eq!(a, b, "{v}");
            assert_eq!(a.len(), 3);
        }
        assert_eq!(roles([], "auv-1"), (None, None));
        assert_eq!(roles(["only"], "auv-1"), (Some("only"), None));
    }

    #[test]
    fn the_weight_is_fixed_across_builds() {
        // Any change here re-shuffles every deployed group on upgrade.
        // Values from an independent implementation of the same formula.
        assert_eq!(weight("svc-a", "auv-1"), 0x0334_3b66_d9be_f059);
        assert_eq!(weight("", ""), 0x25fc_6dd3_6ce0_4b20);
        assert_ne!(weight("svc-a", "auv-1"), weight("svc-a", "auv-2"));
    }

    #[test]
    fn shares_are_even_and_a_join_or_leave_moves_only_its_share() {
        let fleet = vehicles(3000);
        let three = ["svc-a", "svc-b", "svc-c"];
        let before = owners(&three, &fleet);
        for m in three {
            let share = before.values().filter(|o| **o == m).count();
            assert!((850..=1150).contains(&share), "{m}: {share} of 3000");
        }
        // A fourth joins: only vehicles it now owns move, about a quarter.
        let four = ["svc-a", "svc-b", "svc-c", "svc-d"];
        let after = owners(&four, &fleet);
        let moved: Vec<&String> = fleet.iter().filter(|v| before[*v] != after[*v]).collect();
        assert!(moved.iter().all(|v| after[*v] == "svc-d"));
        assert!((600..=900).contains(&moved.len()), "{} moved", moved.len());
        // One leaves: only its vehicles move, each to its runner-up.
        let two = ["svc-a", "svc-c"];
        let left = owners(&two, &fleet);
        for v in &fleet {
            if before[v] == "svc-b" {
                let runner_up = roles(three, v).1.expect("three members");
                assert_eq!(left[v], runner_up, "{v}");
            } else {
                assert_eq!(left[v], before[v], "{v}");
            }
        }
    }
}
