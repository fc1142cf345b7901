//! The service's configuration file (TOML). Every field has a default; CLI
//! flags override the file. `fleetdiag print-config` prints [`DOCUMENTED_DEFAULT`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use fleetdiag_fdi::BankDesign;

use serde::{Deserialize, Serialize};

use crate::model_file::ModelFile;

/// How the service joins Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// `peer`, `client` or `router`.
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Multicast scouting (off by default: fleets configure their routers).
    pub multicast_scouting: bool,
    /// Receive buffer of each link, bytes (zenoh's
    /// `transport.link.rx.buffer_size`): a pool of 64 KiB batch buffers.
    /// A received batch's buffer stays in use until every measurement
    /// batch in it has left the worker queues; zenoh's default (one
    /// buffer) then allocates and zeroes a fresh 64 KiB for nearly every
    /// read. 4 MiB keeps 64 in the pool; untouched ones cost no RSS.
    pub rx_buffer_bytes: usize,
    /// Most streams whose measurement keys the service declares to zenoh,
    /// shared evenly by the workers: a worker declares the keys of its
    /// streams once their number has held still for 250 ms within its
    /// share, and none beyond it (some declared and the rest not costs more
    /// than none). A batch on a declared key finds its resource in zenoh's
    /// routing tables and reuses the route cached there; on any other key
    /// zenoh computes the route of every batch anew. A declared stream
    /// costs memory, and zenoh looks declared keys up linearly: the figures
    /// are in docs/performance.md. 0: none.
    pub declared_streams: usize,
    /// A full zenoh JSON5 config; the fields above are applied on top.
    pub config_file: Option<PathBuf>,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            connect: Vec::new(),
            listen: Vec::new(),
            multicast_scouting: false,
            rx_buffer_bytes: 4 << 20,
            declared_streams: 2048,
            config_file: None,
        }
    }
}

/// Runtime behaviour of the service.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceSettings {
    /// Instance id for events and the liveliness token; empty: `fleetdiag-{pid}`.
    pub instance_id: String,
    /// Worker tasks owning the banks; 0: one per core.
    pub workers: usize,
    /// Bounded queue between the subscriber and each worker, in batches.
    /// When full, the newest batch is dropped and counted (`queue_full`).
    pub queue_capacity: usize,
    /// A bank with no sample for this long is retired, s.
    pub idle_timeout_s: f64,
    /// Rate of `EstimateUpdate`s while a fault is active, per thruster, Hz (sample time).
    pub estimate_rate_hz: f64,
    /// Prometheus metrics address, e.g. `127.0.0.1:9464`; empty: off.
    pub metrics_addr: String,
    /// Bound on the graceful shutdown, s.
    pub shutdown_timeout_s: f64,
    /// `SCHED_FIFO` priority (1–99) of every thread of `fleetdiag run`, set
    /// before any thread starts, so that a batch is processed as soon as it
    /// arrives instead of after other processes' time slices; 0: normal
    /// scheduling. Needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least this
    /// (systemd: `LimitRTPRIO=`); without it the service refuses to start.
    /// See [`crate::scheduling`].
    pub realtime_priority: u8,
    /// Most thrusters of one vehicle with a bank (or an announced model);
    /// a batch of a further one is counted (`thruster_quota`) and creates
    /// nothing, until one of them retires.
    pub max_thrusters_per_vehicle: u32,
    /// Most banks (or announced models) of the whole service, likewise.
    pub max_banks: usize,
}

impl Default for ServiceSettings {
    fn default() -> Self {
        Self {
            instance_id: String::new(),
            workers: 0,
            queue_capacity: 1024,
            idle_timeout_s: 60.0,
            estimate_rate_hz: 10.0,
            metrics_addr: String::new(),
            shutdown_timeout_s: 5.0,
            realtime_priority: 0,
            max_thrusters_per_vehicle: 32,
            max_banks: 100_000,
        }
    }
}

/// The event store (see `fleetdiag::store`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreSettings {
    /// redb file of the event log and the active faults, relative to the
    /// config file's directory; empty: in memory (history for this run only,
    /// nothing survives a restart).
    pub path: String,
    /// Events kept per thruster; older ones are dropped from the log.
    pub retain_events_per_thruster: u64,
    /// A fault restored from the store is cleared (an event to CLEARED) once
    /// the new bank has been healthy for this long of sample time after its
    /// noise warm-up, s.
    pub restore_confirm_s: f64,
}

impl Default for StoreSettings {
    fn default() -> Self {
        Self {
            path: String::new(),
            retain_events_per_thruster: 10_000,
            restore_confirm_s: 1.0,
        }
    }
}

/// Several instances sharing a fleet (docs/cluster.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterSettings {
    /// The group's name; "" = off: this instance owns every vehicle it is
    /// let see. On: each vehicle whose gateway declares `fleet/{v}/online`
    /// is owned by one live member, by rendezvous hashing of its id.
    pub group: String,
    /// Only vehicles matching one of these ids or `*` globs; empty: all.
    pub vehicles: Vec<String>,
    /// Liveliness lease of this instance's links while in a group, s: a
    /// member that stops answering is taken as gone after about this long
    /// (a killed process's links close at once).
    pub lease_s: f64,
    /// How long a new owner waits for the old one's handover before it
    /// takes the vehicle from its replica, s.
    pub handover_timeout_s: f64,
}

impl Default for ClusterSettings {
    fn default() -> Self {
        Self {
            group: String::new(),
            vehicles: Vec::new(),
            lease_s: 3.0,
            handover_timeout_s: 2.0,
        }
    }
}

impl ClusterSettings {
    /// Whether this instance is a member of a group.
    pub fn enabled(&self) -> bool {
        !self.group.is_empty()
    }

    /// Whether `vehicle` passes the static `vehicles` restriction.
    pub fn admits(&self, vehicle: &str) -> bool {
        self.vehicles.is_empty()
            || self
                .vehicles
                .iter()
                .any(|p| fleetdiag_proto::keys::glob_match(p, vehicle))
    }

    fn check(&self) -> Result<(), ConfigError> {
        if self.enabled() && !fleetdiag_proto::keys::valid_id(&self.group) {
            return Err(ConfigError::Value(format!(
                "cluster.group {:?} must be 1–64 of [A-Za-z0-9_.-]",
                self.group
            )));
        }
        if let Some(bad) = self
            .vehicles
            .iter()
            .find(|p| fleetdiag_proto::keys::vehicle_subscriptions(p).is_err())
        {
            return Err(ConfigError::Value(format!(
                "cluster.vehicles entry {bad:?} must be an id or a glob of [A-Za-z0-9_.-] and *"
            )));
        }
        let positive = |v: f64| v > 0.0 && v.is_finite();
        if !(positive(self.lease_s) && positive(self.handover_timeout_s)) {
            return Err(ConfigError::Value(
                "cluster.lease_s and cluster.handover_timeout_s must be > 0".into(),
            ));
        }
        Ok(())
    }
}

/// A model for the thrusters matching a pattern (`*` matches any run of characters).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterPattern {
    /// Vehicle id pattern, e.g. `auv-*`.
    pub vehicle: String,
    /// Thruster id pattern, e.g. `*`.
    pub thruster: String,
    /// Model file, relative to the config file's directory.
    pub model: PathBuf,
}

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// Zenoh connection.
    pub zenoh: ZenohSettings,
    /// Service behaviour.
    pub service: ServiceSettings,
    /// Event store.
    pub store: StoreSettings,
    /// Several instances sharing a fleet.
    pub cluster: ClusterSettings,
    /// Per-pattern models, first match wins; then the default model.
    pub thrusters: Vec<ThrusterPattern>,
    /// Model file for thrusters no pattern matches; absent: the paper's thruster.
    pub default_model: Option<PathBuf>,
    /// Commissioning of every model file without a `[commissioning]` of its own.
    pub commissioning: fleetdiag_fdi::Commissioning,
}

/// The documented default configuration.
pub const DOCUMENTED_DEFAULT: &str = r#"# fleetdiag service configuration. Every key is optional; shown are the defaults.

[zenoh]
mode = "peer"                 # peer | client | router
connect = []                  # e.g. ["tcp/10.0.0.1:7447"] for a client of a shore router
listen = []                   # e.g. ["tcp/0.0.0.0:7447"]
multicast_scouting = false    # fleets configure their routers explicitly
rx_buffer_bytes = 4194304     # per link: 64 receive buffers of 64 KiB (zenoh's default is one)
declared_streams = 2048       # up to this many streams, their keys are declared so zenoh caches their routes (~2.6 KB each)
# config_file = "zenoh.json5" # a full zenoh config; the keys above override it

[service]
instance_id = ""              # "" = fleetdiag-<pid>; names events and the liveliness token
workers = 0                   # 0 = one per core; each owns the banks hashed to it
queue_capacity = 1024         # batches per worker queue; overflow drops the newest batch, counted
idle_timeout_s = 60.0         # a silent bank is retired and a final stale status published
estimate_rate_hz = 10.0       # EstimateUpdate rate per thruster while a fault is active
metrics_addr = ""             # e.g. "127.0.0.1:9464" for Prometheus; "" = off
shutdown_timeout_s = 5.0      # bound on draining at SIGINT/SIGTERM
realtime_priority = 0         # 1–99: SCHED_FIFO for every thread (event latency on a busy box); needs CAP_SYS_NICE or LimitRTPRIO
max_thrusters_per_vehicle = 32 # banks per vehicle; a further thruster id is counted (thruster_quota) and creates nothing
max_banks = 100000            # banks of the whole service, likewise

[store]
path = ""                     # redb file of the event log and active faults, e.g. "/var/lib/fleetdiag/events.redb";
                              # "" = in memory: history queries for this run only, nothing survives a restart
retain_events_per_thruster = 10000
restore_confirm_s = 1.0       # a restored fault is cleared after this much healthy sample time of the new bank, after its noise warm-up

# Several instances sharing a fleet (docs/cluster.md). Gateways declare the
# liveliness token fleet/{vehicle}/online while connected.
[cluster]
group = ""                    # "" = off: this instance owns every vehicle; a name: members share the vehicles
vehicles = []                 # only these vehicle ids or globs, e.g. ["auv-1*"]; [] = all
lease_s = 3.0                 # in a group: this instance's link lease; silent for this long, it is taken as gone
handover_timeout_s = 2.0      # a new owner waits this long for the old one's handover, then uses its replica

# Each bank first learns its thruster's own baseline (Rm, kw, J, two load scales)
# from its data, then diagnoses against it. A model file's own
# [commissioning] section wins over this one.
[commissioning]
commission = "auto"           # auto | off (diagnose against the datasheet from the first sample)
min_window_s = 10.0           # least data to learn from, s of sample time
max_window_s = 60.0           # after this, parameters the data do not determine keep their datasheet values
resolution = 0.2              # each learned parameter's standard error, in smallest faults it could hide
precision = 0.005             # relative standard error for a parameter to count as determined
datasheet_tolerance = 0.1     # a learned value further off its datasheet is not learned: reported as a fault
drift_memory_s = 3600.0       # memory of the drift tracking after commissioning, s

# Thruster models: an announcement on fleet/{v}/thruster/{t}/model wins, then
# the first matching pattern, then default_model, then the paper's thruster.
# default_model = "models/default.toml"
# [[thrusters]]
# vehicle = "auv-*"
# thruster = "*"
# model = "models/auv.toml"   # `fleetdiag print-model` writes one
"#;

/// Why the configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// Path.
        path: String,
        /// I/O error.
        source: std::io::Error,
    },
    /// The file is not valid.
    #[error("invalid config {path}: {message}")]
    Parse {
        /// Path.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// A referenced model file is bad.
    #[error(transparent)]
    Model(#[from] crate::model_file::ModelFileError),
    /// A value is out of range.
    #[error("invalid config: {0}")]
    Value(String),
    /// The `[zenoh]` section does not make a zenoh config.
    #[error("invalid config: [zenoh]")]
    Zenoh(#[from] crate::link::LinkError),
}

/// The configuration with its model files loaded.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// The file's contents.
    pub config: ServiceConfig,
    /// Patterns with their models.
    pub patterns: Vec<(String, String, ModelFile)>,
    /// The default model.
    pub default_model: ModelFile,
    /// The bank design of each pattern's model (same order), synthesised
    /// once and shared by every bank of that model.
    pub pattern_designs: Vec<Arc<BankDesign>>,
    /// The bank design of the default model.
    pub default_design: Arc<BankDesign>,
    /// The event store's file, resolved; `None`: in memory.
    pub store_path: Option<PathBuf>,
}

impl ServiceConfig {
    /// Parses TOML text.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })
    }

    /// Reads a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Checks values and loads the model files, relative to `base_dir`.
    pub fn resolve(self, base_dir: &Path) -> Result<LoadedConfig, ConfigError> {
        let s = &self.service;
        if !(s.idle_timeout_s > 0.0 && s.estimate_rate_hz > 0.0 && s.shutdown_timeout_s > 0.0) {
            return Err(ConfigError::Value(
                "idle_timeout_s, estimate_rate_hz and shutdown_timeout_s must be > 0".into(),
            ));
        }
        let st = &self.store;
        if !(st.restore_confirm_s >= 0.0 && st.restore_confirm_s.is_finite())
            || st.retain_events_per_thruster == 0
        {
            return Err(ConfigError::Value(
                "store.restore_confirm_s must be ≥ 0 and store.retain_events_per_thruster > 0"
                    .into(),
            ));
        }
        if s.realtime_priority > crate::scheduling::MAX_PRIORITY {
            return Err(ConfigError::Value(
                crate::scheduling::SchedulingError::OutOfRange(s.realtime_priority).to_string(),
            ));
        }
        if s.queue_capacity == 0 {
            return Err(ConfigError::Value("queue_capacity must be > 0".into()));
        }
        if s.max_thrusters_per_vehicle == 0 || s.max_banks == 0 {
            return Err(ConfigError::Value(
                "max_thrusters_per_vehicle and max_banks must be > 0".into(),
            ));
        }
        if !s.instance_id.is_empty() && !fleetdiag_proto::keys::valid_id(&s.instance_id) {
            return Err(ConfigError::Value(format!(
                "instance_id {:?} must be 1–64 of [A-Za-z0-9_.-]",
                s.instance_id
            )));
        }
        self.cluster.check()?;
        let commissioning = self.commissioning;
        let load = |p: &Path| {
            ModelFile::load(&base_dir.join(p)).map(|m| m.with_default_commissioning(commissioning))
        };
        let default_model = match &self.default_model {
            Some(p) => load(p)?,
            None => ModelFile::default().with_default_commissioning(commissioning),
        };
        let patterns: Vec<(String, String, ModelFile)> = self
            .thrusters
            .iter()
            .map(|t| Ok((t.vehicle.clone(), t.thruster.clone(), load(&t.model)?)))
            .collect::<Result<_, ConfigError>>()?;
        let store_path = (!self.store.path.is_empty()).then(|| base_dir.join(&self.store.path));
        let design = |m: &ModelFile, which: &str| {
            BankDesign::new(m.thruster, m.bank_config())
                .map_err(|e| ConfigError::Value(format!("model of {which}: {e}")))
        };
        let default_design = design(&default_model, "default_model")?;
        let pattern_designs = patterns
            .iter()
            .map(|(v, t, m)| design(m, &format!("{v}/{t}")))
            .collect::<Result<_, _>>()?;
        Ok(LoadedConfig {
            config: self,
            patterns,
            default_model,
            pattern_designs,
            default_design,
            store_path,
        })
    }
}

impl LoadedConfig {
    /// The first `[[thrusters]]` pattern matching a thruster, if any.
    fn pattern_for(&self, vehicle: &str, thruster: &str) -> Option<usize> {
        self.patterns.iter().position(|(v, t, _)| {
            fleetdiag_proto::keys::glob_match(v, vehicle)
                && fleetdiag_proto::keys::glob_match(t, thruster)
        })
    }

    /// Whether a `[[thrusters]]` pattern gives the thruster its model
    /// (else the default model).
    pub fn has_pattern_for(&self, vehicle: &str, thruster: &str) -> bool {
        self.pattern_for(vehicle, thruster).is_some()
    }

    /// The model configured for a thruster (announcements aside).
    pub fn model_for(&self, vehicle: &str, thruster: &str) -> &ModelFile {
        self.pattern_for(vehicle, thruster)
            .map_or(&self.default_model, |i| &self.patterns[i].2)
    }

    /// The shared bank design of [`LoadedConfig::model_for`]'s model.
    pub fn design_for(&self, vehicle: &str, thruster: &str) -> &Arc<BankDesign> {
        self.pattern_for(vehicle, thruster)
            .map_or(&self.default_design, |i| &self.pattern_designs[i])
    }

    /// The instance id in force.
    pub fn instance_id(&self) -> String {
        if self.config.service.instance_id.is_empty() {
            format!("fleetdiag-{}", std::process::id())
        } else {
            self.config.service.instance_id.clone()
        }
    }

    /// Number of workers in force.
    pub fn workers(&self) -> usize {
        match self.config.service.workers {
            0 => std::thread::available_parallelism().map_or(2, |n| n.get()),
            n => n,
        }
    }

    /// The zenoh configuration: [`crate::link::Link`] of the `[zenoh]`
    /// section, and its receive buffer.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, ConfigError> {
        let z = &self.config.zenoh;
        let link = crate::link::Link {
            mode: z.mode.clone(),
            connect: z.connect.clone(),
            listen: z.listen.clone(),
            config_file: z.config_file.clone(),
            multicast_scouting: z.multicast_scouting,
        };
        let mut c = link.zenoh_config()?;
        crate::link::set(
            &mut c,
            "transport/link/rx/buffer_size",
            &z.rx_buffer_bytes.max(1).to_string(),
        )?;
        let cluster = &self.config.cluster;
        if cluster.enabled() {
            let lease_ms = (cluster.lease_s * 1000.0).round().max(1.0) as u64;
            crate::link::set(&mut c, "transport/link/tx/lease", &lease_ms.to_string())?;
        }
        refuse_tls_endpoints(&c)?;
        Ok(c)
    }
}

/// zenoh 1.10's `tls/` link loses data under load (deploy/README.md, "Why
/// QUIC, on one stream"), and fleetdiag is built without it. Rather than
/// zenoh's "Unicast not supported for tls protocol", say what to use instead.
fn refuse_tls_endpoints(c: &zenoh::Config) -> Result<(), ConfigError> {
    fn tls_endpoints(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) if s.starts_with("tls/") => out.push(s.clone()),
            serde_json::Value::Array(items) => items.iter().for_each(|i| tls_endpoints(i, out)),
            serde_json::Value::Object(map) => map.values().for_each(|i| tls_endpoints(i, out)),
            _ => {}
        }
    }
    let mut found = Vec::new();
    for key in ["connect/endpoints", "listen/endpoints"] {
        if let Some(v) = c
            .get_json(key)
            .ok()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
        {
            tls_endpoints(&v, &mut found);
        }
    }
    if found.is_empty() {
        return Ok(());
    }
    Err(ConfigError::Value(format!(
        "zenoh: {} uses zenoh's TLS link, which fleetdiag is built without: in zenoh 1.10 \
         it closes links under load and loses what is in flight (eclipse-zenoh/zenoh#2557). \
         Use quic/…?multistream=0 with the same certificates (deploy/README.md, \
         \"Why QUIC, on one stream\")",
        found.join(", ")
    )))
}

#[cfg(test)]
mod tests;
