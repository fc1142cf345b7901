//! Recording what a scorer needs from a live Zenoh session.

use fleetdiag_proto::v1;

/// Live recording of everything a scorer needs: every ground truth, fault
/// event and estimate update, as they arrive.
pub struct Recorder {
    recording: std::sync::Arc<std::sync::Mutex<v1::Recording>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder").finish_non_exhaustive()
    }
}

impl Recorder {
    /// Subscribes to truths, events and estimates; `on_event` sees each event
    /// as it arrives (e.g. to print it).
    pub async fn start(
        session: &zenoh::Session,
        on_event: impl Fn(&v1::FaultEvent) + Send + Sync + 'static,
    ) -> zenoh::Result<Recorder> {
        use fleetdiag_proto::{codec, keys};
        type Shared = std::sync::Arc<std::sync::Mutex<v1::Recording>>;
        let recording: Shared = Default::default();
        async fn subscribe<T: Send + 'static>(
            session: &zenoh::Session,
            key: &'static str,
            recording: &Shared,
            decode: fn(&[u8]) -> Result<T, fleetdiag_proto::codec::DecodeError>,
            store: impl Fn(&mut v1::Recording, T) + Send + Sync + 'static,
        ) -> zenoh::Result<zenoh::pubsub::Subscriber<()>> {
            let r = recording.clone();
            session
                .declare_subscriber(key)
                .callback(move |s| {
                    if let Ok(m) = decode(&s.payload().to_bytes()) {
                        store(&mut r.lock().unwrap_or_else(|p| p.into_inner()), m);
                    }
                })
                .await
        }
        let subscribers = vec![
            subscribe(
                session,
                keys::ALL_TRUTH,
                &recording,
                codec::decode_truth,
                |r, t| r.truths.push(t),
            )
            .await?,
            subscribe(
                session,
                keys::ALL_EVENTS,
                &recording,
                codec::decode_event,
                move |r, e| {
                    on_event(&e);
                    r.events.push(e);
                },
            )
            .await?,
            subscribe(
                session,
                keys::ALL_ESTIMATES,
                &recording,
                codec::decode_estimate,
                |r, e| r.estimates.push(e),
            )
            .await?,
        ];
        Ok(Recorder {
            recording,
            _subscribers: subscribers,
        })
    }

    /// What has been recorded so far.
    pub fn snapshot(&self) -> v1::Recording {
        self.recording
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}
