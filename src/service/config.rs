//! `collabd.toml`: where the service keeps its data, its limits, and its tokens (hashed).

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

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
    /// How the service runs the Python commands (`collab train`, `collab evaluate`): the
    /// program and its leading arguments, e.g. `[".venv/bin/python", "-m", "collab"]`.
    #[serde(default = "default_collab")]
    pub collab: Vec<String>,
    /// Seconds between scheduler and inbox passes (an upload also wakes the scheduler).
    #[serde(default = "default_poll_s")]
    pub poll_s: f64,
    /// Compaction and gc of the datasets the service writes.
    #[serde(default)]
    pub maintenance: MaintenanceConfig,
    /// Models the scheduler fine-tunes (none: the service only stores and serves).
    #[serde(default)]
    pub models: Vec<ModelConfig>,
    /// Where datasets live (default: `data_dir/datasets/` on the local file system).
    #[serde(default)]
    pub storage: StorageConfig,
    /// The registry's database (default: SQLite in `data_dir/registry/`).
    #[serde(default)]
    pub registry: RegistryConfig,
    /// How jobs run (default: local processes).
    #[serde(default)]
    pub runner: RunnerConfig,
    /// Mapping files for foreign MCAP uploads (docs/mapping.md), by the name
    /// `POST /v1/datasets/{name}/recordings?mapping=NAME` (or the inbox folder
    /// `inbox/<dataset>/NAME/`) gives: `[mappings] ur5 = "ur5.toml"`
    /// (paths relative to this file). Each is loaded and checked when the config is.
    #[serde(default)]
    pub mappings: BTreeMap<String, PathBuf>,
    /// The mappings, loaded (not in the file).
    #[serde(skip)]
    pub loaded_mappings: BTreeMap<String, Arc<collab_ingest::LoadedMapping>>,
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
fn default_collab() -> Vec<String> {
    vec!["collab".into()]
}
fn default_poll_s() -> f64 {
    2.0
}

/// Keeping a dataset the service appends to all day cheap to open: every `compact_every`
/// commits its small files are merged (`collab-data compact`), then gc removes what
/// compactions older than `gc_grace_s` replaced and packs the log (`collab-data gc
/// --pack-log`). gc waits while a job runs (a job may read a version a compaction replaced).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MaintenanceConfig {
    /// Commits since the last compaction that trigger the next (0: never compact or gc).
    pub compact_every: u64,
    /// Seconds a replaced file is kept for readers of the versions before a compaction.
    pub gc_grace_s: u64,
    /// Pack the commits up to the newest checkpoint into a log segment at each gc.
    pub pack_log: bool,
}

impl Default for MaintenanceConfig {
    fn default() -> Self {
        MaintenanceConfig {
            compact_every: 100,
            gc_grace_s: 3600,
            pack_log: true,
        }
    }
}

/// `[storage]`: where the service's datasets are.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct StorageConfig {
    /// `s3://bucket/prefix`: each dataset NAME is `s3://bucket/prefix/NAME` (settings from
    /// the usual AWS_* environment variables). None: `data_dir/datasets/NAME`.
    pub datasets: Option<String>,
}

/// `[registry]`: the registry's database, its folder (`dir`, default `data_dir/registry/`)
/// and, optionally, a copy of its artifacts on S3 (`artifacts`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RegistryConfig {
    /// `postgres://user[:password]@host[:port]/db`; None: SQLite in `data_dir/registry/`.
    pub database: Option<String>,
    /// The registry folder (`artifacts/`, `gate.toml`), relative to this file; default
    /// `data_dir/registry`. Services sharing one database share this folder too (a network
    /// file system), so each resolves the versions the others registered.
    pub dir: Option<PathBuf>,
    /// With a shared database: seconds a service's claim on a model's scheduler lasts without
    /// being renewed (it renews every quarter of this); another service takes the model over
    /// only after that. Unused with SQLite (one service per registry).
    pub lease_s: f64,
    /// `s3://bucket/prefix`: the registry's artifacts also live there (settings from the
    /// AWS_* environment): each registration uploads its artifact, and a service whose folder
    /// lacks one (registered by another service sharing the database) downloads and verifies
    /// it. None: the registry folder only.
    pub artifacts: Option<String>,
}

impl Default for RegistryConfig {
    fn default() -> Self {
        RegistryConfig {
            database: None,
            dir: None,
            lease_s: 30.0,
            artifacts: None,
        }
    }
}

/// `[runner]`: where training and evaluation jobs run.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RunnerConfig {
    pub kind: RunnerKind,
    /// The Ray cluster (`HOST:PORT` of its GCS, as `ray start --head` prints) for `kind = "ray"`.
    pub address: Option<String>,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum RunnerKind {
    /// Supervised local processes.
    #[default]
    Local,
    /// Each job a Ray task on the cluster at `address`.
    Ray,
}

/// One model the scheduler keeps fine-tuning: Algorithm 1 of the paper, run continuously.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The registry model (versions `NAME@1`, `NAME@2`, ...).
    pub name: String,
    /// The dataset (under `datasets/`) whose expert frames fill the buffer and train it.
    pub dataset: String,
    /// The alias deployments ask for and the gate guards.
    #[serde(default = "default_alias")]
    pub alias: String,
    /// A round starts when the buffer holds at least this many expert frames and episodes.
    pub buffer: BufferConfig,
    #[serde(default)]
    pub train: TrainConfig,
    #[serde(default)]
    pub evaluate: EvaluateConfig,
    /// Gate rules (TOML, relative to this file); default: the registry's gate.toml, else the
    /// built-in rules.
    pub rules: Option<PathBuf>,
}

fn default_alias() -> String {
    "production".into()
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct BufferConfig {
    pub expert_frames: u64,
    #[serde(default)]
    pub expert_episodes: u64,
}

/// `collab train` of a round: from scratch (`policy`, `steps`) while the alias has no holder,
/// else `--init` the holder's checkpoint for `finetune_steps` (S).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub policy: String,
    pub steps: u64,
    pub finetune_steps: u64,
    /// `--select` items: the training mix (default: every expert frame, i.e. the initial
    /// demonstrations and the collaboration experts' steps).
    pub select: Vec<String>,
    /// `--actor-weights` items (e.g. `expert=2`, `policy=1`).
    pub actor_weights: Vec<String>,
    /// More `collab train` arguments, every round (`--batch 32`, `--lr 1e-4`, ...).
    pub args: Vec<String>,
    /// Arguments of the from-scratch round only: the architecture (`--chunk 1`,
    /// `--model-arg d_model=64`, ...), which a fine-tune takes from its `--init` checkpoint.
    pub scratch_args: Vec<String>,
    /// One attempt's limit in seconds (0: none).
    pub timeout_s: u64,
    /// Attempts after the first failure.
    pub retries: u32,
    /// Seconds before the first retry (doubling).
    pub backoff_s: f64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            policy: "vla-discrete".into(),
            steps: 2000,
            finetune_steps: 500,
            select: vec!["actor=expert".into()],
            actor_weights: Vec::new(),
            args: Vec::new(),
            scratch_args: Vec::new(),
            timeout_s: 0,
            retries: 1,
            backoff_s: 5.0,
        }
    }
}

/// The evaluation plan of a round: candidate and incumbent on the same seeds (an incumbent
/// evaluation already on this plan is reused).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EvaluateConfig {
    pub suite: String,
    /// Empty: every task of the suite.
    pub tasks: Vec<String>,
    pub seed_set: String,
    pub episodes_per_task: u64,
    /// `policy` or `collab:N`.
    pub mode: String,
    pub workers: u32,
    /// More `collab evaluate` arguments (`--max-steps 150`, ...).
    pub args: Vec<String>,
    /// One attempt's limit in seconds (0: none).
    pub timeout_s: u64,
    /// Attempts after the first failure.
    pub retries: u32,
    /// Seconds before the first retry (doubling).
    pub backoff_s: f64,
}

impl Default for EvaluateConfig {
    fn default() -> Self {
        EvaluateConfig {
            suite: "MT10".into(),
            tasks: Vec::new(),
            seed_set: "eval-v1".into(),
            episodes_per_task: 10,
            mode: "policy".into(),
            workers: 1,
            args: Vec::new(),
            timeout_s: 0,
            retries: 1,
            backoff_s: 5.0,
        }
    }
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
        // Absolute, so job command lines and replies name the same files from any folder.
        c.path = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
        for m in &c.models {
            let name_ok = !m.name.is_empty()
                && m.name.len() <= 128
                && m.name
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
            if !name_ok {
                anyhow::bail!(
                    "{}: [[models]] name {:?}: expected 1-128 characters of A-Z a-z 0-9 _ - .",
                    path.display(),
                    m.name
                );
            }
            if c.models.iter().filter(|o| o.name == m.name).count() > 1 {
                anyhow::bail!(
                    "{}: [[models]] name {:?} is given twice",
                    path.display(),
                    m.name
                );
            }
        }
        for (key, url) in [
            ("[storage] datasets", &c.storage.datasets),
            ("[registry] artifacts", &c.registry.artifacts),
        ] {
            if let Some(u) = url {
                u.parse::<collab_curate::remote::RemoteUrl>()
                    .map_err(|e| anyhow::anyhow!("{}: {key}: {e}", path.display()))?;
            }
        }
        for (name, file) in &c.mappings {
            if name.is_empty()
                || !name
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-'))
            {
                anyhow::bail!(
                    "{}: [mappings] {name:?}: expected a name of A-Z a-z 0-9 _ -",
                    path.display()
                );
            }
            if name == "processed" {
                // inbox/<dataset>/<mapping>/ would be the collab.v1 inbox's done folder
                anyhow::bail!(
                    "{}: [mappings] \"processed\": the name is taken (inbox/<dataset>/processed/ holds ingested files); choose another",
                    path.display()
                );
            }
            let loaded = collab_ingest::LoadedMapping::load(&c.resolve(file))
                .map_err(|e| anyhow::anyhow!("{}: [mappings] {name}: {e}", path.display()))?;
            c.loaded_mappings.insert(name.clone(), Arc::new(loaded));
        }
        if c.collab.is_empty() {
            anyhow::bail!(
                "{}: collab = []: name the program that runs `collab` (e.g. [\"collab\"])",
                path.display()
            );
        }
        if c.tokens.is_empty() {
            anyhow::bail!("{}: no [[tokens]]: every route but /healthz needs one (`collabd init` writes them)", path.display());
        }
        Ok(c)
    }

    /// `data_dir`, resolved against the config file's folder.
    pub fn data_dir(&self) -> PathBuf {
        self.resolve(&self.data_dir)
    }

    pub fn datasets_dir(&self) -> PathBuf {
        self.data_dir().join("datasets")
    }

    pub fn registry_dir(&self) -> PathBuf {
        match &self.registry.dir {
            Some(d) => self.resolve(d),
            None => self.data_dir().join("registry"),
        }
    }

    /// `[registry] database`: the PostgreSQL URL, or None for SQLite in `registry_dir()`.
    pub fn registry_database(&self) -> Option<&str> {
        self.registry.database.as_deref()
    }

    /// Opens (`create`: creating it if needed) the registry this config names: its folder
    /// and, if set, its PostgreSQL database and its artifacts' S3 copy.
    pub fn open_registry(
        &self,
        create: bool,
    ) -> collab_registry::Result<collab_registry::Registry> {
        let reg = if create {
            collab_registry::Registry::create_with_database(
                self.registry_dir(),
                self.registry_database(),
            )?
        } else {
            collab_registry::Registry::open_with_database(
                self.registry_dir(),
                self.registry_database(),
            )?
        };
        Ok(match &self.registry.artifacts {
            None => reg,
            Some(url) => {
                use collab_curate::remote::{Remote, RemoteSettings, RemoteUrl};
                let url: RemoteUrl = url.parse()?;
                reg.with_remote_artifacts(Remote::s3(&url, &RemoteSettings::from_env())?)
            }
        })
    }

    pub fn uploads_dir(&self) -> PathBuf {
        self.data_dir().join("uploads")
    }

    /// Job folders (logs, training runs, evaluation results).
    pub fn jobs_dir(&self) -> PathBuf {
        self.data_dir().join("jobs")
    }

    /// `inbox/<dataset>/`: recordings dropped here are ingested, then moved to `processed/`.
    pub fn inbox_dir(&self) -> PathBuf {
        self.data_dir().join("inbox")
    }

    /// A path from the config, resolved against the config file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.path.parent().unwrap_or(Path::new(".")).join(p)
        }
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
         # How jobs run the Python commands (collab train / collab evaluate).\n\
         collab = [\"collab\"]\n\
         # Seconds between scheduler and inbox passes (an upload also wakes the scheduler).\n\
         poll_s = 2.0\n\n\
         # Compaction and gc of the datasets (see docs/collabd.md, \"Maintenance\"):\n\
         [maintenance]\n\
         compact_every = 100              # commits between compactions (0: never)\n\
         gc_grace_s = 3600                # replaced files kept this long for older readers\n\
         pack_log = true                  # pack old commits into a log segment at gc\n\n\
         # Models the scheduler keeps fine-tuning (uncomment and edit; see docs/collabd.md):\n\
         # [[models]]\n\
         # name = \"mt10\"                 # registry model\n\
         # dataset = \"mt10\"              # datasets/<dataset>: its expert frames fill the buffer\n\
         # alias = \"production\"          # what deployments resolve, and the gate guards\n\
         # rules = \"gate.toml\"           # gate rules (default: the registry's gate.toml or built-in)\n\
         # [models.buffer]\n\
         # expert_frames = 2000           # a round starts when both are met\n\
         # expert_episodes = 10\n\
         # [models.train]                 # collab train: from scratch while the alias is empty, else --init\n\
         # policy = \"vla-discrete\"\n\
         # steps = 2000                   # first round\n\
         # finetune_steps = 500           # later rounds (S)\n\
         # select = [\"actor=expert\"]      # the mix: demonstrations + the experts' collaboration steps\n\
         # args = [\"--batch\", \"64\"]     # every round\n\
         # scratch_args = [\"--chunk\", \"1\"] # the from-scratch round only (the architecture)\n\
         # timeout_s = 7200\n\
         # retries = 1\n\
         # [models.evaluate]              # collab evaluate: candidate and incumbent on the same seeds\n\
         # suite = \"MT10\"\n\
         # seed_set = \"eval-v1\"\n\
         # episodes_per_task = 10\n\
         # mode = \"policy\"\n\
         # workers = 2\n\n\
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
