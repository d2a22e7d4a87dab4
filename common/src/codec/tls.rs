//! Certificates for mutual TLS between the swarm's machines (zenoh's `tls/` transport): a
//! CA of the swarm, the broker's server certificate for the names and addresses agents
//! connect to, and one client certificate per agent, all ECDSA P-256 (rcgen). An agent
//! whose certificate the swarm's CA did not sign is refused at the handshake, before any of
//! its bytes reach the broker. The HMAC envelope of [`super::seal`] stays on every message.
//!
//! Files (PEM) in one folder: `ca.pem`, `ca-key.pem` (kept to add agents later),
//! `broker.pem`, `broker-key.pem`, `agent-<N>.pem`, `agent-<N>-key.pem`; private keys are
//! written with mode 0600.

use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};

/// Why certificates could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// Generating or signing a certificate.
    #[error("certificate: {0}")]
    Certificate(#[from] rcgen::Error),
    /// Reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A file exists that would be overwritten.
    #[error("{0} exists (an existing CA is only added to, with --add)")]
    Exists(String),
}

const CA_NAME: &str = "findernet swarm CA";

fn ca_params() -> Result<CertificateParams, TlsError> {
    let mut p = CertificateParams::new(Vec::<String>::new())?;
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, CA_NAME);
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    Ok(p)
}

/// The swarm's certificate authority.
pub struct SwarmCa {
    issuer: Issuer<'static, KeyPair>,
    pem: String,
    key_pem: String,
}

impl SwarmCa {
    /// A new CA.
    pub fn generate() -> Result<Self, TlsError> {
        let key = KeyPair::generate()?;
        let cert = ca_params()?.self_signed(&key)?;
        let key_pem = key.serialize_pem();
        Ok(Self { issuer: Issuer::new(ca_params()?, key), pem: cert.pem(), key_pem })
    }

    /// The CA whose `ca.pem` and `ca-key.pem` are in `dir`.
    pub fn load(dir: &Path) -> Result<Self, TlsError> {
        let read = |name: &str| {
            let p = dir.join(name);
            std::fs::read_to_string(&p).map_err(|source| TlsError::Io { path: p.display().to_string(), source })
        };
        let (pem, key_pem) = (read("ca.pem")?, read("ca-key.pem")?);
        let key = KeyPair::from_pem(&key_pem)?;
        Ok(Self { issuer: Issuer::new(ca_params()?, key), pem, key_pem })
    }

    /// A certificate and its key (PEM) for `names` (DNS names or IP addresses), for a
    /// server or a client.
    fn issue(&self, common_name: &str, names: &[String], server: bool) -> Result<(String, String), TlsError> {
        let mut p = CertificateParams::new(names.to_vec())?;
        p.distinguished_name.push(DnType::CommonName, common_name);
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages =
            vec![if server { ExtendedKeyUsagePurpose::ServerAuth } else { ExtendedKeyUsagePurpose::ClientAuth }];
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &self.issuer)?;
        Ok((cert.pem(), key.serialize_pem()))
    }

    /// Write the CA into `dir` (refusing to overwrite one).
    pub fn save(&self, dir: &Path) -> Result<(), TlsError> {
        write_new(&dir.join("ca.pem"), &self.pem, false)?;
        write_new(&dir.join("ca-key.pem"), &self.key_pem, true)
    }

    /// Write the broker's certificate for `names` (what agents connect to: host names and
    /// IP addresses) into `dir`, replacing an earlier one.
    pub fn issue_broker(&self, dir: &Path, names: &[String]) -> Result<(), TlsError> {
        let (cert, key) = self.issue("findernet-broker", names, true)?;
        write(&dir.join("broker.pem"), &cert, false)?;
        write(&dir.join("broker-key.pem"), &key, true)
    }

    /// Write agent `agent`'s client certificate into `dir` (refusing to overwrite one).
    pub fn issue_agent(&self, dir: &Path, agent: u32) -> Result<(), TlsError> {
        let name = format!("agent-{agent}");
        let (cert, key) = self.issue(&name, std::slice::from_ref(&name), false)?;
        write_new(&dir.join(format!("{name}.pem")), &cert, false)?;
        write_new(&dir.join(format!("{name}-key.pem")), &key, true)
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> TlsError + '_ {
    move |source| TlsError::Io { path: path.display().to_string(), source }
}

fn write_new(path: &Path, text: &str, private: bool) -> Result<(), TlsError> {
    if path.exists() {
        return Err(TlsError::Exists(path.display().to_string()));
    }
    write(path, text, private)
}

fn write(path: &Path, text: &str, private: bool) -> Result<(), TlsError> {
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(if private { 0o600 } else { 0o644 })
        .open(path)
        .map_err(io(path))?;
    f.write_all(text.as_bytes()).map_err(io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CA written and loaded again signs certificates; agents and the broker get their
    /// files, keys private; an agent's files are never overwritten.
    #[test]
    fn ca_issues_and_survives_a_reload() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let ca = SwarmCa::generate().unwrap();
        ca.save(d).unwrap();
        ca.issue_broker(d, &["localhost".into(), "127.0.0.1".into()]).unwrap();
        ca.issue_agent(d, 3).unwrap();
        let again = SwarmCa::load(d).unwrap();
        again.issue_agent(d, 4).unwrap();
        assert!(matches!(again.issue_agent(d, 3), Err(TlsError::Exists(_))));
        assert!(matches!(ca.save(d), Err(TlsError::Exists(_))));
        use std::os::unix::fs::PermissionsExt;
        for f in ["ca-key.pem", "broker-key.pem", "agent-3-key.pem", "agent-4-key.pem"] {
            assert_eq!(std::fs::metadata(d.join(f)).unwrap().permissions().mode() & 0o777, 0o600, "{f}");
        }
        for f in ["ca.pem", "broker.pem", "agent-3.pem", "agent-4.pem"] {
            assert!(std::fs::read_to_string(d.join(f)).unwrap().starts_with("-----BEGIN CERTIFICATE-----"), "{f}");
        }
    }
}
