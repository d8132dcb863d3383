//! Versions, Delta Lake style: data files are immutable and only added; every change is a
//! numbered commit in `_collab/log/`, created put-if-absent through `object_store`; `meta/`
//! is derived from the log and always shows the newest version (HEAD).
//!
//! - [`commit`]: the commit schema (`collab.log.v1`).
//! - [`log`]: reading commits, finding HEAD, checkpoints.
//! - [`snapshot`]: a dataset at one version.
//! - [`repair`]: rolling the root forward to HEAD (also after a crash).
//! - [`checkout`], [`diff`], [`verify`], [`gc`]: what the CLI offers on top.
//! - [`fault`]: named kill points for crash tests.

pub(crate) mod adopt;
pub mod checkout;
pub mod commit;
pub mod diff;
pub mod fault;
pub mod gc;
pub mod log;
pub(crate) mod meta;
pub mod repair;
pub mod snapshot;
pub(crate) mod store;
pub mod verify;

use std::path::Path;

use crate::error::{CurateError, Result};

pub use checkout::{checkout, CheckoutReport};
pub use commit::{Commit, EpisodeEntry, FileEntry, FileKind, MetaState, Operation};
pub use diff::{diff, VersionDiff};
pub use gc::{gc, GcItem, GcReport};
pub use log::Log;
pub use repair::RollForward;
pub use snapshot::Snapshot;
pub use verify::{verify, VerifyReport};

/// The log of the dataset at `root` (which need not have one yet: see [`Log::exists`]).
pub fn open_log(root: impl AsRef<Path>) -> Result<Log> {
    Ok(Log::new(store::Store::open(root.as_ref())?))
}

/// Whether the dataset at `root` has a log.
pub fn has_log(root: impl AsRef<Path>) -> bool {
    root.as_ref().join(log::commit_path(0)).is_file()
}

/// Makes the root show HEAD (finishing what a crashed writer left; see [`repair`]).
pub fn roll_forward(root: impl AsRef<Path>) -> Result<RollForward> {
    repair::roll_forward(&open_log(root)?, None)
}

/// A version as the CLI takes it: `12`, `HEAD`, `HEAD~3` (three before HEAD).
pub fn resolve_version(log: &Log, spec: &str) -> Result<u64> {
    let head = log
        .head()?
        .ok_or_else(|| CurateError::log(log::LOG_DIR, "the dataset has no log (no version yet)"))?;
    let bad = || {
        CurateError::log(
            spec,
            format!("not a version of this dataset (a number up to {head}, HEAD or HEAD~N)"),
        )
    };
    let s = spec.trim();
    let v = if s.eq_ignore_ascii_case("head") || s.eq_ignore_ascii_case("latest") {
        head
    } else if let Some(back) = s.strip_prefix("HEAD~").or_else(|| s.strip_prefix("head~")) {
        let back: u64 = back.parse().map_err(|_| bad())?;
        head.checked_sub(back).ok_or_else(bad)?
    } else {
        s.parse().map_err(|_| bad())?
    };
    if v > head {
        return Err(CurateError::NoSuchVersion {
            path: log.store().root().to_path_buf(),
            version: v,
            head: head.to_string(),
        });
    }
    Ok(v)
}
