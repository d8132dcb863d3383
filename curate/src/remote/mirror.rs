//! The local mirror of a remote dataset, and a writer's side of the remote commit protocol.
//!
//! - [`pull`]: the remote log into the mirror, then the files a version needs (or every file,
//!   [`Want::All`]), each checked against its commit's size and BLAKE3 before it is kept. A
//!   file a crashed writer committed but never moved into place is read from the remote staging
//!   its commit names. Pulls write only the mirror; the remote is read.
//! - [`Upstream::commit`]: staged files uploaded to the remote staging, then the commit
//!   put-if-absent on the remote; only a commit won there is written to the mirror's log.
//! - [`Upstream::publish`]: after a version is published locally, its files (and any the
//!   remote lacks, e.g. a crashed writer's) uploaded to their places, its remote staging
//!   removed, and the log objects the remote lacks (checkpoints) uploaded.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use bytes::Bytes;

use super::{Listed, Remote, Upstream};
use crate::dataset_ref::VersionSpec;
use crate::error::{CurateError, Result};
use crate::layout::Layout;
use crate::options::StoreOptions;
use crate::versions::commit::{Commit, FileEntry};
use crate::versions::log::{commit_path, Log, Want as LogWant, LAST_CHECKPOINT, LOG_DIR};
use crate::versions::store::{Put, Store};
use crate::versions::{fault, Snapshot};

/// The folders that hold a dataset's immutable files.
const FILE_DIRS: [&str; 3] = ["data", "meta/episodes", "videos"];

/// What a pull brings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Want {
    /// The log only (a writer about to create the dataset; nothing to read yet).
    Log,
    /// The log and one version's files.
    Version(VersionSpec),
    /// The log and every file still in the remote store (copy, verify).
    All,
}

/// What a pull did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PullReport {
    /// The mirror's live path (open it, or `live@version`, with any local reader).
    pub live: PathBuf,
    /// The version asked for (None: the remote has no log yet).
    pub version: Option<u64>,
    pub head: Option<u64>,
    pub log_objects: usize,
    pub files_downloaded: usize,
    pub bytes_downloaded: u64,
    /// Files read from a commit's staging (committed by a writer that died before moving them).
    pub from_staging: usize,
}

/// Brings the mirror at `live` up to `remote`. `Want::Version` and `Want::All` refuse a remote
/// without a log (no dataset there); `Want::Log` accepts it (the caller creates one).
pub fn pull(remote: &Remote, live: &Path, opts: &StoreOptions, want: &Want) -> Result<PullReport> {
    let layout = Layout::linked(live)?;
    let store_dir = layout.store.clone();
    let collab = store_dir.join("_collab");
    std::fs::create_dir_all(&collab)
        .map_err(|e| CurateError::io(&collab, "create directory", e))?;
    let local = Store::open(&store_dir)?;
    let mut report = PullReport {
        live: layout.live.clone(),
        ..Default::default()
    };
    report.log_objects = pull_log(remote, &local)?;
    let log = Log::new(local, &opts.without_upstream());
    report.head = log.head()?;
    let Some(head) = report.head else {
        if *want == Want::Log {
            return Ok(report);
        }
        return Err(CurateError::not_found(
            &layout.live,
            "dataset",
            format!(
                "no dataset at {} (no commit in its _collab/log/)",
                remote.url()
            ),
        ));
    };
    let files = match want {
        Want::Log => return Ok(report),
        Want::Version(spec) => {
            let v = spec.resolve(&log)?;
            report.version = Some(v);
            log.resolve(v, LogWant::Light, true)?.0.files
        }
        Want::All => {
            report.version = Some(head);
            every_file(remote, &log, head)?
        }
    };
    download(remote, &log, &store_dir, &files, &mut report)?;
    if report.version == Some(head) {
        // The mirror's live link shows HEAD, as any local dataset's does: LeRobot opens it.
        crate::versions::repair::roll_forward(&log, &Layout::resolve(&store_dir)?, None)?;
    }
    Ok(report)
}

/// The remote's log objects the mirror lacks or holds differently (the remote is the truth:
/// a damaged mirror copy is replaced). `_last_checkpoint` is always refreshed.
fn pull_log(remote: &Remote, local: &Store) -> Result<usize> {
    let listed = remote.list(LOG_DIR)?;
    let mut want = Vec::new();
    for l in &listed {
        if l.rel == LAST_CHECKPOINT || local.size(&l.rel)? != Some(l.size) {
            want.push(l.rel.clone());
        }
    }
    // Oldest first: a mirror cut short by a crash has a gap-free prefix of the log.
    for (rel, bytes) in want.iter().zip(remote.get_many(&want)?) {
        if let Some(b) = bytes {
            local.put(rel, b.to_vec())?;
        }
    }
    Ok(want.len())
}

/// Every file some version of a remote dataset still names (see [`files_still_named`]).
fn every_file(remote: &Remote, log: &Log, head: u64) -> Result<Vec<FileEntry>> {
    let mut present: Option<HashSet<String>> = None;
    files_still_named(log, head, |rel| {
        if present.is_none() {
            present = Some(list_files(remote)?.into_iter().map(|l| l.rel).collect());
        }
        Ok(present.as_ref().is_some_and(|p| p.contains(rel)))
    })
}

/// Every file some version up to `head` still names: HEAD's, and those compactions retired
/// that the store still holds (`present`; gc removes them).
pub(crate) fn files_still_named(
    log: &Log,
    head: u64,
    mut present: impl FnMut(&str) -> Result<bool>,
) -> Result<Vec<FileEntry>> {
    // Stats deferred: folding them reads episodes files a pull may have yet to bring.
    let snap = log.resolve(head, LogWant::Full, true)?.0;
    let mut files = snap.files.clone();
    let mut retired: HashSet<&str> = HashSet::new();
    for r in &snap.retired {
        if present(&r.path)? {
            retired.insert(r.path.as_str());
        }
    }
    if !retired.is_empty() {
        for v in 0..=head {
            if let Some(c) = log.read(v)? {
                files.extend(
                    c.files_added
                        .into_iter()
                        .filter(|f| retired.contains(f.path.as_str())),
                );
            }
        }
    }
    let mut seen = HashSet::new();
    files.retain(|f| seen.insert(f.path.clone()));
    Ok(files)
}

/// Every object under the file folders.
fn list_files(remote: &Remote) -> Result<Vec<Listed>> {
    let mut out = Vec::new();
    for d in FILE_DIRS {
        out.extend(remote.list(d)?);
    }
    Ok(out)
}

/// Downloads the files the mirror lacks (by size), verifying each.
fn download(
    remote: &Remote,
    log: &Log,
    store_dir: &Path,
    files: &[FileEntry],
    report: &mut PullReport,
) -> Result<()> {
    let missing: Vec<&FileEntry> = files
        .iter()
        .filter(|f| {
            std::fs::metadata(store_dir.join(&f.path))
                .map(|m| m.len())
                .ok()
                != Some(f.size)
        })
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    let rels: Vec<String> = missing.iter().map(|f| f.path.clone()).collect();
    let got = remote.get_many(&rels)?;
    let mut staged: Option<HashMap<String, String>> = None;
    for (f, bytes) in missing.iter().zip(got) {
        let (bytes, source) = match bytes {
            Some(b) => (b, f.path.clone()),
            None => {
                let staging = match &staged {
                    Some(s) => s,
                    None => staged.insert(staging_of(log)?),
                };
                let Some(dir) = staging.get(&f.path) else {
                    return Err(missing_remote(remote, &f.path));
                };
                let rel = format!("{dir}/{}", f.path);
                let b = remote
                    .get(&rel)?
                    .ok_or_else(|| missing_remote(remote, &f.path))?;
                report.from_staging += 1;
                (b, rel)
            }
        };
        check_file(remote, &source, f, &bytes)?;
        crate::fsio::write_atomic_unsynced(store_dir, &f.path, &bytes)?;
        report.files_downloaded += 1;
        report.bytes_downloaded += bytes.len() as u64;
    }
    Ok(())
}

fn missing_remote(remote: &Remote, rel: &str) -> CurateError {
    CurateError::Remote {
        url: remote.url().object(rel),
        reason: "a committed file is missing from the store, and from its commit's staging (restore it, or copy the dataset from a replica: docs/deploy.md)".into(),
    }
}

/// A downloaded file against its commit entry.
pub(crate) fn check_file(remote: &Remote, rel: &str, f: &FileEntry, bytes: &Bytes) -> Result<()> {
    let hash = blake3::hash(bytes).to_hex().to_string();
    if bytes.len() as u64 != f.size || hash != f.blake3 {
        return Err(CurateError::Remote {
            url: remote.url().object(rel),
            reason: format!(
                "holds {} bytes with BLAKE3 {}, its commit says {} bytes with BLAKE3 {} (damaged in the store; nothing was kept)",
                bytes.len(),
                &hash[..16],
                f.size,
                &f.blake3[..f.blake3.len().min(16)]
            ),
        });
    }
    Ok(())
}

/// The staging folder each file committed from one was staged in (newest commits first: a
/// file still in staging belongs to one of the last versions).
fn staging_of(log: &Log) -> Result<HashMap<String, String>> {
    let mut out = HashMap::new();
    let Some(head) = log.head()? else {
        return Ok(out);
    };
    for v in (0..=head).rev() {
        let Some(c) = log.read(v)? else { continue };
        if let Some(st) = &c.staging {
            for f in &c.files_added {
                out.entry(f.path.clone()).or_insert_with(|| st.clone());
            }
        }
    }
    Ok(out)
}

impl Upstream {
    /// The remote half of `Log::try_commit` for a mirror's writer: upload the staged files,
    /// put the commit if absent on the remote, then write it to the mirror. Losing on the
    /// remote pulls the newer commits (and HEAD's files) into the mirror and reports
    /// `AlreadyExists`, so the writer stages again on the new HEAD.
    pub(crate) fn commit(&self, local: &Log, c: &Commit, bytes: Vec<u8>) -> Result<Put> {
        let remote = self.remote();
        let root = local.store().root().to_path_buf();
        let uploads: Vec<(PathBuf, String)> = match &c.staging {
            Some(st) => c
                .files_added
                .iter()
                .map(|f| (root.join(st).join(&f.path), format!("{st}/{}", f.path)))
                .collect(),
            None => Vec::new(),
        };
        remote.upload_many(&uploads)?;
        fault::point("remote-staged")?;
        let rel = commit_path(c.version);
        match remote.put_if_absent(&rel, bytes.clone())? {
            Put::Created => match local.store().put_if_absent(&rel, bytes.clone())? {
                Put::Created => Ok(Put::Created),
                // Another process on this mirror wrote the same commit (a pull): same bytes.
                Put::AlreadyExists if local.store().get(&rel)?.as_deref() == Some(&bytes[..]) => {
                    Ok(Put::Created)
                }
                Put::AlreadyExists => local.store().put(&rel, bytes).map(|()| Put::Created),
            },
            Put::AlreadyExists => {
                for (_, r) in &uploads {
                    let _ = remote.delete(r);
                }
                let live = Layout::resolve(&root)?.live;
                pull(
                    remote,
                    &live,
                    &local.options().without_upstream(),
                    &Want::Version(VersionSpec::Head),
                )?;
                Ok(Put::AlreadyExists)
            }
        }
    }

    /// After `snap` is published in the mirror: its files the remote lacks uploaded to their
    /// places (the commit's own, or a crashed writer's read from staging), the staging of the
    /// versions now in place removed, and the log objects the remote lacks uploaded.
    pub(crate) fn publish(&self, local: &Log, snap: &Snapshot) -> Result<()> {
        let remote = self.remote();
        let root = local.store().root().to_path_buf();
        let present: HashMap<String, u64> = list_files(remote)?
            .into_iter()
            .map(|l| (l.rel, l.size))
            .collect();
        // The newest commit's files are in the remote staging already: copied there, server
        // side, not sent again. Others (a crashed writer's, pulled from its staging) go up.
        let staged: HashMap<String, String> = match local.read(snap.version)? {
            Some(Commit {
                staging: Some(st),
                files_added,
                ..
            }) => files_added
                .into_iter()
                .map(|f| {
                    let from = format!("{st}/{}", f.path);
                    (f.path, from)
                })
                .collect(),
            _ => HashMap::new(),
        };
        let missing: Vec<&FileEntry> = snap
            .files
            .iter()
            .filter(|f| present.get(&f.path) != Some(&f.size))
            .collect();
        for (i, f) in missing.iter().enumerate() {
            match staged.get(&f.path) {
                Some(from) if remote.size(from)? == Some(f.size) => remote.copy(from, &f.path)?,
                _ => remote.upload(&root.join(&f.path), &f.path)?,
            }
            if i == 0 {
                fault::point("remote-mid-publish")?;
            }
        }
        self.clear_staging(local, snap.version)?;
        self.push_log(local)
    }

    /// Removes the remote staging of committed versions (up to `head`); staging no commit
    /// names yet may be another writer's append in flight and is left.
    fn clear_staging(&self, local: &Log, head: u64) -> Result<()> {
        let remote = self.remote();
        let staged = remote.list(crate::stage::STAGING_DIR)?;
        if staged.is_empty() {
            return Ok(());
        }
        let mut committed = HashSet::new();
        // Staging outlives its commit only after a crash, so the newest commits name it.
        for v in (head.saturating_sub(64)..=head).rev() {
            if let Some(c) = local.read(v)? {
                if let Some(st) = c.staging {
                    committed.insert(st);
                }
            }
        }
        for l in staged {
            let dir = l.rel.splitn(4, '/').take(3).collect::<Vec<_>>().join("/");
            if committed.contains(&dir) {
                remote.delete(&l.rel)?;
            }
        }
        Ok(())
    }

    /// Uploads the mirror's log objects the remote lacks (checkpoints this writer wrote).
    fn push_log(&self, local: &Log) -> Result<()> {
        let remote = self.remote();
        let root = local.store().root().to_path_buf();
        let there: HashSet<String> = remote.list(LOG_DIR)?.into_iter().map(|l| l.rel).collect();
        let mut mine = Vec::new();
        walk(&root, LOG_DIR, &mut mine);
        mine.sort();
        for rel in mine {
            if rel == LAST_CHECKPOINT || there.contains(&rel) || rel.contains("/.") {
                continue;
            }
            let bytes = std::fs::read(root.join(&rel))
                .map_err(|e| CurateError::io(root.join(&rel), "read", e))?;
            remote.put_if_absent(&rel, bytes)?;
        }
        if let Ok(hint) = std::fs::read(root.join(LAST_CHECKPOINT)) {
            remote.put(LAST_CHECKPOINT, hint)?;
        }
        Ok(())
    }
}

/// Files under `root/rel` (relative to `root`), recursively.
pub(crate) fn walk(root: &Path, rel: &str, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(root.join(rel)) else {
        return;
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let child = format!("{rel}/{name}");
        match e.file_type() {
            Ok(t) if t.is_dir() => walk(root, &child, out),
            Ok(t) if t.is_file() => out.push(child),
            _ => {}
        }
    }
}
