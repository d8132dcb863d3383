//! Dataset arguments that may be remote: what every caller (the CLI, the pyo3 reader, collabd)
//! does with `s3://bucket/prefix[@VERSION]` before using the local readers and writers.

use std::path::{Path, PathBuf};

use super::mirror::{pull, PullReport, Want};
use super::{Remote, RemoteSettings, RemoteUrl, Upstream};
use crate::dataset_ref::{DatasetRef, VersionSpec};
use crate::error::{CurateError, Result};
use crate::options::StoreOptions;

/// How much of a remote dataset a caller reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Its log (version numbers, commit details).
    Log,
    /// The version named (readers, checkout, training).
    Version,
    /// Every version's files (verify, diff).
    All,
}

/// The remote URL `p` names, if it names one (a malformed `s3://` one is an error).
pub fn url_of(p: &Path) -> Result<Option<RemoteUrl>> {
    let s = p.to_string_lossy();
    if !RemoteUrl::is_remote(&s) {
        return Ok(None);
    }
    Ok(Some(s.parse()?))
}

/// A reader's dataset reference: `r` itself when local; a remote one's mirror, pulled, pinned
/// to the version the remote log resolves it to (HEAD is read once, here).
pub fn local_ref(
    r: &DatasetRef,
    settings: &RemoteSettings,
    opts: &StoreOptions,
    need: Need,
) -> Result<(DatasetRef, Option<PullReport>)> {
    let Some(url) = url_of(r.path())? else {
        return Ok((r.clone(), None));
    };
    let remote = Remote::s3(&url, settings)?;
    let live = settings.mirror_path(&url);
    let want = match need {
        Need::Log => Want::Log,
        Need::Version => Want::Version(r.version().clone()),
        Need::All => Want::All,
    };
    let rep = pull(&remote, &live, &opts.without_upstream(), &want)?;
    if rep.head.is_none() {
        return Err(CurateError::not_found(
            &live,
            "dataset",
            format!("no dataset at {url} (no commit in its _collab/log/)"),
        ));
    }
    let local = match rep.version {
        Some(v) => DatasetRef::new(&live, VersionSpec::Number(v)),
        None => DatasetRef::new(&live, r.version().clone()),
    };
    Ok((local, Some(rep)))
}

/// A writer's dataset: `p` with `opts` when local; a remote one's mirror, pulled to HEAD (only
/// its log when the remote holds no dataset yet), with options that commit to the remote.
pub fn writer(
    p: &Path,
    settings: &RemoteSettings,
    opts: &StoreOptions,
) -> Result<(PathBuf, StoreOptions, Option<PullReport>)> {
    let Some(url) = url_of(p)? else {
        return Ok((p.to_path_buf(), opts.clone(), None));
    };
    let remote = Remote::s3(&url, settings)?;
    let live = settings.mirror_path(&url);
    let plain = opts.without_upstream();
    let mut rep = pull(&remote, &live, &plain, &Want::Log)?;
    if rep.head.is_some() {
        rep = pull(&remote, &live, &plain, &Want::Version(VersionSpec::Head))?;
    }
    let opts = StoreOptions {
        upstream: Some(Upstream::new(remote)),
        ..plain
    };
    Ok((live, opts, Some(rep)))
}
