//! A mission kit for tests and the load generator, made by the same code as
//! `xface-core init --out DIR --agents N` ([`xface_core::security::provision::init`]): `ca.pem`,
//! `ca.key`, `core/core.pem`, `core/core.key`, `core/tokens` (hashes only), `agent-N/token`,
//! `agent-N/ca.pem`. `Ca` makes a foreign CA, for tests of a certificate the agent must
//! refuse. Included by `#[path]` where needed (one copy).

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use xface_core::security::provision::{self, NewMission};
/// A mission kit on disk.
#[derive(Clone, Debug)]
pub struct Kit {
    pub dir: PathBuf,
    pub agents: u32,
}

/// Why a kit could not be made.
pub type KitError = Box<dyn std::error::Error + Send + Sync>;

/// A CA: its certificate (PEM) and what signs with it.
pub struct Ca {
    pub pem: String,
    pub key_pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl Ca {
    /// A new self-signed mission CA named `name`.
    pub fn new(name: &str) -> Result<Self, KitError> {
        let mut params = CertificateParams::new(Vec::<String>::new())?;
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params
            .distinguished_name
            .push(DnType::CommonName, format!("X-FACE mission CA {name}"));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate()?;
        let cert = params.self_signed(&key)?;
        Ok(Self {
            pem: cert.pem(),
            key_pem: key.serialize_pem(),
            issuer: Issuer::new(params, key),
        })
    }

    /// A server certificate for `sans` (DNS names or IP addresses), and its key, in PEM.
    pub fn issue(&self, sans: &[&str]) -> Result<(String, String), KitError> {
        let names: Vec<String> = sans.iter().map(|s| s.to_string()).collect();
        let mut params = CertificateParams::new(names)?;
        params
            .distinguished_name
            .push(DnType::CommonName, "xface-core");
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
        let key = KeyPair::generate()?;
        let cert = params.signed_by(&key, &self.issuer)?;
        Ok((cert.pem(), key.serialize_pem()))
    }
}

impl Kit {
    /// Provisions agents `1..=agents` into `dir`; the core certificate is for localhost,
    /// 127.0.0.1 and `sans`.
    pub fn generate(dir: &Path, agents: u32, sans: &[&str]) -> Result<Self, KitError> {
        provision::init(&NewMission {
            out: dir.to_path_buf(),
            agents,
            sans: sans
                .iter()
                .filter(|s| !s.is_empty())
                .map(|s| s.to_string())
                .collect(),
            valid_days: 2,
            force: false,
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            agents,
        })
    }

    pub fn ca_pem(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    pub fn core_cert(&self) -> PathBuf {
        self.dir.join("core/core.pem")
    }

    pub fn core_key(&self) -> PathBuf {
        self.dir.join("core/core.key")
    }

    pub fn token_file(&self) -> PathBuf {
        self.dir.join("core/tokens")
    }

    /// Agent `id`'s token, as its kit holds it.
    pub fn token(&self, id: u32) -> Result<String, KitError> {
        let path = self.dir.join(format!("agent-{id}/token"));
        Ok(std::fs::read_to_string(path)?.trim().to_string())
    }

    pub fn agent_ca(&self, id: u32) -> PathBuf {
        self.dir.join(format!("agent-{id}/ca.pem"))
    }
}
