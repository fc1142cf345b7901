//! The step loop of one admitted batch: each sample through its bank,
//! and what the outputs make due (events, estimate updates).

use fleetdiag_fdi::Output;
use fleetdiag_proto::v1;

use super::entry::{Entry, converged_due, estimate_due};
use crate::observe::Reason;
use crate::wire;

/// Steps an admitted batch's samples through the entry's bank: its events
/// (numbered), the estimate updates due, and the samples accepted.
pub(super) fn step_samples(
    entry: &mut Entry,
    samples: &[fleetdiag_fdi::Sample],
    keep_last: bool,
    estimate_interval_ns: i64,
    instance: &str,
) -> Stepped {
    let mut stepped = Stepped::default();
    for sample in samples {
        let result = entry.bank.step(sample);
        match &result {
            Ok(out) => {
                stepped.accepted += 1;
                // Looked at where the step left it: copying it right after
                // the step's narrower stores stalls (store forwarding).
                if keep_last {
                    stepped.last_output = Some(*out);
                }
                if let Some(tr) = &out.transition {
                    entry.event_sequence += 1;
                    stepped.events.push(wire::fault_event(
                        &entry.id,
                        entry.event_sequence,
                        tr,
                        out,
                        instance,
                    ));
                }
                if converged_due(entry, out) {
                    let mut update = wire::estimate_update(&entry.id, out, instance);
                    update.converged = true;
                    stepped.estimates.push(update);
                } else if estimate_due(entry, out, estimate_interval_ns) {
                    stepped
                        .estimates
                        .push(wire::estimate_update(&entry.id, out, instance));
                }
            }
            Err(e) => entry.reject(Reason::from_sample(e.reason()), 1, e),
        }
    }
    stepped
}

/// What stepping one batch produced.
#[derive(Debug, Default)]
pub(super) struct Stepped {
    pub(super) accepted: u64,
    pub(super) events: Vec<v1::FaultEvent>,
    pub(super) estimates: Vec<v1::EstimateUpdate>,
    /// The last output, kept only while a restored fault waits for it.
    pub(super) last_output: Option<Output>,
}
