//! Zenoh on loopback, as the demo, the tests and the benchmarks use it:
//! `tcp/127.0.0.1:<free port>`, multicast scouting off.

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
pub fn endpoint() -> std::io::Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", free_port()?))
}

/// A session config in `mode` (`peer`, `client`, `router`) listening on
/// and/or connecting to the given endpoints, multicast scouting off.
pub fn config(
    mode: &str,
    listen: Option<&str>,
    connect: Option<&str>,
) -> zenoh::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", &format!("{mode:?}"))?;
    if let Some(l) = listen {
        c.insert_json5("listen/endpoints", &format!("[{l:?}]"))?;
    }
    if let Some(e) = connect {
        c.insert_json5("connect/endpoints", &format!("[{e:?}]"))?;
    }
    c.insert_json5("scouting/multicast/enabled", "false")?;
    Ok(c)
}
