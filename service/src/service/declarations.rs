//! Declaring the measurement keys of a worker's streams to zenoh, so that
//! their batches reuse a cached route, and undeclaring them past its share.

use super::worker::Worker;

impl Worker {
    /// Every tick: declares the measurement keys of this worker's streams
    /// once their number has held still for a tick within its share of
    /// `zenoh.declared_streams`, and undeclares them all when it exceeds
    /// it. zenoh then holds a resource for each key in its routing tables,
    /// and every batch on it reuses the route cached there instead of
    /// matching the key against every subscription anew. Waiting for the
    /// count to settle keeps a fleet that appears at once, beyond the
    /// share, from being declared and undeclared on the way, which leaves
    /// the routing dearer than never declaring (docs/performance.md).
    pub(super) fn manage_declarations(&mut self) {
        let streams = self.banks.len();
        let settled = streams == std::mem::replace(&mut self.streams_at_last_tick, streams);
        if streams > self.declaration_share {
            self.undeclare_routes();
        } else if settled && self.declared < streams {
            use zenoh::Wait;
            for (stream, entry) in self.banks.iter_mut().filter(|(_, e)| e.route_key.is_none()) {
                // Still declared if its stream has sent nothing since.
                let key = match self.pending_undeclare.take(stream) {
                    Some(key) => Ok(key),
                    None => self
                        .session
                        .declare_keyexpr(entry.id.measurements_key())
                        .wait(),
                };
                // A failure only costs the saving.
                match key {
                    Ok(key) => {
                        entry.route_key = Some(key);
                        self.declared += 1;
                        self.metrics.declared_streams.increment(1.0);
                    }
                    Err(e) => {
                        tracing::debug!(thruster = %entry.id, error = %e, "measurement key not declared");
                    }
                }
            }
        }
    }

    /// Undeclares every stream's key, once the worker has more streams than
    /// its share. Some keys declared and the rest not is the worst case:
    /// each batch on an undeclared key is matched against a routing tree
    /// that the declared ones have made large, while declaring every key of
    /// a fleet that large saves nothing (docs/performance.md).
    ///
    /// The streams are running, so the keys are handed to the receive
    /// threads to undeclare (see [`PendingUndeclare`]).
    fn undeclare_routes(&mut self) {
        if self.declared == 0 {
            return;
        }
        for (stream, entry) in self.banks.iter_mut() {
            if let Some(key) = entry.route_key.take() {
                self.pending_undeclare.hand_over(stream.clone(), key);
            }
        }
        self.metrics
            .declared_streams
            .decrement(self.declared as f64);
        tracing::info!(
            worker = self.index,
            streams = self.banks.len(),
            share = self.declaration_share,
            "more streams than this worker's share of zenoh.declared_streams: their keys are undeclared"
        );
        self.declared = 0;
    }
}
