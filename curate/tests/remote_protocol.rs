//! The remote commit protocol in-process, over object_store's local file system as the remote
//! (its `PutMode::Create` is the same put-if-absent S3's `If-None-Match: *` gives; the suite
//! against a real S3 server is tests/test_s3.py). Two writers with their own mirrors: each
//! version is won once, a lost race restages, a crash after the commit leaves files a fresh
//! mirror reads from the staging, and a damaged remote file is refused.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use collab_curate::remote::mirror::{pull, Want};
use collab_curate::remote::{Remote, RemoteUrl, Upstream};
use collab_curate::versions::fault;
use collab_curate::{Dataset, DatasetReader, DatasetRef, DatasetSpec, StoreOptions, VersionSpec};
use collab_ingest::Episode;
use object_store::local::LocalFileSystem;

fn ep(uid: &str, seed: u64) -> Episode {
    common::two_task_episode(uid, seed, 3, 2)
}

struct World {
    _dir: tempfile::TempDir,
    bucket: PathBuf,
    root: PathBuf,
}

impl World {
    fn new() -> World {
        let dir = tempfile::tempdir().unwrap();
        let bucket = dir.path().join("bucket");
        std::fs::create_dir_all(&bucket).unwrap();
        World {
            root: dir.path().to_path_buf(),
            bucket,
            _dir: dir,
        }
    }

    fn remote(&self) -> Remote {
        let url: RemoteUrl = "s3://test-bucket/ds".parse().unwrap();
        Remote::with_store(
            url,
            Arc::new(LocalFileSystem::new_with_prefix(&self.bucket).unwrap()),
        )
        .unwrap()
    }

    fn mirror(&self, machine: &str) -> PathBuf {
        self.root.join(machine).join("ds")
    }

    /// A writer on `machine`'s mirror, pulled first (as `collab-data ingest s3://…` opens one).
    fn writer(&self, machine: &str) -> Dataset {
        let live = self.mirror(machine);
        let rep = pull(&self.remote(), &live, &StoreOptions::default(), &Want::Log).unwrap();
        if rep.head.is_some() {
            pull(
                &self.remote(),
                &live,
                &StoreOptions::default(),
                &Want::Version(VersionSpec::Head),
            )
            .unwrap();
        }
        let opts = StoreOptions {
            upstream: Some(Upstream::new(self.remote())),
            ..Default::default()
        };
        match rep.head {
            None => Dataset::create_with(
                &live,
                "local/ds",
                &DatasetSpec::for_episode(&ep("x", 1)).unwrap(),
                &opts,
            ),
            Some(_) => Dataset::open_with(&live, &opts),
        }
        .unwrap()
    }

    /// HEAD's episode uids as a fresh machine reads them.
    fn read_fresh(&self, machine: &str) -> (u64, Vec<String>) {
        let live = self.mirror(machine);
        let rep = pull(
            &self.remote(),
            &live,
            &StoreOptions::default(),
            &Want::Version(VersionSpec::Head),
        )
        .unwrap();
        let r = DatasetReader::open_ref(&DatasetRef::new(
            &live,
            VersionSpec::Number(rep.version.unwrap()),
        ))
        .unwrap();
        let uids = r
            .episodes()
            .unwrap()
            .iter()
            .map(|e| e.collab.as_ref().unwrap().episode_uid.clone())
            .collect();
        (r.version().unwrap(), uids)
    }

    fn remote_files(&self, under: &str) -> Vec<String> {
        let mut out = Vec::new();
        walk(&self.bucket.join("ds"), Path::new(""), &mut out);
        out.retain(|p| p.starts_with(under));
        out.sort();
        out
    }
}

fn walk(root: &Path, rel: &Path, out: &mut Vec<String>) {
    for e in std::fs::read_dir(root.join(rel))
        .into_iter()
        .flatten()
        .flatten()
    {
        let child = rel.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            walk(root, &child, out);
        } else {
            out.push(child.to_string_lossy().into_owned());
        }
    }
}

#[test]
fn two_machines_win_each_version_once_and_a_lost_race_restages() {
    let w = World::new();
    let mut a = w.writer("a");
    a.append(&[ep("e1", 1)]).unwrap();
    let mut b = w.writer("b");
    // `a` commits again while `b`'s mirror is at version 1: b's append loses version 2 on the
    // remote, pulls, and wins version 3 with its episode restaged after a's.
    a.append(&[ep("e2", 2)]).unwrap();
    let rep = b.append(&[ep("e3", 3), ep("e1", 1)]).unwrap();
    assert_eq!((rep.version, rep.attempts), (Some(3), 2));
    assert_eq!(rep.skipped.len(), 1, "e1 is already committed (by a)");
    assert_eq!(
        w.read_fresh("c"),
        (3, vec!["e1".into(), "e2".into(), "e3".into()])
    );
    assert!(
        w.remote_files("_collab/staging").is_empty(),
        "{:?}",
        w.remote_files("_collab/staging")
    );
    // The same episodes re-sent from a third machine add nothing.
    let again = w.writer("d").append(&[ep("e2", 2), ep("e3", 3)]).unwrap();
    assert_eq!((again.version, again.skipped.len()), (None, 2));
}

#[test]
fn a_writer_killed_after_its_remote_commit_leaves_files_other_machines_read() {
    let w = World::new();
    let mut a = w.writer("a");
    a.append(&[ep("e1", 1)]).unwrap();
    fault::inject(Some("after-commit"));
    let err = a.append(&[ep("e2", 2)]).unwrap_err();
    fault::inject(None);
    assert!(err.is_injected_fault(), "{err}");
    drop(a);
    // Committed on the remote, its files only in the remote staging.
    assert!(!w.remote_files("_collab/staging").is_empty());
    let live = w.mirror("fresh");
    let rep = pull(
        &w.remote(),
        &live,
        &StoreOptions::default(),
        &Want::Version(VersionSpec::Head),
    )
    .unwrap();
    assert_eq!(rep.version, Some(2));
    assert!(rep.from_staging >= 2, "{rep:?}");
    assert!(collab_curate::verify(&live).unwrap().ok());
    // The next writer moves them into place and clears the staging.
    w.writer("b").append(&[ep("e3", 3)]).unwrap();
    assert!(w.remote_files("_collab/staging").is_empty());
    assert_eq!(w.read_fresh("late").1, vec!["e1", "e2", "e3"]);
}

#[test]
fn a_writer_killed_before_its_remote_commit_changes_no_version() {
    let w = World::new();
    let mut a = w.writer("a");
    a.append(&[ep("e1", 1)]).unwrap();
    fault::inject(Some("remote-staged"));
    let err = a.append(&[ep("e2", 2)]).unwrap_err();
    fault::inject(None);
    assert!(err.is_injected_fault(), "{err}");
    assert_eq!(w.read_fresh("c"), (1, vec!["e1".into()]));
    let rep = w.writer("b").append(&[ep("e2", 2)]).unwrap();
    assert_eq!(rep.version, Some(2));
}

#[test]
fn a_damaged_remote_file_is_refused_and_not_kept() {
    let w = World::new();
    w.writer("a").append(&[ep("e1", 1)]).unwrap();
    let data = w.bucket.join("ds/data/chunk-000/file-000.parquet");
    let mut bytes = std::fs::read(&data).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x01;
    std::fs::write(&data, bytes).unwrap();
    let live = w.mirror("reader");
    let err = pull(
        &w.remote(),
        &live,
        &StoreOptions::default(),
        &Want::Version(VersionSpec::Head),
    )
    .unwrap_err();
    assert_eq!(err.kind(), "remote");
    let msg = err.to_string();
    assert!(
        msg.contains("s3://test-bucket/ds/data/chunk-000/file-000.parquet")
            && msg.contains("BLAKE3"),
        "{msg}"
    );
    assert!(!live
        .with_file_name("ds.collab")
        .join("data/chunk-000/file-000.parquet")
        .exists());
}
