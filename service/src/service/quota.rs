//! Bank quotas: at most `max_thrusters_per_vehicle` streams per vehicle and
//! `max_banks` in all hold a bank or an announced model, so that one
//! vehicle naming new thruster ids cannot exhaust memory. Shared by the
//! workers (a vehicle's streams hash to several); taken and released only
//! when a stream appears or retires, never per batch.

use std::collections::HashMap;
use std::sync::Mutex;

/// The slots in use, by vehicle.
#[derive(Debug)]
pub(super) struct Quota {
    per_vehicle: u32,
    total: usize,
    used: Mutex<Used>,
}

#[derive(Debug, Default)]
struct Used {
    by_vehicle: HashMap<Box<str>, u32>,
    total: usize,
}

/// Why a slot was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Refused {
    /// The vehicle has `max_thrusters_per_vehicle` streams already.
    Vehicle(u32),
    /// The service has `max_banks` streams already.
    Service(usize),
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Vehicle(n) => write!(
                f,
                "the vehicle has its {n} thrusters (service.max_thrusters_per_vehicle)"
            ),
            Self::Service(n) => write!(f, "the service has its {n} banks (service.max_banks)"),
        }
    }
}

impl Quota {
    /// Quotas of `per_vehicle` streams per vehicle and `total` in all.
    pub(super) fn new(per_vehicle: u32, total: usize) -> Self {
        Self {
            per_vehicle,
            total,
            used: Mutex::new(Used::default()),
        }
    }

    /// Takes a slot for a new stream of `vehicle`.
    pub(super) fn take(&self, vehicle: &str) -> Result<(), Refused> {
        let mut used = self.used.lock().unwrap_or_else(|e| e.into_inner());
        if used.total >= self.total {
            return Err(Refused::Service(self.total));
        }
        let n = used.by_vehicle.get(vehicle).copied().unwrap_or(0);
        if n >= self.per_vehicle {
            return Err(Refused::Vehicle(self.per_vehicle));
        }
        used.by_vehicle.insert(vehicle.into(), n + 1);
        used.total += 1;
        Ok(())
    }

    /// Gives back the slot of a retired stream of `vehicle`.
    pub(super) fn release(&self, vehicle: &str) {
        let mut used = self.used.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = used.by_vehicle.get_mut(vehicle) {
            *n -= 1;
            if *n == 0 {
                used.by_vehicle.remove(vehicle);
            }
            used.total -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_vehicle_is_held_to_its_share_and_the_service_to_its_total() {
        let q = Quota::new(2, 3);
        assert_eq!(q.take("auv-1"), Ok(()));
        assert_eq!(q.take("auv-1"), Ok(()));
        assert_eq!(q.take("auv-1"), Err(Refused::Vehicle(2)));
        assert_eq!(q.take("auv-2"), Ok(()));
        assert_eq!(q.take("auv-3"), Err(Refused::Service(3)));
        q.release("auv-1");
        assert_eq!(q.take("auv-3"), Ok(()));
        assert_eq!(q.take("auv-1"), Err(Refused::Service(3)));
    }

    #[test]
    fn releasing_what_was_never_taken_changes_nothing() {
        let q = Quota::new(1, 1);
        q.release("auv-9");
        assert_eq!(q.take("auv-1"), Ok(()));
        assert_eq!(q.take("auv-2"), Err(Refused::Service(1)));
    }
}
