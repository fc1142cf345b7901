//! Every Zenoh key expression of fleetdiag, built and parsed here only.
//!
//! ```text
//! fleet/{vehicle}/thruster/{thruster}/measurements   MeasurementBatch   (vehicle → service)
//! fleet/{vehicle}/thruster/{thruster}/model          ThrusterModel      (vehicle → service)
//! fleet/{vehicle}/thruster/{thruster}/truth          GroundTruth        (simulator → scorer)
//! diag/{vehicle}/thruster/{thruster}/events          FaultEvent         (service → consumers)
//! diag/{vehicle}/thruster/{thruster}/estimates       EstimateUpdate     (service → consumers)
//! diag/{vehicle}/thruster/{thruster}/status          ThrusterStatus     (queryable; final stale status is also put)
//! diag/{vehicle}/thruster/{thruster}/history         FaultEvent         (queryable: the stored event log, oldest first)
//! diag/{vehicle}/thruster/{thruster}/baseline        Baseline           (put on each change of the learned baseline)
//! diag/{vehicle}/thruster/{thruster}/commission      Baseline           (queryable, operators only: re-commission, reply = the restarted baseline)
//! diag/instances/{instance}                          liveliness token of a service instance
//! fleet/{vehicle}/online                             liveliness token of a vehicle's gateway (presence)
//! diag/cluster/{group}/members/{instance}            liveliness token of a member of a service group
//! diag/cluster/{group}/handover/{vehicle}            Handover   (queried by the old owner on a graceful move; the new owner acknowledges)
//! diag/cluster/{group}/state/{vehicle}               Handover   (queryable of the owner: its replica for the runner-up)
//! ```
//!
//! Vehicle, thruster and instance ids are 1–64 characters of
//! `[A-Za-z0-9_.-]`, so they are always a single, wildcard-free chunk.

/// Subscription of the service to every measurement stream.
pub const ALL_MEASUREMENTS: &str = "fleet/*/thruster/*/measurements";
/// Subscription of the service to every model announcement.
pub const ALL_MODELS: &str = "fleet/*/thruster/*/model";
/// Every simulator ground truth.
pub const ALL_TRUTH: &str = "fleet/*/thruster/*/truth";
/// Every fault event.
pub const ALL_EVENTS: &str = "diag/*/thruster/*/events";
/// Every estimate update.
pub const ALL_ESTIMATES: &str = "diag/*/thruster/*/estimates";
/// Every status key (the service's queryable).
pub const ALL_STATUS: &str = "diag/*/thruster/*/status";
/// Every history key (the service's queryable of the stored event log).
pub const ALL_HISTORY: &str = "diag/*/thruster/*/history";
/// Every baseline key.
pub const ALL_BASELINES: &str = "diag/*/thruster/*/baseline";
/// Every commission key (the service's queryable of re-commissioning requests).
pub const ALL_COMMISSION: &str = "diag/*/thruster/*/commission";
/// Every instance liveliness token.
pub const ALL_INSTANCES: &str = "diag/instances/*";

/// A thruster's identity in the fleet.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ThrusterId {
    /// Vehicle id.
    pub vehicle: String,
    /// Thruster id within the vehicle.
    pub thruster: String,
}

/// What a fleet key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FleetChannel {
    /// `…/measurements`.
    Measurements,
    /// `…/model`.
    Model,
    /// `…/truth` (simulator ground truth).
    Truth,
}

/// What a diag key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DiagChannel {
    /// `…/events`.
    Events,
    /// `…/estimates`.
    Estimates,
    /// `…/status`.
    Status,
    /// `…/history`.
    History,
    /// `…/baseline`.
    Baseline,
    /// `…/commission`.
    Commission,
}

/// Why a key or id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// An id is not 1–64 of `[A-Za-z0-9_.-]`.
    #[error("id {id:?} is not 1–64 of [A-Za-z0-9_.-]")]
    BadId {
        /// The id.
        id: String,
    },
    /// A key does not have the expected shape.
    #[error("{key:?} is not {expected}")]
    Shape {
        /// The key.
        key: String,
        /// The shape it should have.
        expected: &'static str,
    },
    /// A key's last chunk names no channel.
    #[error("unknown channel {channel:?} in {key:?}")]
    UnknownChannel {
        /// The key.
        key: String,
        /// Its last chunk.
        channel: String,
    },
}

fn bad_id(id: &str) -> KeyError {
    KeyError::BadId { id: id.to_string() }
}

/// Whether `id` is a valid vehicle, thruster or instance id.
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'.' | b'-'))
}

impl ThrusterId {
    /// A checked id.
    pub fn new(vehicle: &str, thruster: &str) -> Result<Self, KeyError> {
        for id in [vehicle, thruster] {
            if !valid_id(id) {
                return Err(bad_id(id));
            }
        }
        Ok(Self {
            vehicle: vehicle.to_string(),
            thruster: thruster.to_string(),
        })
    }

    fn key(&self, root: &str, leaf: &str) -> String {
        format!("{root}/{}/thruster/{}/{leaf}", self.vehicle, self.thruster)
    }

    /// `fleet/{vehicle}/thruster/{thruster}/measurements`.
    pub fn measurements_key(&self) -> String {
        self.key("fleet", "measurements")
    }

    /// `fleet/{vehicle}/thruster/{thruster}/truth`.
    pub fn truth_key(&self) -> String {
        self.key("fleet", "truth")
    }

    /// `fleet/{vehicle}/thruster/{thruster}/model`.
    pub fn model_key(&self) -> String {
        self.key("fleet", "model")
    }

    /// `diag/{vehicle}/thruster/{thruster}/events`.
    pub fn events_key(&self) -> String {
        self.key("diag", "events")
    }

    /// `diag/{vehicle}/thruster/{thruster}/estimates`.
    pub fn estimates_key(&self) -> String {
        self.key("diag", "estimates")
    }

    /// `diag/{vehicle}/thruster/{thruster}/status`.
    pub fn status_key(&self) -> String {
        self.key("diag", "status")
    }

    /// `diag/{vehicle}/thruster/{thruster}/history`.
    pub fn history_key(&self) -> String {
        self.key("diag", "history")
    }

    /// `diag/{vehicle}/thruster/{thruster}/baseline`.
    pub fn baseline_key(&self) -> String {
        self.key("diag", "baseline")
    }

    /// `diag/{vehicle}/thruster/{thruster}/commission`.
    pub fn commission_key(&self) -> String {
        self.key("diag", "commission")
    }

    /// `{vehicle}/thruster/{thruster}`: the stream part shared by all its keys
    /// (what [`split_fleet_key`] returns as `stream`).
    pub fn stream(&self) -> String {
        stream_of(&self.vehicle, &self.thruster)
    }

    /// The id of a stream `{vehicle}/thruster/{thruster}`.
    pub fn from_stream(stream: &str) -> Result<Self, KeyError> {
        let (vehicle, thruster) =
            stream
                .split_once("/thruster/")
                .ok_or_else(|| KeyError::Shape {
                    key: stream.to_string(),
                    expected: "{vehicle}/thruster/{thruster}",
                })?;
        Self::new(vehicle, thruster)
    }
}

/// `{vehicle}/thruster/{thruster}` of unchecked ids (e.g. from a decoded
/// message); [`ThrusterId::stream`] of checked ones.
pub fn stream_of(vehicle: &str, thruster: &str) -> String {
    format!("{vehicle}/thruster/{thruster}")
}

impl std::fmt::Display for ThrusterId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.vehicle, self.thruster)
    }
}

fn parse_diag(key: &str) -> Result<(ThrusterId, String), KeyError> {
    let root = "diag";
    let mut parts = key.split('/');
    let (Some(r), Some(vehicle), Some("thruster"), Some(thruster), Some(leaf), None) = (
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
    ) else {
        return Err(KeyError::Shape {
            key: key.to_string(),
            expected: "diag/{vehicle}/thruster/{thruster}/{channel}",
        });
    };
    if r != root {
        return Err(KeyError::Shape {
            key: key.to_string(),
            expected: "diag/{vehicle}/thruster/{thruster}/{channel}",
        });
    }
    Ok((ThrusterId::new(vehicle, thruster)?, leaf.to_string()))
}

/// Parses a `fleet/…` key.
pub fn parse_fleet_key(key: &str) -> Result<(ThrusterId, FleetChannel), KeyError> {
    let parts = split_fleet_key(key)?;
    Ok((
        ThrusterId {
            vehicle: parts.vehicle.to_string(),
            thruster: parts.thruster.to_string(),
        },
        parts.channel,
    ))
}

/// A `fleet/…` key split in place, without allocating: the hot path's view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetKey<'a> {
    /// Vehicle id.
    pub vehicle: &'a str,
    /// Thruster id.
    pub thruster: &'a str,
    /// `{vehicle}/thruster/{thruster}`: unique per thruster, for maps and hashing.
    pub stream: &'a str,
    /// What the key carries.
    pub channel: FleetChannel,
}

/// Where a checked [`FleetKey`]'s parts lie in its key: what the receive
/// path hands a worker with the key, so that the key is split only once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FleetKeySpans {
    vehicle_len: u8,
    thruster_len: u8,
    /// What the key carries.
    pub channel: FleetChannel,
}

impl FleetKey<'_> {
    /// The parts' places in the key (ids are at most 64 bytes).
    pub fn spans(&self) -> FleetKeySpans {
        FleetKeySpans {
            vehicle_len: self.vehicle.len() as u8,
            thruster_len: self.thruster.len() as u8,
            channel: self.channel,
        }
    }
}

impl FleetKeySpans {
    const PREFIX: usize = "fleet/".len();
    const MIDDLE: usize = "/thruster/".len();

    /// The parts of `key`, the key these spans were taken from, without
    /// checking it again (None if it is not that key's shape).
    pub fn apply(self, key: &str) -> Option<FleetKey<'_>> {
        let vehicle_end = Self::PREFIX + usize::from(self.vehicle_len);
        let thruster_start = vehicle_end + Self::MIDDLE;
        let thruster_end = thruster_start + usize::from(self.thruster_len);
        Some(FleetKey {
            vehicle: key.get(Self::PREFIX..vehicle_end)?,
            thruster: key.get(thruster_start..thruster_end)?,
            stream: key.get(Self::PREFIX..thruster_end)?,
            channel: self.channel,
        })
    }
}

/// Splits and checks a `fleet/{vehicle}/thruster/{thruster}/{channel}` key.
pub fn split_fleet_key(key: &str) -> Result<FleetKey<'_>, KeyError> {
    let bad = || KeyError::Shape {
        key: key.to_string(),
        expected: "fleet/{vehicle}/thruster/{thruster}/{channel}",
    };
    let rest = key.strip_prefix("fleet/").ok_or_else(bad)?;
    let (stream, leaf) = rest.rsplit_once('/').ok_or_else(bad)?;
    // Ids hold no '/', so the vehicle ends at the first one. A char split:
    // a string pattern's searcher is dear, and every batch is split twice.
    let (vehicle, thruster) = stream
        .split_once('/')
        .and_then(|(vehicle, rest)| Some((vehicle, rest.strip_prefix("thruster/")?)))
        .ok_or_else(bad)?;
    for id in [vehicle, thruster] {
        if !valid_id(id) {
            return Err(bad_id(id));
        }
    }
    let channel = match leaf {
        "measurements" => FleetChannel::Measurements,
        "model" => FleetChannel::Model,
        "truth" => FleetChannel::Truth,
        other => {
            return Err(KeyError::UnknownChannel {
                key: key.to_string(),
                channel: other.to_string(),
            });
        }
    };
    Ok(FleetKey {
        vehicle,
        thruster,
        stream,
        channel,
    })
}

/// Parses a `diag/…/thruster/…` key.
pub fn parse_diag_key(key: &str) -> Result<(ThrusterId, DiagChannel), KeyError> {
    let (id, leaf) = parse_diag(key)?;
    match leaf.as_str() {
        "events" => Ok((id, DiagChannel::Events)),
        "estimates" => Ok((id, DiagChannel::Estimates)),
        "status" => Ok((id, DiagChannel::Status)),
        "history" => Ok((id, DiagChannel::History)),
        "baseline" => Ok((id, DiagChannel::Baseline)),
        "commission" => Ok((id, DiagChannel::Commission)),
        other => Err(KeyError::UnknownChannel {
            key: key.to_string(),
            channel: other.to_string(),
        }),
    }
}

/// Every vehicle presence token.
pub const ALL_ONLINE: &str = "fleet/*/online";

fn checked(id: &str) -> Result<&str, KeyError> {
    if valid_id(id) {
        Ok(id)
    } else {
        Err(bad_id(id))
    }
}

/// `fleet/{vehicle}/online`: the liveliness token a gateway declares while
/// its vehicle is connected.
pub fn online_key(vehicle: &str) -> Result<String, KeyError> {
    Ok(format!("fleet/{}/online", checked(vehicle)?))
}

/// The vehicle of a `fleet/{vehicle}/online` key.
pub fn vehicle_of_online_key(key: &str) -> Result<&str, KeyError> {
    key.strip_prefix("fleet/")
        .and_then(|rest| rest.strip_suffix("/online"))
        .filter(|v| valid_id(v))
        .ok_or_else(|| KeyError::Shape {
            key: key.to_string(),
            expected: "fleet/{vehicle}/online",
        })
}

/// The measurement and model subscriptions of the vehicles matching
/// `pattern` (an id, or a glob with `*`, e.g. `auv-1*`): zenoh's `$*`
/// matches within a chunk.
pub fn vehicle_subscriptions(pattern: &str) -> Result<[String; 2], KeyError> {
    let chunk = vehicle_chunk(pattern)?;
    Ok([
        format!("fleet/{chunk}/thruster/*/measurements"),
        format!("fleet/{chunk}/thruster/*/model"),
    ])
}

/// The event and baseline keys of one vehicle's thrusters (what its
/// runner-up replicates).
pub fn vehicle_replication(vehicle: &str) -> Result<[String; 2], KeyError> {
    let v = checked(vehicle)?;
    Ok([
        format!("diag/{v}/thruster/*/events"),
        format!("diag/{v}/thruster/*/baseline"),
    ])
}

fn vehicle_chunk(pattern: &str) -> Result<String, KeyError> {
    let ok = !pattern.is_empty()
        && pattern.len() <= 64
        && pattern.split('*').all(|p| p.is_empty() || valid_id(p));
    if !ok {
        return Err(bad_id(pattern));
    }
    if pattern.chars().all(|c| c == '*') {
        return Ok("*".into());
    }
    // Runs of `*` are one wildcard; `$*` is zenoh's within-chunk one.
    let mut out = String::new();
    for (i, part) in pattern.split('*').enumerate() {
        if i > 0 && !out.ends_with("$*") {
            out.push_str("$*");
        }
        out.push_str(part);
    }
    Ok(out)
}

/// `diag/cluster/{group}/members/{instance}`.
pub fn member_key(group: &str, instance: &str) -> Result<String, KeyError> {
    Ok(format!(
        "diag/cluster/{}/members/{}",
        checked(group)?,
        checked(instance)?
    ))
}

/// Every member token of `group`.
pub fn members_of(group: &str) -> Result<String, KeyError> {
    Ok(format!("diag/cluster/{}/members/*", checked(group)?))
}

/// The instance of a member token key of `group`.
pub fn instance_of_member_key<'a>(group: &str, key: &'a str) -> Result<&'a str, KeyError> {
    key.strip_prefix("diag/cluster/")
        .and_then(|rest| rest.strip_prefix(group))
        .and_then(|rest| rest.strip_prefix("/members/"))
        .filter(|i| valid_id(i))
        .ok_or_else(|| KeyError::Shape {
            key: key.to_string(),
            expected: "diag/cluster/{group}/members/{instance}",
        })
}

/// `diag/cluster/{group}/handover/{vehicle}`.
pub fn handover_key(group: &str, vehicle: &str) -> Result<String, KeyError> {
    Ok(format!(
        "diag/cluster/{}/handover/{}",
        checked(group)?,
        checked(vehicle)?
    ))
}

/// Every handover key of `group`.
pub fn handovers_of(group: &str) -> Result<String, KeyError> {
    Ok(format!("diag/cluster/{}/handover/*", checked(group)?))
}

/// `diag/cluster/{group}/state/{vehicle}`.
pub fn state_key(group: &str, vehicle: &str) -> Result<String, KeyError> {
    Ok(format!(
        "diag/cluster/{}/state/{}",
        checked(group)?,
        checked(vehicle)?
    ))
}

/// Every state key of `group`.
pub fn states_of(group: &str) -> Result<String, KeyError> {
    Ok(format!("diag/cluster/{}/state/*", checked(group)?))
}

/// The vehicle of a handover or state key (its last chunk).
pub fn vehicle_of_cluster_key(key: &str) -> Result<&str, KeyError> {
    key.rsplit_once('/')
        .map(|(_, v)| v)
        .filter(|v| key.starts_with("diag/cluster/") && valid_id(v))
        .ok_or_else(|| KeyError::Shape {
            key: key.to_string(),
            expected: "diag/cluster/{group}/{handover|state}/{vehicle}",
        })
}

/// `diag/instances/{instance}`.
pub fn instance_key(instance: &str) -> Result<String, KeyError> {
    if !valid_id(instance) {
        return Err(bad_id(instance));
    }
    Ok(format!("diag/instances/{instance}"))
}

/// `*` glob matching on ids.
pub fn glob_match(pattern: &str, text: &str) -> bool {
    match pattern.split_once('*') {
        None => pattern == text,
        Some((head, rest)) => {
            let Some(tail) = text.strip_prefix(head) else {
                return false;
            };
            if rest.is_empty() {
                return true;
            }
            (0..=tail.len()).any(|i| tail.is_char_boundary(i) && glob_match(rest, &tail[i..]))
        }
    }
}

#[cfg(test)]
mod tests;
