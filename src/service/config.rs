//! `collabd.toml`: where the service keeps its data, its limits, and its tokens (hashed).

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// What a token may do. `admin` may do everything; `ingest` uploads; `read` reads.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum Scope {
    Read,
    Ingest,
    Admin,
}

impl Scope {
    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Ingest => "ingest",
            Scope::Admin => "admin",
        }
    }

    /// Whether a token of scope `self` may call a route that needs `need`.
    pub fn allows(self, need: Scope) -> bool {
        self == Scope::Admin || self == need
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TokenEntry {
    pub name: String,
    pub scope: Scope,
    /// sha256 (hex) of the token; the token itself is printed once by `collabd init`.
    pub sha256: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Address to listen on (loopback by default).
    #[serde(default = "default_listen")]
    pub listen: String,
    /// Folder holding `datasets/`, `registry/`, `uploads/` (relative to the config file).
    #[serde(default = "default_data_dir")]
    pub data_dir: PathBuf,
    /// Largest accepted upload, in bytes.
    #[serde(default = "default_max_upload")]
    pub max_upload_bytes: u64,
    #[serde(default)]
    pub tokens: Vec<TokenEntry>,
    /// Where the file was read from (not in the file).
    #[serde(skip)]
    pub path: PathBuf,
}

fn default_listen() -> String {
    "127.0.0.1:7878".into()
}
fn default_data_dir() -> PathBuf {
    ".".into()
}
fn default_max_upload() -> u64 {
    1 << 30
}

pub fn sha256_hex(s: &str) -> String {
    format!("{:x}", Sha256::digest(s.as_bytes()))
}

impl Config {
    pub fn load(path: &Path) -> anyhow::Result<Config> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let mut c: Config = toml::from_str(&text).map_err(|e| {
            let line = e.span().map_or(1, |s| {
                text[..s.start.min(text.len())].matches('\n').count() + 1
            });
            anyhow::anyhow!("{}:{line}: {}", path.display(), e.message().trim())
        })?;
        c.path = path.to_path_buf();
        if c.tokens.is_empty() {
            anyhow::bail!("{}: no [[tokens]]: every route but /healthz needs one (`collabd init` writes them)", path.display());
        }
        Ok(c)
    }

    /// `data_dir`, resolved against the config file's folder.
    pub fn data_dir(&self) -> PathBuf {
        if self.data_dir.is_absolute() {
            self.data_dir.clone()
        } else {
            self.path
                .parent()
                .unwrap_or(Path::new("."))
                .join(&self.data_dir)
        }
    }

    pub fn datasets_dir(&self) -> PathBuf {
        self.data_dir().join("datasets")
    }

    pub fn registry_dir(&self) -> PathBuf {
        self.data_dir().join("registry")
    }

    pub fn uploads_dir(&self) -> PathBuf {
        self.data_dir().join("uploads")
    }

    /// The entry of a presented token, if it is one of ours.
    pub fn token(&self, token: &str) -> Option<&TokenEntry> {
        let h = sha256_hex(token);
        self.tokens
            .iter()
            .find(|t| constant_time_eq(t.sha256.as_bytes(), h.as_bytes()))
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A fresh random token (32 bytes from the OS, hex).
pub fn new_token() -> anyhow::Result<String> {
    use std::io::Read;
    let mut b = [0u8; 32];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// The commented config `collabd init` writes.
pub fn render(listen: &str, tokens: &[TokenEntry]) -> String {
    let mut s = format!(
        "# collabd configuration (written by `collabd init`).\n\
         # Address to listen on. Keep it on loopback unless a proxy terminates TLS in front.\n\
         listen = \"{listen}\"\n\
         # Folder for datasets/, registry/ and uploads/, relative to this file.\n\
         data_dir = \".\"\n\
         # Largest accepted recording upload, in bytes (1 GiB).\n\
         max_upload_bytes = {}\n\n\
         # Bearer tokens, stored as sha256; scopes: read, ingest, admin (admin may do everything).\n",
        default_max_upload()
    );
    for t in tokens {
        s.push_str(&format!(
            "[[tokens]]\nname = \"{}\"\nscope = \"{}\"\nsha256 = \"{}\"\n\n",
            t.name,
            t.scope.as_str(),
            t.sha256
        ));
    }
    s
}
