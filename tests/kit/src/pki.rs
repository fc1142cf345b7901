//! A test PKI made in-process (rcgen), in the layout of
//! `deploy/pki/gen-test-pki.sh`: `ca.pem`, `ca-key.pem`, `router.pem`,
//! `router-key.pem` and `<name>.pem`, `<name>-key.pem` per client, so that
//! the tests need no system openssl. The shipped script stays for operators.

use std::path::Path;

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};

/// The clients the shipped configs name.
pub const CLIENTS: [&str; 6] = [
    "fleetdiag",
    "consumer",
    "scorer",
    "operator",
    "auv-1",
    "auv-2",
];

fn named(cn: &str, sans: Vec<String>) -> CertificateParams {
    let mut params = CertificateParams::new(sans).expect("subject alt names");
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, cn);
    params.distinguished_name = dn;
    params
}

/// Writes a CA, a router certificate (for `localhost`, `router.example` and
/// 127.0.0.1) and a client certificate with CN = name for each
/// of [`CLIENTS`] into `dir`.
pub fn write(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let ca_key = KeyPair::generate().expect("CA key");
    let mut ca = named("fleetdiag test CA", Vec::new());
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_cert = ca.self_signed(&ca_key).expect("CA certificate");
    std::fs::write(dir.join("ca.pem"), ca_cert.pem())?;
    std::fs::write(dir.join("ca-key.pem"), ca_key.serialize_pem())?;
    let issuer = Issuer::new(ca, ca_key);
    let issue = |name: &str, sans: Vec<String>, usage: ExtendedKeyUsagePurpose| {
        let key = KeyPair::generate().expect("key");
        let mut params = named(name, sans);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![usage];
        let cert = params.signed_by(&key, &issuer).expect("certificate");
        std::fs::write(dir.join(format!("{name}.pem")), cert.pem())?;
        std::fs::write(dir.join(format!("{name}-key.pem")), key.serialize_pem())
    };
    let router_sans = ["localhost", "router.example", "127.0.0.1"]
        .map(String::from)
        .to_vec();
    issue("router", router_sans, ExtendedKeyUsagePurpose::ServerAuth)?;
    for client in CLIENTS {
        issue(
            client,
            vec![client.to_string()],
            ExtendedKeyUsagePurpose::ClientAuth,
        )?;
    }
    Ok(())
}
