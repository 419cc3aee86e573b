//! A throwaway mission kit for tests, the load generator and `examples/devcert.rs`, laid out
//! as `xface-core init --out DIR --agents N` lays out a real one (DESIGN.md, "Command-line
//! contracts"): `ca.pem`, `ca.key`, `core/core.pem`, `core/core.key`, `core/tokens`,
//! `agent-N/token`, `agent-N/ca.pem`. The token file here is the plain `AGENT_ID TOKEN` form.
//!
//! Not for missions: the tokens come from the standard library's per-process random hasher
//! keys, not a cryptographic generator. Included by `#[path]` where needed (one copy of the
//! certificate code), so it uses only `rcgen` and std.

#![allow(dead_code)]

use std::hash::{BuildHasher, Hasher};
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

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

/// A random-enough token for tests (see the module doc).
fn token() -> String {
    let half = || {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u64(0x0058_4641_4345);
        h.finish()
    };
    format!("{:016x}{:016x}", half(), half())
}

impl Kit {
    /// Writes a kit for agents `1..=agents` into `dir`; the core certificate is for
    /// localhost, 127.0.0.1 and `sans`.
    pub fn generate(dir: &Path, agents: u32, sans: &[&str]) -> Result<Self, KitError> {
        let ca = Ca::new(&dir.display().to_string())?;
        let mut names = vec!["localhost", "127.0.0.1"];
        names.extend(sans.iter().copied().filter(|s| !s.is_empty()));
        let (cert, key) = ca.issue(&names)?;
        std::fs::create_dir_all(dir.join("core"))?;
        std::fs::write(dir.join("ca.pem"), &ca.pem)?;
        std::fs::write(dir.join("ca.key"), &ca.key_pem)?;
        std::fs::write(dir.join("core/core.pem"), cert)?;
        std::fs::write(dir.join("core/core.key"), key)?;
        let mut tokens = String::new();
        for id in 1..=agents {
            let t = token();
            tokens.push_str(&format!("{id} {t}\n"));
            let agent = dir.join(format!("agent-{id}"));
            std::fs::create_dir_all(&agent)?;
            std::fs::write(agent.join("token"), format!("{t}\n"))?;
            std::fs::write(agent.join("ca.pem"), &ca.pem)?;
        }
        std::fs::write(dir.join("core/tokens"), tokens)?;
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
