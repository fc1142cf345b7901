use super::*;

/// The zenoh config that `text` (a service config file) makes.
fn zenoh_config_of(text: &str) -> Result<zenoh::Config, ConfigError> {
    ServiceConfig::parse(text, "test")
        .expect("parses")
        .resolve(Path::new("."))
        .expect("resolves")
        .zenoh_config()
}

#[test]
fn tls_endpoints_are_refused_with_the_reason() {
    let err =
        zenoh_config_of("[zenoh]\nconnect = [\"tcp/10.0.0.1:7448\", \"tls/10.0.0.1:7447\"]\n")
            .expect_err("tls/ refused")
            .to_string();
    assert!(err.contains("tls/10.0.0.1:7447"), "{err}");
    assert!(err.contains("quic/"), "{err}");
    assert!(!err.contains("tcp/10.0.0.1"), "{err}");
    let err = zenoh_config_of("[zenoh]\nmode = \"peer\"\nlisten = [\"tls/0.0.0.0:7447\"]\n")
        .expect_err("tls/ listener refused")
        .to_string();
    assert!(err.contains("tls/0.0.0.0:7447"), "{err}");
    for ok in [
        "[zenoh]\nconnect = [\"quic/10.0.0.1:7447\", \"tcp/10.0.0.1:7448\"]\n",
        "",
    ] {
        zenoh_config_of(ok).expect("quic/ and tcp/ are accepted");
    }
}

#[test]
fn receive_buffer_reaches_the_zenoh_config() {
    let rx = |text: &str| {
        zenoh_config_of(text)
            .expect("zenoh config")
            .get_json("transport/link/rx/buffer_size")
            .expect("key")
    };
    assert_eq!(rx(""), "4194304");
    assert_eq!(rx("[zenoh]\nrx_buffer_bytes = 65535\n"), "65535");
}

#[test]
fn documented_default_is_the_default() {
    assert_eq!(
        ServiceConfig::parse(DOCUMENTED_DEFAULT, "default").expect("parses"),
        ServiceConfig::default()
    );
}

#[test]
fn globs() {
    assert!(fleetdiag_proto::keys::glob_match("auv-*", "auv-7"));
    assert!(fleetdiag_proto::keys::glob_match("*", "anything"));
    assert!(fleetdiag_proto::keys::glob_match("a*c*e", "abcde"));
    assert!(!fleetdiag_proto::keys::glob_match("auv-*", "rov-1"));
    assert!(!fleetdiag_proto::keys::glob_match("t1", "t10"));
}

#[test]
fn unknown_keys_and_bad_values_are_refused() {
    assert!(ServiceConfig::parse("[service]\nworkerz = 2\n", "x").is_err());
    let c = ServiceConfig::parse("[service]\nqueue_capacity = 0\n", "x").expect("parses");
    assert!(c.resolve(Path::new(".")).is_err());
    let rt = |p: u32| {
        ServiceConfig::parse(&format!("[service]\nrealtime_priority = {p}\n"), "x")
            .and_then(|c| c.resolve(Path::new(".")))
    };
    assert_eq!(
        rt(99)
            .expect("99 is the top")
            .config
            .service
            .realtime_priority,
        99
    );
    let err = rt(100).expect_err("100 is out of range").to_string();
    assert!(err.contains("0 (normal scheduling) or 1–99"), "{err}");
    assert!(rt(300).is_err(), "not a u8 at all");
}
