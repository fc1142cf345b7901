//! Observable events: each one both counts (Prometheus, via the `metrics`
//! facade) and logs (rate-limited), so logs and metrics never disagree.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use fleetdiag_fdi::RejectReason;
use fleetdiag_proto::keys::ThrusterId;

/// Minimum time between two log lines of the same reason.
const LOG_INTERVAL: Duration = Duration::from_secs(5);

/// Why input was dropped or rejected. Per-thruster ones also appear in the
/// thruster's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reason {
    /// A sample with NaN or ±Inf.
    NonFinite,
    /// A sample beyond the plausibility limits.
    OutOfRange,
    /// A sample time equal to the previous one.
    DuplicateTime,
    /// A sample time before the previous one.
    TimeWentBackwards,
    /// A payload that is not a valid message.
    Undecodable,
    /// A batch whose columns differ in length.
    RaggedColumns,
    /// A batch with 0 or more than 1000 samples.
    BatchSize,
    /// Batches missing before this one (sequence jumped).
    SequenceGap,
    /// A batch whose sequence number was already seen.
    SequenceRepeat,
    /// A payload whose ids contradict its key.
    IdMismatch,
    /// An announced model that could not be used.
    BadModel,
    /// A key that does not parse (not attributable to a thruster).
    BadKey,
    /// A new thruster beyond `service.max_thrusters_per_vehicle` or
    /// `service.max_banks`: its batch or announcement created nothing.
    ThrusterQuota,
    /// A worker queue was full: the batch was dropped (not attributable here;
    /// the thruster sees it as a sequence gap).
    QueueFull,
}

impl Reason {
    /// The per-thruster reasons, in status order.
    pub const PER_THRUSTER: [Reason; 11] = [
        Reason::NonFinite,
        Reason::OutOfRange,
        Reason::DuplicateTime,
        Reason::TimeWentBackwards,
        Reason::Undecodable,
        Reason::RaggedColumns,
        Reason::BatchSize,
        Reason::SequenceGap,
        Reason::SequenceRepeat,
        Reason::IdMismatch,
        Reason::BadModel,
    ];

    /// Stable snake-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::NonFinite => RejectReason::NonFinite.as_str(),
            Reason::OutOfRange => RejectReason::OutOfRange.as_str(),
            Reason::DuplicateTime => RejectReason::DuplicateTime.as_str(),
            Reason::TimeWentBackwards => RejectReason::TimeWentBackwards.as_str(),
            Reason::Undecodable => "undecodable",
            Reason::RaggedColumns => "ragged_columns",
            Reason::BatchSize => "batch_size",
            Reason::SequenceGap => "sequence_gap",
            Reason::SequenceRepeat => "sequence_repeat",
            Reason::IdMismatch => "id_mismatch",
            Reason::BadModel => "bad_model",
            Reason::BadKey => "bad_key",
            Reason::ThrusterQuota => "thruster_quota",
            Reason::QueueFull => "queue_full",
        }
    }

    /// Index into [`Reason::PER_THRUSTER`], if per-thruster.
    pub fn slot(self) -> Option<usize> {
        Reason::PER_THRUSTER.iter().position(|&r| r == self)
    }

    /// From a core rejection.
    pub fn from_sample(r: RejectReason) -> Self {
        match r {
            RejectReason::NonFinite => Reason::NonFinite,
            RejectReason::OutOfRange => Reason::OutOfRange,
            RejectReason::DuplicateTime => Reason::DuplicateTime,
            RejectReason::TimeWentBackwards => Reason::TimeWentBackwards,
        }
    }

    /// From a decode error.
    pub fn from_decode(e: &fleetdiag_proto::codec::DecodeError) -> Self {
        match e {
            fleetdiag_proto::codec::DecodeError::Protobuf(_) => Reason::Undecodable,
            fleetdiag_proto::codec::DecodeError::RaggedColumns => Reason::RaggedColumns,
            fleetdiag_proto::codec::DecodeError::BatchSize(_) => Reason::BatchSize,
        }
    }
}

static LAST_LOG: Mutex<Option<HashMap<Reason, (Instant, u64)>>> = Mutex::new(None);

/// Counts `count` items dropped for `reason` and logs, at most once per
/// reason every few seconds, with the number suppressed since.
pub fn dropped(
    reason: Reason,
    count: u64,
    thruster: Option<&ThrusterId>,
    detail: &dyn std::fmt::Display,
) {
    metrics::counter!("fleetdiag_input_rejected_total", "reason" => reason.as_str())
        .increment(count);
    let now = Instant::now();
    let mut guard = LAST_LOG.lock().unwrap_or_else(|e| e.into_inner());
    let map = guard.get_or_insert_with(HashMap::new);
    let entry = map.entry(reason).or_insert((now - LOG_INTERVAL * 2, 0));
    if now.duration_since(entry.0) >= LOG_INTERVAL {
        let suppressed = entry.1;
        *entry = (now, 0);
        drop(guard);
        match thruster {
            Some(id) => {
                tracing::warn!(reason = reason.as_str(), thruster = %id, count, suppressed, "input rejected: {detail}")
            }
            None => tracing::warn!(
                reason = reason.as_str(),
                count,
                suppressed,
                "input rejected: {detail}"
            ),
        }
    } else {
        entry.1 += count;
    }
}

/// An error with its chain of sources, `outer: inner: …`, for logs and
/// error replies (typed errors keep their cause as a source, not in their
/// own message).
#[derive(Debug, Clone, Copy)]
pub struct Chain<'a>(pub &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for Chain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut source = self.0.source();
        while let Some(e) = source {
            write!(f, ": {e}")?;
            source = e.source();
        }
        Ok(())
    }
}
