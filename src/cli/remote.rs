//! `s3://bucket/prefix` dataset arguments (collab_curate::remote): every command works on the
//! dataset's local mirror, pulled first; writers commit to the remote through it. Settings
//! come from the environment here, the one place the CLI reads them: `AWS_*` (endpoint,
//! region, credentials, `AWS_ALLOW_HTTP`) and `COLLAB_CACHE` (where mirrors live).

use std::path::{Path, PathBuf};

use collab_curate::remote::mirror::PullReport;
use collab_curate::remote::{self, Remote, RemoteSettings, RemoteUrl};
use collab_curate::{DatasetRef, StoreOptions};

pub(crate) use collab_curate::remote::Need;

/// The remote URL `p` names, if it names one.
pub(crate) fn remote_url(p: &Path) -> anyhow::Result<Option<RemoteUrl>> {
    Ok(remote::resolve_url(p)?)
}

/// The remote at `url`, with the environment's settings.
pub(crate) fn open(url: &RemoteUrl) -> anyhow::Result<Remote> {
    Ok(Remote::s3(url, &RemoteSettings::from_env())?)
}

fn say(r: &Option<PullReport>) {
    if let Some(r) = r.as_ref().filter(|r| r.files_downloaded > 0) {
        tracing::info!(
            "pulled {} file(s), {} bytes ({} from a commit's staging) into {}",
            r.files_downloaded,
            r.bytes_downloaded,
            r.from_staging,
            r.live.display()
        );
    }
}

/// A reader's dataset reference (a remote one's pulled mirror, pinned).
pub(crate) fn local_ref(r: &DatasetRef, need: Need) -> anyhow::Result<DatasetRef> {
    let (local, rep) = remote::local_ref(
        r,
        &RemoteSettings::from_env(),
        &super::store_options(),
        need,
    )?;
    say(&rep);
    Ok(local)
}

/// [`local_ref`] for commands that take a plain dataset path.
pub(crate) fn local_path(p: &Path, need: Need) -> anyhow::Result<PathBuf> {
    Ok(local_ref(&DatasetRef::head(p), need)?.path().to_path_buf())
}

/// A writer's dataset and options (a remote one's mirror, committing to the remote).
pub(crate) fn writer(p: &Path) -> anyhow::Result<(PathBuf, StoreOptions)> {
    let (path, opts, rep) =
        remote::writer(p, &RemoteSettings::from_env(), &super::store_options())?;
    say(&rep);
    Ok((path, opts))
}

/// Refuses a remote dataset for a command that works on local files only.
pub(crate) fn local_only(p: &Path, command: &str) -> anyhow::Result<()> {
    if remote_url(p)?.is_some() {
        anyhow::bail!(
            "{command} works on local datasets: {} is remote (`collab-data copy` it to a folder, {command} there, and copy it to a new prefix; docs/deploy.md)",
            p.display()
        );
    }
    Ok(())
}
