//! Which member of a group owns a vehicle: rendezvous (highest random
//! weight) hashing with bounded loads. Every member computes the same
//! answer from the same members and vehicles, with no coordination.
//!
//! Plain rendezvous hashing moves only the vehicles whose highest-weight
//! member changed on a join or leave (about 1/n), but on a few dozen
//! vehicles its shares are uneven: with 30 vehicles and 3 members, one
//! member's share is off the mean by more than 25 % in more than half of
//! random fleets. [`assign`] therefore caps each member at ⌈V/M⌉ vehicles:
//! in id order, each vehicle goes to the highest-ranked member with room.
//! No share is then above ⌈V/M⌉ nor below V − (M−1)⌈V/M⌉ (30 vehicles on
//! 3 members: 10 each), and a join moves about 20 % more vehicles than the
//! minimum (measured over random fleets of 30).
//!
//! The weight is FNV-1a over `member \0 vehicle`, finished by SplitMix64's
//! mixer (`stable_hash.rs`): every build of fleetdiag, on every machine,
//! ranks the same way.

use crate::stable_hash::{fnv1a, splitmix64_mix};

/// The weight of `member` for `vehicle`.
pub fn weight(member: &str, vehicle: &str) -> u64 {
    // The finaliser: FNV alone clusters on ids that differ in the last
    // character (auv-1, auv-2, …).
    splitmix64_mix(fnv1a(member.bytes().chain([0u8]).chain(vehicle.bytes())))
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

/// Who owns each vehicle, and who would take it if its owner vanished.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Assignment {
    /// Vehicle → (owner, runner-up). The runner-up is the vehicle's owner
    /// in the assignment without its owner: the member that keeps its
    /// replica. None with a single member.
    pub roles: std::collections::BTreeMap<String, (String, Option<String>)>,
}

impl Assignment {
    /// The owner of `vehicle`; for a vehicle not assigned (not known to
    /// the group now), its highest-ranked member.
    pub fn owner<'a>(&'a self, members: &'a [String], vehicle: &str) -> Option<&'a str> {
        match self.roles.get(vehicle) {
            Some((owner, _)) => Some(owner),
            None => roles(members.iter().map(String::as_str), vehicle).0,
        }
    }
}

/// Owners with bounded loads: vehicles in id order, each to the highest
/// ranked member that holds fewer than ⌈V/M⌉.
fn owners(members: &[&str], vehicles: &[&str]) -> std::collections::BTreeMap<String, String> {
    let mut out = std::collections::BTreeMap::new();
    if members.is_empty() {
        return out;
    }
    let cap = vehicles.len().div_ceil(members.len()).max(1);
    let mut load: std::collections::HashMap<&str, usize> =
        members.iter().map(|m| (*m, 0)).collect();
    let mut sorted: Vec<&str> = vehicles.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    for v in sorted {
        let chosen = ranked(members.iter().copied(), v)
            .into_iter()
            .find(|m| load[m] < cap);
        if let Some(m) = chosen {
            *load.entry(m).or_default() += 1;
            out.insert(v.to_string(), m.to_string());
        }
    }
    out
}

/// The assignment of `vehicles` over `members` (both in any order).
pub fn assign(members: &[&str], vehicles: &[&str]) -> Assignment {
    let mut members: Vec<&str> = members.to_vec();
    members.sort_unstable();
    members.dedup();
    let now = owners(&members, vehicles);
    let without: std::collections::HashMap<&str, std::collections::BTreeMap<String, String>> =
        members
            .iter()
            .map(|m| {
                let rest: Vec<&str> = members.iter().copied().filter(|o| o != m).collect();
                (*m, owners(&rest, vehicles))
            })
            .collect();
    let roles = now
        .into_iter()
        .map(|(v, owner)| {
            let runner_up = without[owner.as_str()].get(&v).cloned();
            (v, (owner, runner_up))
        })
        .collect();
    Assignment { roles }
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

    fn ids(prefix: &str, n: usize, seed: u64) -> Vec<String> {
        // Arbitrary, non-sequential ids (a fixed LCG): real fleets are not auv-0..n.
        let mut x = seed;
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                format!("{prefix}{}", x >> 44)
            })
            .collect()
    }

    #[test]
    fn bounded_loads_keep_shares_within_one_cap_and_runner_ups_take_over() {
        for seed in 1..40u64 {
            let fleet = ids("rov-", 31, seed);
            let fleet: Vec<&str> = fleet.iter().map(String::as_str).collect();
            let members = ids("svc-", 3, seed * 7919);
            let members: Vec<&str> = members.iter().map(String::as_str).collect();
            let a = assign(&members, &fleet);
            assert_eq!(a.roles.len(), 31);
            for m in &members {
                let share = a.roles.values().filter(|(o, _)| o == m).count();
                // At most ⌈31/3⌉ = 11, so at least 31 − 2·11 = 9.
                assert!(
                    (9..=11).contains(&share),
                    "seed {seed}: {m} owns {share} of 31"
                );
            }
            // The runner-up is whom the vehicle goes to when its owner vanishes.
            for gone in &members {
                let rest: Vec<&str> = members.iter().copied().filter(|m| m != gone).collect();
                let b = assign(&rest, &fleet);
                for (v, (owner, runner_up)) in &a.roles {
                    if owner == gone {
                        assert_eq!(Some(&b.roles[v].0), runner_up.as_ref(), "seed {seed}: {v}");
                    }
                }
            }
            // A join moves at most about half again the minimal share.
            let mut four = members.clone();
            four.push("svc-new");
            let c = assign(&four, &fleet);
            let moved = fleet
                .iter()
                .filter(|v| a.roles[**v].0 != c.roles[**v].0)
                .count();
            let to_new = c.roles.values().filter(|(o, _)| o == "svc-new").count();
            assert!((7..=8).contains(&to_new), "seed {seed}: {to_new}");
            assert!(
                moved <= to_new + to_new / 2 + 1,
                "seed {seed}: {moved} moved"
            );
        }
        assert_eq!(
            assign(&["only"], &["v1", "v2"]).roles["v1"],
            ("only".into(), None)
        );
        assert!(assign(&[], &["v1"]).roles.is_empty());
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
