//! Versions, Delta Lake style: data files are immutable and only added; every change is a
//! numbered commit in `_collab/log/`, created put-if-absent through `object_store`; `meta/`
//! is derived from the log and always shows the newest version (HEAD).
//!
//! - [`commit`]: the commit schema (`collab.log.v1`).
//! - [`log`]: reading commits, finding HEAD, checkpoints.
//! - [`snapshot`]: a dataset at one version.
//! - [`repair`]: rolling the root forward to HEAD (also after a crash).
//! - [`checkout`], [`diff`], [`verify`], [`gc`]: what the CLI offers on top.
//! - [`segment`]: old commits packed into one zstd segment (`gc_with`, `pack_log`).
//! - [`fault`]: named kill points for crash tests.

pub(crate) mod adopt;
pub mod checkout;
pub mod commit;
pub mod compact;
pub mod consistency;
pub mod diff;
pub mod fault;
pub mod gc;
pub mod log;
pub(crate) mod meta;
pub mod repair;
pub mod segment;
pub mod snapshot;
pub(crate) mod store;
pub use store::Put;
pub mod verify;

use std::path::Path;

use crate::error::Result;
use crate::layout::Layout;
use crate::options::StoreOptions;

pub use checkout::{checkout, checkout_ref, with_version_root, CheckoutReport};
pub use commit::{Commit, EpisodeEntry, FileEntry, FileKind, MetaState, Operation, StatsFold};
pub use compact::{CompactOptions, CompactReport};
pub use consistency::{repair, Fix, Problem, ProblemKind, RepairReport};
pub use diff::{diff, VersionDiff};
pub use gc::{gc, gc_with, GcItem, GcOptions, GcReport};
pub use log::Log;
pub use repair::RollForward;
pub use segment::PackReport;
pub use snapshot::{RetiredFile, Snapshot};
pub use verify::{verify, VerifyReport};

/// The log of the dataset at `path` (the live path or its store; it need not have a log yet:
/// see [`Log::exists`]).
pub fn open_log(path: impl AsRef<Path>) -> Result<Log> {
    open_store_log(&Layout::resolve(path)?, &StoreOptions::default())
}

/// The log in a resolved layout's store.
pub(crate) fn open_store_log(layout: &Layout, opts: &StoreOptions) -> Result<Log> {
    Ok(Log::new(store::Store::open(&layout.store)?, opts))
}

/// Whether the dataset at `path` has a log.
pub fn has_log(path: impl AsRef<Path>) -> bool {
    Layout::resolve(path)
        .is_ok_and(|l| l.versioned() && l.store.join(log::commit_path(0)).is_file())
}

/// Files of `snap` not in place under `root` yet (a writer committed them and died before
/// moving them): path -> the staging folder holding them. Empty in the normal case, where it
/// costs one `stat` per file.
pub(crate) fn staged_files(
    log: &Log,
    root: &Path,
    snap: &Snapshot,
) -> Result<std::collections::HashMap<String, std::path::PathBuf>> {
    let mut missing: Vec<&str> = snap
        .files
        .iter()
        .filter(|f| !root.join(&f.path).exists())
        .map(|f| f.path.as_str())
        .collect();
    let mut out = std::collections::HashMap::new();
    let mut v = snap.version;
    while !missing.is_empty() {
        let c = log.get(v)?;
        if let Some(staging) = &c.staging {
            let dir = root.join(staging);
            missing.retain(|rel| {
                let found = c.files_added.iter().any(|f| f.path == *rel) && dir.join(rel).exists();
                if found {
                    out.insert(rel.to_string(), dir.clone());
                }
                !found
            });
        }
        if v == 0 {
            break;
        }
        v -= 1;
    }
    Ok(out)
}

/// A version as the CLI takes it: `12`, `HEAD`, `HEAD~3` (three before HEAD); the same
/// parser as [`DatasetRef`](crate::DatasetRef)'s.
pub fn resolve_version(log: &Log, spec: &str) -> Result<u64> {
    crate::dataset_ref::VersionSpec::parse(spec)?.resolve(log)
}
