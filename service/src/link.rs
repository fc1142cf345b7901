//! How a session reaches Zenoh: the one place a `zenoh::Config` is built
//! from a mode, endpoints and an optional full config file (the service, the
//! consumer, the simulator, the demo and the tests all go through it).

use std::path::PathBuf;

/// A Zenoh link: mode, endpoints, and the JSON5 file they apply on top of.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Link {
    /// `peer`, `client` or `router`.
    pub mode: String,
    /// Endpoints to connect to (none: keep the file's).
    pub connect: Vec<String>,
    /// Endpoints to listen on (none: keep the file's).
    pub listen: Vec<String>,
    /// A full zenoh JSON5 config (credentials, certificates); `None`: zenoh's defaults.
    pub config_file: Option<PathBuf>,
    /// Multicast scouting (off unless asked for: endpoints are explicit).
    pub multicast_scouting: bool,
}

/// A Zenoh config that could not be built or opened.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The JSON5 file is unreadable or invalid.
    #[error("zenoh config {path}")]
    File {
        /// The file.
        path: PathBuf,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// A key was refused.
    #[error("zenoh config key {key}")]
    Key {
        /// The key.
        key: &'static str,
        /// Zenoh's reason.
        #[source]
        source: zenoh::Error,
    },
    /// The session did not open.
    #[error("opening a zenoh session")]
    Open(#[source] zenoh::Error),
    /// A free loopback port could not be found.
    #[error("finding a free loopback port")]
    Port(#[from] std::io::Error),
    /// The session did not close cleanly.
    #[error("closing the zenoh session")]
    Close(#[source] zenoh::Error),
}

impl Link {
    /// A link in `mode` with zenoh's defaults and no endpoints.
    pub fn new(mode: &str) -> Self {
        Self {
            mode: mode.to_string(),
            connect: Vec::new(),
            listen: Vec::new(),
            config_file: None,
            multicast_scouting: false,
        }
    }

    /// A client or peer of the given endpoints.
    pub fn connecting(mode: &str, connect: &[String]) -> Self {
        Self {
            connect: connect.to_vec(),
            ..Self::new(mode)
        }
    }

    /// Loopback as the demo, tests and benchmarks use it: optionally
    /// listening on and/or connecting to one endpoint.
    pub fn loopback(mode: &str, listen: Option<&str>, connect: Option<&str>) -> Self {
        Self {
            listen: listen.map(str::to_string).into_iter().collect(),
            connect: connect.map(str::to_string).into_iter().collect(),
            ..Self::new(mode)
        }
    }

    /// The zenoh config: the file (or defaults), then mode, endpoints and scouting.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, LinkError> {
        let mut c = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|source| LinkError::File {
                path: path.clone(),
                source,
            })?,
            None => zenoh::Config::default(),
        };
        set(&mut c, "mode", &format!("{:?}", self.mode))?;
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", &json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", &json_list(&self.listen))?;
        }
        let scouting = if self.multicast_scouting {
            "true"
        } else {
            "false"
        };
        set(&mut c, "scouting/multicast/enabled", scouting)?;
        Ok(c)
    }

    /// Opens a session on this link.
    pub async fn open(&self) -> Result<zenoh::Session, LinkError> {
        zenoh::open(self.zenoh_config()?)
            .await
            .map_err(LinkError::Open)
    }
}

/// Closes a session opened on a link (its declarations undeclared, its
/// puts flushed).
pub async fn close(session: &zenoh::Session) -> Result<(), LinkError> {
    session.close().await.map_err(LinkError::Close)
}

/// Inserts one JSON5 value into a zenoh config.
pub fn set(c: &mut zenoh::Config, key: &'static str, json5: &str) -> Result<(), LinkError> {
    c.insert_json5(key, json5)
        .map_err(|source| LinkError::Key { key, source })
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

/// A free TCP port on 127.0.0.1 (bound, read, released).
pub fn free_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// A free UDP port on 127.0.0.1 (bound, read, released), for QUIC.
pub fn free_udp_port() -> std::io::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// `tcp/127.0.0.1:<free port>`.
pub fn loopback_endpoint() -> std::io::Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", free_port()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_mode_and_scouting_reach_the_config() {
        let link = Link::loopback("client", None, Some("tcp/127.0.0.1:7447"));
        let c = link.zenoh_config().expect("config");
        assert_eq!(
            c.get_json("connect/endpoints").expect("key"),
            r#"["tcp/127.0.0.1:7447"]"#
        );
        assert_eq!(c.get_json("mode").expect("key"), r#""client""#);
        assert_eq!(
            c.get_json("scouting/multicast/enabled").expect("key"),
            "false"
        );
    }

    #[test]
    fn a_bad_mode_names_the_key() {
        let e = Link::new("nonsense").zenoh_config().expect_err("refused");
        assert!(matches!(e, LinkError::Key { key: "mode", .. }), "{e}");
    }
}
