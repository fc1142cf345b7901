//! Issue 22, item 3: the shipped container files hold no secret. The image
//! copies no password, key, certificate or client identity; the build
//! context leaves them out; each compose container mounts only its own
//! credentials, file by file, and none mounts the CA's key.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace")
        .to_path_buf()
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(repo().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// What a file name says it holds, if it is a secret.
fn secret(name: &str) -> bool {
    name.ends_with(".pem")
        || name.ends_with(".key")
        || name.ends_with(".json5")
        || name.contains("credentials")
        || name.contains("secrets")
        || name.contains("pki")
}

#[test]
fn the_image_copies_no_secret() {
    let containerfile = read("deploy/container/Containerfile");
    let copies: Vec<&str> = containerfile
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("COPY") && !l.contains("--from="))
        .collect();
    assert!(!copies.is_empty());
    for line in &copies {
        // The build stage copies the context, which .containerignore trims.
        if *line == "COPY . ." {
            continue;
        }
        let sources = line.split_whitespace().skip(1).collect::<Vec<_>>();
        for src in &sources[..sources.len() - 1] {
            assert!(!secret(src), "the image copies {src}: {line}");
        }
    }
    for ignore in [".containerignore", ".dockerignore"] {
        let text = read(ignore);
        for must in [
            "deploy/container/pki/",
            "deploy/container/secrets/",
            "**/credentials.txt",
            "**/*-key.pem",
        ] {
            assert!(
                text.lines().any(|l| l.trim() == must),
                "{ignore} does not leave out {must}"
            );
        }
    }
}

/// The volume sources of every service of compose.yaml.
fn compose_volumes() -> BTreeMap<String, Vec<String>> {
    let text = read("deploy/container/compose.yaml");
    let mut out: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let (mut service, mut in_volumes) = (None::<String>, false);
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        if indent == 2 && t.ends_with(':') {
            service = Some(t.trim_end_matches(':').to_string());
            in_volumes = false;
        } else if indent == 4 {
            in_volumes = t == "volumes:";
        } else if in_volumes && t.starts_with("- ") {
            let mount = t.trim_start_matches("- ");
            let source = mount.split(':').next().unwrap_or_default().to_string();
            out.entry(service.clone().expect("a service"))
                .or_default()
                .push(source);
        }
    }
    out
}

#[test]
fn each_container_mounts_only_its_own_credentials() {
    let volumes = compose_volumes();
    // What each may hold besides the CA's certificate.
    let own: [(&str, &[&str]); 3] = [
        (
            "router",
            &[
                "../zenoh/router.json5",
                "./secrets/credentials.txt",
                "./pki/router.pem",
                "./pki/router-key.pem",
            ],
        ),
        (
            "service",
            &[
                "./secrets/service-client.json5",
                "./pki/fleetdiag.pem",
                "./pki/fleetdiag-key.pem",
            ],
        ),
        (
            "simulator",
            &[
                "./secrets/vehicle-auv-1-client.json5",
                "./pki/auv-1.pem",
                "./pki/auv-1-key.pem",
            ],
        ),
    ];
    assert_eq!(volumes.len(), own.len(), "{volumes:?}");
    for (service, allowed) in own {
        let mounted = &volumes[service];
        for source in mounted {
            assert!(
                source == "./pki/ca.pem" || allowed.contains(&source.as_str()),
                "{service} mounts {source}, not its own"
            );
            assert!(
                !source.ends_with("ca-key.pem"),
                "{service} mounts the CA key"
            );
            assert!(
                !source.trim_end_matches('/').ends_with("pki")
                    && !source.trim_end_matches('/').ends_with("secrets"),
                "{service} mounts a whole folder: {source}"
            );
        }
        assert!(
            mounted.iter().any(|s| s == "./pki/ca.pem"),
            "{service}: no CA"
        );
    }
}
