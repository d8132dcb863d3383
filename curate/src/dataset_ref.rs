//! [`DatasetRef`]: how every reader names a dataset and, optionally, one version of it.
//!
//! `DIR` (HEAD), `DIR@12`, `DIR@HEAD`, `DIR@HEAD~3` (three before HEAD). `HEAD` is matched
//! without regard to case; `@latest` is HEAD too. A path may itself contain `@`: only a
//! suffix that is a version (digits, or starting with `head`) is taken as one. Parsed and
//! printed here only, so every command accepts the same forms.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::{CurateError, Result};
use crate::versions::log::{Log, LOG_DIR};

/// Which version of a dataset.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum VersionSpec {
    Head,
    /// `HEAD~k`
    HeadMinus(u64),
    Number(u64),
}

impl VersionSpec {
    /// Parses `12`, `HEAD`, `HEAD~3`, `latest` (case-insensitive).
    pub fn parse(s: &str) -> Result<VersionSpec> {
        let t = s.trim();
        let bad = || CurateError::Format {
            path: PathBuf::from(s),
            field: "version".into(),
            reason: "not a version (a number, HEAD or HEAD~N)".into(),
        };
        let lower = t.to_ascii_lowercase();
        if lower == "head" || lower == "latest" {
            return Ok(VersionSpec::Head);
        }
        if let Some(back) = lower.strip_prefix("head~") {
            let k: u64 = back.parse().map_err(|_| bad())?;
            return Ok(if k == 0 {
                VersionSpec::Head
            } else {
                VersionSpec::HeadMinus(k)
            });
        }
        if !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit()) {
            return t.parse().map(VersionSpec::Number).map_err(|_| bad());
        }
        Err(bad())
    }

    /// Whether `s` is meant as a version (so a bad one is an error, not part of a path).
    fn looks_like_version(s: &str) -> bool {
        let l = s.trim().to_ascii_lowercase();
        l.starts_with("head")
            || l == "latest"
            || l.bytes().next().is_some_and(|b| b.is_ascii_digit())
    }

    /// The version number in `log`.
    pub fn resolve(&self, log: &Log) -> Result<u64> {
        let head = log
            .head()?
            .ok_or_else(|| CurateError::log(LOG_DIR, "the dataset has no log (no version yet)"))?;
        // Named as users name the dataset (its live path, not the store).
        let store = log.store().root();
        let path = crate::layout::Layout::resolve(store).map_or(store.to_path_buf(), |l| l.live);
        let no_such = |version: u64| CurateError::NoSuchVersion {
            path: path.clone(),
            version,
            head: head.to_string(),
        };
        match *self {
            VersionSpec::Head => Ok(head),
            VersionSpec::HeadMinus(k) => head.checked_sub(k).ok_or_else(|| {
                CurateError::log(
                    self.to_string(),
                    format!("the dataset has only {} version(s) (0..={head})", head + 1),
                )
            }),
            VersionSpec::Number(n) if n > head => Err(no_such(n)),
            VersionSpec::Number(n) => Ok(n),
        }
    }
}

impl fmt::Display for VersionSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VersionSpec::Head => f.write_str("HEAD"),
            VersionSpec::HeadMinus(k) => write!(f, "HEAD~{k}"),
            VersionSpec::Number(n) => write!(f, "{n}"),
        }
    }
}

/// A dataset (its live path or store) and a version of it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct DatasetRef {
    path: PathBuf,
    version: VersionSpec,
}

impl DatasetRef {
    pub fn new(path: impl Into<PathBuf>, version: VersionSpec) -> DatasetRef {
        DatasetRef {
            path: path.into(),
            version,
        }
    }

    /// HEAD of the dataset at `path`.
    pub fn head(path: impl Into<PathBuf>) -> DatasetRef {
        Self::new(path, VersionSpec::Head)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn version(&self) -> &VersionSpec {
        &self.version
    }

    /// Whether a version other than HEAD was asked for.
    pub fn is_pinned(&self) -> bool {
        self.version != VersionSpec::Head
    }

    /// The version number this names in `log`.
    pub fn resolve(&self, log: &Log) -> Result<u64> {
        self.version.resolve(log)
    }
}

impl FromStr for DatasetRef {
    type Err = CurateError;

    fn from_str(s: &str) -> Result<DatasetRef> {
        if s.is_empty() {
            return Err(CurateError::Format {
                path: PathBuf::new(),
                field: "dataset".into(),
                reason: "empty dataset reference".into(),
            });
        }
        if let Some((path, v)) = s.rsplit_once('@') {
            if VersionSpec::looks_like_version(v) && !path.is_empty() {
                let version = VersionSpec::parse(v).map_err(|_| CurateError::Format {
                    path: PathBuf::from(path),
                    field: "version".into(),
                    reason: format!("`{v}` is not a version (a number, HEAD or HEAD~N)"),
                })?;
                return Ok(DatasetRef::new(path, version));
            }
        }
        Ok(DatasetRef::head(s))
    }
}

impl fmt::Display for DatasetRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let path = self.path.display().to_string();
        write!(f, "{path}")?;
        // A path whose own last `@…` looks like a version keeps an explicit `@HEAD`.
        let ambiguous = path
            .rsplit_once('@')
            .is_some_and(|(p, v)| !p.is_empty() && VersionSpec::looks_like_version(v));
        if self.version != VersionSpec::Head || ambiguous {
            write!(f, "@{}", self.version)?;
        }
        Ok(())
    }
}
