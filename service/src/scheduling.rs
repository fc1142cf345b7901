//! Real-time scheduling of the service's threads (`service.realtime_priority`).
//!
//! # Why
//!
//! The service shares its box with other work (a router, the vehicle
//! gateways, and in the benchmark the publisher). Under the normal policy a
//! worker woken by a batch waits for the CPU behind whatever is running, one
//! time slice after another, far longer than it takes to process. Under
//! `SCHED_FIFO` a woken service thread preempts every normal task at once;
//! a publisher sharing the cores then gets only what the service leaves.
//! The latencies with and without it: docs/performance.md.
//!
//! # How
//!
//! [`apply`] sets `SCHED_FIFO` on the calling thread. Threads inherit their
//! creator's policy, so it is called by `fleetdiag run` before the tokio
//! runtime exists: every thread created after it, tokio's and zenoh's,
//! runs at that priority. (`SCHED_RESET_ON_FORK` would keep it from child
//! processes, but the kernel applies it to new threads too, so it is not
//! set: the service starts no processes.)
//!
//! # What it costs
//!
//! A service thread runs until it blocks. Under overload the workers still
//! block once their queues run dry, and the receive threads on their
//! sockets; the kernel in any case keeps 5% of each second for normal tasks
//! (`/proc/sys/kernel/sched_rt_runtime_us`). On a box whose other work
//! matters more than the diagnosis' latency, leave it at 0.

/// Highest `SCHED_FIFO` priority on Linux.
pub const MAX_PRIORITY: u8 = 99;

/// Why the scheduling could not be set.
#[derive(Debug, thiserror::Error)]
pub enum SchedulingError {
    /// The process may not use this priority.
    #[error(
        "realtime_priority = {priority} needs CAP_SYS_NICE or a real-time priority limit \
         (RLIMIT_RTPRIO) of at least {priority}; this process's limit is {limit}. Under \
         systemd set LimitRTPRIO={priority} (deploy/systemd/fleetdiag.service), in a \
         container add the SYS_NICE capability, or set realtime_priority = 0"
    )]
    NotPermitted {
        /// The priority asked for.
        priority: u8,
        /// The process's RLIMIT_RTPRIO.
        limit: String,
    },
    /// Out of 1–99.
    #[error("realtime_priority = {0} is out of range: 0 (normal scheduling) or 1–99")]
    OutOfRange(u8),
    /// Any other failure of the system call.
    #[error("setting SCHED_FIFO {priority}: {source}")]
    System {
        /// The priority asked for.
        priority: u8,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not Linux.
    #[error("realtime_priority is only supported on Linux")]
    Unsupported,
}

/// The scheduling of the calling thread: `Some(priority)` under
/// `SCHED_FIFO`, `None` under any other policy.
pub fn current() -> Option<u8> {
    imp::current()
}

/// Whether this process may use `SCHED_FIFO` at `priority`: tried on a
/// thread of its own, which then ends, so that no other thread changes.
pub fn permitted(priority: u8) -> bool {
    std::thread::spawn(move || apply(priority).is_ok())
        .join()
        .unwrap_or(false)
}

/// Puts the calling thread, and every thread it creates from now on, under
/// `SCHED_FIFO` at `priority` (1–99); 0 does nothing.
pub fn apply(priority: u8) -> Result<(), SchedulingError> {
    if priority == 0 {
        return Ok(());
    }
    if priority > MAX_PRIORITY {
        return Err(SchedulingError::OutOfRange(priority));
    }
    imp::set_fifo(priority)
}

#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
mod imp {
    use super::SchedulingError;

    pub fn set_fifo(priority: u8) -> Result<(), SchedulingError> {
        let param = libc::sched_param {
            sched_priority: i32::from(priority),
        };
        // SAFETY: `param` is a valid, initialised sched_param that outlives
        // the call; pid 0 is the calling thread. No memory is shared.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            return Ok(());
        }
        let source = std::io::Error::last_os_error();
        if source.raw_os_error() == Some(libc::EPERM) {
            return Err(SchedulingError::NotPermitted {
                priority,
                limit: rtprio_limit(),
            });
        }
        Err(SchedulingError::System { priority, source })
    }

    pub fn current() -> Option<u8> {
        // SAFETY: no arguments but the calling thread's pid 0.
        let policy = unsafe { libc::sched_getscheduler(0) };
        if policy & !libc::SCHED_RESET_ON_FORK != libc::SCHED_FIFO {
            return None;
        }
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: `param` is a valid sched_param the call writes into.
        let rc = unsafe { libc::sched_getparam(0, &mut param) };
        (rc == 0).then(|| u8::try_from(param.sched_priority).unwrap_or(0))
    }

    /// The soft RLIMIT_RTPRIO, as `/proc/self/limits` shows it.
    fn rtprio_limit() -> String {
        std::fs::read_to_string("/proc/self/limits")
            .ok()
            .and_then(|text| {
                let line = text
                    .lines()
                    .find(|l| l.starts_with("Max realtime priority"))?;
                line.split_whitespace().nth(3).map(str::to_string)
            })
            .unwrap_or_else(|| "unknown".into())
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    use super::SchedulingError;

    pub fn set_fifo(_priority: u8) -> Result<(), SchedulingError> {
        Err(SchedulingError::Unsupported)
    }

    pub fn current() -> Option<u8> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_leaves_the_thread_alone_and_100_is_refused() {
        std::thread::spawn(|| {
            let before = current();
            apply(0).expect("0 is a no-op");
            assert_eq!(current(), before);
            assert!(matches!(apply(100), Err(SchedulingError::OutOfRange(100))));
            assert_eq!(current(), before);
        })
        .join()
        .expect("thread");
    }

    /// On a thread of its own (the policy is per thread): either it is set
    /// and reads back, with the threads created after it inheriting it, or
    /// it is refused with the reason and the thread is left as it was.
    #[test]
    fn fifo_is_set_and_inherited_or_refused_with_the_reason() {
        std::thread::spawn(|| match apply(3) {
            Ok(()) => {
                assert_eq!(current(), Some(3));
                let child = std::thread::spawn(current).join().expect("child");
                assert_eq!(child, Some(3), "a thread created after inherits it");
            }
            Err(e @ SchedulingError::NotPermitted { .. }) => {
                let text = e.to_string();
                assert!(text.contains("LimitRTPRIO=3"), "{text}");
                assert_eq!(current(), None);
            }
            Err(e) => panic!("unexpected: {e}"),
        })
        .join()
        .expect("thread");
    }
}
