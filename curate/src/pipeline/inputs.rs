//! What a run reads: files and folders given by the caller, or quarantine entries (a retry).

use std::path::{Path, PathBuf};

use collab_ingest::{Quarantine, QuarantineError};

/// A request that cannot run at all: nothing was read or changed.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error("no recordings given")]
    NoInputs,
    #[error("{}: no *.mcap recordings in this folder", .0.display())]
    EmptyFolder(PathBuf),
    #[error("listing {}: {source}", path.display())]
    List {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A retry with the quarantine switched off.
    #[error("a retry reads the quarantine, but the quarantine is off")]
    NoQuarantine,
    /// A quarantine entry name that does not exist or is not a plain name.
    #[error(transparent)]
    Quarantine(#[from] QuarantineError),
}

impl RequestError {
    /// A stable machine-readable name.
    pub fn kind(&self) -> &'static str {
        match self {
            RequestError::NoInputs => "no_inputs",
            RequestError::EmptyFolder(_) => "empty_folder",
            RequestError::List { .. } => "io",
            RequestError::NoQuarantine => "no_quarantine",
            RequestError::Quarantine(QuarantineError::NotFound { .. }) => "not_found",
            RequestError::Quarantine(QuarantineError::BadName { .. }) => "bad_name",
            RequestError::Quarantine(_) => "quarantine",
        }
    }
}

/// Files as given; folders searched recursively for `*.mcap`, each folder's finds sorted (so
/// runs are repeatable). A folder whose own name ends in `.mcap` is passed on as a recording,
/// so the reader can say it is not a file rather than silently finding nothing in it. Folders
/// named `_collab` (a dataset's own bookkeeping: its quarantine, its log) and the folder
/// `skip` (the quarantine in use, wherever it is) are never searched.
pub fn expand_inputs(
    inputs: &[PathBuf],
    skip: Option<&Path>,
) -> Result<Vec<PathBuf>, RequestError> {
    if inputs.is_empty() {
        return Err(RequestError::NoInputs);
    }
    let skip = skip.and_then(|s| s.canonicalize().ok());
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() && !is_mcap_name(p) {
            let before = out.len();
            walk(p, skip.as_deref(), &mut out).map_err(|source| RequestError::List {
                path: p.clone(),
                source,
            })?;
            out[before..].sort();
            if out.len() == before {
                return Err(RequestError::EmptyFolder(p.clone()));
            }
        } else {
            out.push(p.clone());
        }
    }
    Ok(out)
}

fn walk(dir: &Path, skip: Option<&Path>, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if is_mcap_name(&path) {
            out.push(path);
        } else if path.is_dir()
            && !matches!(path.file_name(), Some(n) if n == "_collab")
            && !(skip.is_some() && path.canonicalize().ok().as_deref() == skip)
        {
            walk(&path, skip, out)?;
        }
    }
    Ok(())
}

fn is_mcap_name(p: &Path) -> bool {
    p.extension().is_some_and(|e| e == "mcap")
}

/// Which quarantine entries a retry reads.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// Every entry.
    All,
    /// These entries (each must exist).
    Names(Vec<String>),
}

/// The entry names a retry reads, each once, in the order given (`All`: oldest first). Every
/// name must exist before anything is read or changed.
pub(super) fn resolve(q: &Quarantine, which: &Selection) -> Result<Vec<String>, RequestError> {
    let names: Vec<String> = match which {
        Selection::All => q.entries()?.into_iter().map(|e| e.name).collect(),
        Selection::Names(names) => {
            if names.is_empty() {
                return Err(RequestError::NoInputs);
            }
            names
                .iter()
                .map(|n| q.entry(n).map(|e| e.name))
                .collect::<Result<_, _>>()?
        }
    };
    let mut seen = std::collections::HashSet::new();
    Ok(names
        .into_iter()
        .filter(|n| seen.insert(n.clone()))
        .collect())
}
