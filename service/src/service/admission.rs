//! Stream admission: whether a batch continues its thruster's stream, by
//! its sequence number and sample times alone (no bank, no I/O).
//!
//! A publisher numbers its batches from any start and may restart (from
//! scratch, or with its clock set back); a lossy link drops batches; a
//! replayed batch repeats one. Each case is told apart here.

use std::fmt;

/// Consecutive whole batches behind the bank's last sample time, or
/// numbered at or below the last batch with older samples, after which the
/// stream is taken to have restarted (they are rejected until then).
pub(super) const RESET_AFTER_BATCHES: u32 = 3;

/// Largest forward jump of a batch sequence counted as lost batches; a larger
/// one is a new numbering (2³² batches is 50 days at 1 kHz, batch 1).
pub(super) const MAX_PLAUSIBLE_GAP: u64 = 1 << 32;

/// What admission remembers of a stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(super) struct StreamClock {
    /// The last admitted batch's sequence number.
    pub last_sequence: Option<u64>,
    /// Consecutive batches rejected as sequence repeats.
    pub repeat_batches: u32,
    /// Consecutive admitted batches wholly behind the bank's last sample.
    pub backwards_batches: u32,
}

/// The verdict on one batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Admission {
    /// The next batch of the stream.
    Continue,
    /// Admitted after `missing` lost batches: the bank re-synchronises.
    Gap {
        /// Batches lost before this one.
        missing: u64,
    },
    /// Admitted as the start of a new stream epoch.
    Reset(StreamReset),
    /// A repeat of an admitted batch: rejected.
    Repeat {
        /// The last admitted sequence number.
        last: u64,
    },
}

/// Why a stream was taken to have restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum StreamReset {
    /// Numbered from scratch with newer samples.
    Renumbered {
        /// This batch's sequence.
        sequence: u64,
        /// The last admitted one.
        last: u64,
    },
    /// A run of repeats with older samples: restarted with its clock set back.
    RepeatedRun {
        /// Batches in the run, this one included.
        batches: u32,
        /// The last admitted sequence.
        last: u64,
    },
    /// A forward jump no outage explains.
    SequenceJump {
        /// The last admitted sequence.
        last: u64,
        /// This batch's sequence.
        sequence: u64,
    },
    /// Whole batches behind the bank's clock, more than a few in a row.
    ClockBack,
}

impl fmt::Display for StreamReset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Renumbered { sequence, last } => write!(
                f,
                "sequence {sequence} after {last} with newer samples: publisher restarted"
            ),
            Self::RepeatedRun { batches, last } => write!(
                f,
                "{batches} batches in a row numbered at or below {last}: publisher restarted"
            ),
            Self::SequenceJump { last, sequence } => {
                write!(f, "sequence jumped from {last} to {sequence}")
            }
            Self::ClockBack => write!(f, "sample clock went back for good"),
        }
    }
}

/// A batch's identity for admission.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct BatchStamp {
    /// `MeasurementBatch.sequence`.
    pub sequence: u64,
    /// Sample time of its first sample, ns (None: empty batch).
    pub first_t_ns: Option<i64>,
    /// Sample time of its last sample, ns.
    pub last_t_ns: Option<i64>,
}

impl StreamClock {
    /// Admits or rejects a batch; `bank_last_ns` is the bank's last sample
    /// time (None after a re-synchronisation). Updates the clock.
    pub fn admit(&mut self, batch: BatchStamp, bank_last_ns: Option<i64>) -> Admission {
        let newer = batch.first_t_ns.unwrap_or(i64::MIN) > bank_last_ns.unwrap_or(i64::MAX);
        let sequence = batch.sequence;
        let verdict = match self.last_sequence {
            Some(last) if sequence <= last && newer => {
                Admission::Reset(StreamReset::Renumbered { sequence, last })
            }
            Some(last) if sequence <= last && self.repeat_batches >= RESET_AFTER_BATCHES => {
                Admission::Reset(StreamReset::RepeatedRun {
                    batches: self.repeat_batches + 1,
                    last,
                })
            }
            Some(last) if sequence <= last => {
                self.repeat_batches += 1;
                return Admission::Repeat { last };
            }
            Some(last) if sequence - last > MAX_PLAUSIBLE_GAP => {
                Admission::Reset(StreamReset::SequenceJump { last, sequence })
            }
            Some(last) if sequence > last + 1 => Admission::Gap {
                missing: sequence - last - 1,
            },
            _ => Admission::Continue,
        };
        self.last_sequence = Some(sequence);
        self.repeat_batches = 0;
        // A gap or a reset re-synchronises the bank: nothing is behind it then.
        let bank_last_ns = match verdict {
            Admission::Continue => bank_last_ns,
            _ => None,
        };
        let behind = batch.last_t_ns.unwrap_or(i64::MAX) < bank_last_ns.unwrap_or(i64::MIN);
        self.backwards_batches = if behind {
            self.backwards_batches + 1
        } else {
            0
        };
        if self.backwards_batches > RESET_AFTER_BATCHES {
            self.backwards_batches = 0;
            return Admission::Reset(StreamReset::ClockBack);
        }
        verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    /// A 10-sample batch at 1 kHz starting at `t0_ms`.
    fn stamp(sequence: u64, t0_ms: i64) -> BatchStamp {
        BatchStamp {
            sequence,
            first_t_ns: Some(t0_ms * MS),
            last_t_ns: Some((t0_ms + 9) * MS),
        }
    }

    /// Admits `stamps` in order, the bank's clock following the admitted ones.
    fn run(stamps: &[BatchStamp]) -> Vec<Admission> {
        let mut clock = StreamClock::default();
        let mut bank: Option<i64> = None;
        stamps
            .iter()
            .map(|&s| {
                let a = clock.admit(s, bank);
                match a {
                    Admission::Repeat { .. } => {}
                    Admission::Continue => bank = s.last_t_ns.max(bank),
                    _ => bank = s.last_t_ns,
                }
                a
            })
            .collect()
    }

    #[test]
    fn consecutive_batches_continue_from_any_start() {
        let a = run(&[stamp(7, 0), stamp(8, 10), stamp(9, 20)]);
        assert!(a.iter().all(|v| *v == Admission::Continue), "{a:?}");
    }

    #[test]
    fn lost_batches_are_a_gap_of_their_number() {
        let a = run(&[stamp(1, 0), stamp(4, 40)]);
        assert_eq!(a[1], Admission::Gap { missing: 2 });
    }

    #[test]
    fn a_repeat_is_rejected_and_the_stream_goes_on() {
        let a = run(&[stamp(1, 0), stamp(2, 10), stamp(2, 10), stamp(3, 20)]);
        assert_eq!(a[2], Admission::Repeat { last: 2 });
        assert_eq!(a[3], Admission::Continue);
    }

    #[test]
    fn renumbering_with_newer_samples_is_a_restart() {
        let a = run(&[stamp(50, 0), stamp(0, 100)]);
        assert_eq!(
            a[1],
            Admission::Reset(StreamReset::Renumbered {
                sequence: 0,
                last: 50
            })
        );
    }

    #[test]
    fn a_restart_with_the_clock_set_back_is_followed_after_a_few_batches() {
        // Numbered from 0 again, samples from an earlier time.
        let mut stamps = vec![stamp(10, 1000), stamp(11, 1010)];
        stamps.extend((0..5).map(|i| stamp(i, i as i64 * 10)));
        let a = run(&stamps);
        for v in &a[2..5] {
            assert!(matches!(v, Admission::Repeat { last: 11 }), "{a:?}");
        }
        assert_eq!(
            a[5],
            Admission::Reset(StreamReset::RepeatedRun {
                batches: 4,
                last: 11
            })
        );
        assert_eq!(a[6], Admission::Continue);
    }

    #[test]
    fn an_implausible_jump_is_a_new_numbering() {
        let a = run(&[stamp(1, 0), stamp(1 + MAX_PLAUSIBLE_GAP + 1, 10)]);
        assert!(matches!(
            a[1],
            Admission::Reset(StreamReset::SequenceJump { last: 1, .. })
        ));
    }

    #[test]
    fn a_clock_that_went_back_is_followed_after_a_few_batches() {
        // Sequence continues, but the samples restart at t = 0.
        let mut clock = StreamClock::default();
        assert_eq!(clock.admit(stamp(1, 5000), None), Admission::Continue);
        let bank = Some(5009 * MS);
        for seq in 2..=(1 + RESET_AFTER_BATCHES as u64) {
            assert_eq!(
                clock.admit(stamp(seq, seq as i64 * 10), bank),
                Admission::Continue
            );
        }
        assert_eq!(
            clock.admit(stamp(5, 50), bank),
            Admission::Reset(StreamReset::ClockBack)
        );
        assert_eq!(clock.backwards_batches, 0);
    }

    #[test]
    fn an_empty_batch_is_neither_newer_nor_behind() {
        let empty = BatchStamp {
            sequence: 2,
            first_t_ns: None,
            last_t_ns: None,
        };
        let mut clock = StreamClock::default();
        clock.admit(stamp(1, 0), None);
        assert_eq!(clock.admit(empty, Some(9 * MS)), Admission::Continue);
        assert_eq!(clock.backwards_batches, 0);
    }
}
