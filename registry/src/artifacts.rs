//! `ArtifactStore`: checkpoints copied into the registry, content-addressed.
//!
//! `artifacts/sha256/<first two hex>/<sha256>/` holds a checkpoint's files, read-only. The
//! sha256 names the artifact's *manifest*: for every file, sorted by path, the line
//! `path NUL size NUL sha256-of-contents LF`. Registering the same checkpoint twice stores
//! it once. Every resolve checks each file's size and modification time against the seal
//! recorded at registration and re-hashes any file whose seal differs; every fetch re-hashes
//! everything.
//!
//! With a remote (`s3://bucket/prefix`, [`ArtifactStore::with_remote`]) the store is also
//! copied to object storage, so machines that share the registry's database but not its
//! folder resolve each other's versions: a registration uploads the artifact's files to
//! `<prefix>/artifacts/<sha256>/<path>` and then, last, its manifest to
//! `<prefix>/artifacts/<sha256>.manifest.json` (an artifact whose manifest is there is
//! complete; one already there is not uploaded again: same sha256, same bytes). A resolve
//! that finds no local folder downloads it, checking every file against the registered
//! sha256 before the folder is moved into place.

use crate::error::{io_at, RegistryError, Result};
use crate::records::{Artifact, ArtifactFile};
use collab_curate::remote::Remote;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::UNIX_EPOCH;

pub struct ArtifactStore {
    root: PathBuf,
    remote: Option<Arc<Remote>>,
}

/// The manifest object of a remote artifact (`artifacts/<sha256>.manifest.json`).
#[derive(Debug, Serialize, Deserialize)]
struct RemoteManifest {
    format: String,
    sha256: String,
    size: u64,
    files: Vec<RemoteFile>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq, Eq, PartialOrd, Ord)]
struct RemoteFile {
    path: String,
    size: u64,
    sha256: String,
}

const MANIFEST_FORMAT: &str = "collab.artifact.v1";

/// The remote object (relative to the remote root) of one artifact file.
pub fn remote_file(sha256: &str, path: &str) -> String {
    format!("artifacts/{sha256}/{path}")
}

/// The remote object (relative to the remote root) of an artifact's manifest, uploaded last.
pub fn remote_manifest(sha256: &str) -> String {
    format!("artifacts/{sha256}.manifest.json")
}

fn remote_files(files: &[ArtifactFile]) -> Vec<RemoteFile> {
    let mut out: Vec<RemoteFile> = files
        .iter()
        .map(|f| RemoteFile {
            path: f.path.clone(),
            size: f.size,
            sha256: f.sha256.clone(),
        })
        .collect();
    out.sort();
    out
}

/// Runs `f` where the remote's synchronous client may block: outside the caller's tokio
/// runtime when the caller is on a multi-thread one (as the PostgreSQL store does).
fn outside_runtime<T>(f: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current() {
        Ok(h) if h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(f)
        }
        _ => f(),
    }
}

/// sha256 of a file's contents (hex) and its size.
pub fn sha256_file(path: &Path) -> Result<(String, u64)> {
    let mut f = File::open(path).map_err(io_at(path))?;
    hash_reader(&mut f, None).map_err(io_at(path))
}

/// Hashes `r` to its end, copying into `copy` when given.
fn hash_reader(r: &mut impl Read, mut copy: Option<&mut File>) -> std::io::Result<(String, u64)> {
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = r.read(&mut buf)?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        if let Some(f) = copy.as_deref_mut() {
            f.write_all(&buf[..k])?;
        }
        n += k as u64;
    }
    Ok((hex(&h.finalize()), n))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The manifest hash of `files` (see the module docs).
pub fn manifest_sha256(files: &[ArtifactFile]) -> String {
    let mut sorted: Vec<&ArtifactFile> = files.iter().collect();
    sorted.sort_by(|a, b| a.path.cmp(&b.path));
    let mut h = Sha256::new();
    for f in sorted {
        h.update(f.path.as_bytes());
        h.update([0]);
        h.update(f.size.to_string().as_bytes());
        h.update([0]);
        h.update(f.sha256.as_bytes());
        h.update([b'\n']);
    }
    hex(&h.finalize())
}

fn mtime_ns(meta: &fs::Metadata) -> i128 {
    meta.modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos() as i128)
}

/// Regular files under `dir`, as sorted relative paths with `/` separators.
fn list_files(dir: &Path) -> Result<Vec<String>> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let here = dir.join(&rel);
        for entry in fs::read_dir(&here).map_err(io_at(&here))? {
            let entry = entry.map_err(io_at(&here))?;
            let name = entry.file_name();
            let rel_child = rel.join(&name);
            // Follow links: a linked file is copied as the file it points at; a link to
            // nothing is an error naming it, not a silently missing file.
            let ty = fs::metadata(entry.path())
                .map_err(|e| RegistryError::BadCheckpoint {
                    path: entry.path(),
                    reason: format!("cannot read it ({e}): a link to nothing?"),
                })?
                .file_type();
            if ty.is_dir() {
                stack.push(rel_child);
            } else if ty.is_file() {
                let s = rel_child
                    .to_str()
                    .ok_or_else(|| RegistryError::BadCheckpoint {
                        path: entry.path(),
                        reason: "a file name that is not UTF-8".into(),
                    })?;
                out.push(s.replace(std::path::MAIN_SEPARATOR, "/"));
            }
        }
    }
    out.sort();
    Ok(out)
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

impl ArtifactStore {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ArtifactStore {
            root: root.into(),
            remote: None,
        }
    }

    /// The same store, also copied to `remote` (see the module docs).
    pub fn with_remote(mut self, remote: Arc<Remote>) -> Self {
        self.remote = Some(remote);
        self
    }

    /// The remote copy, if there is one.
    pub fn remote(&self) -> Option<&Remote> {
        self.remote.as_deref()
    }

    fn tmp_dir(&self) -> PathBuf {
        self.root.join(format!(
            ".incoming-{}-{}",
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ))
    }

    /// Uploads the (sealed, local) artifact to the remote: its files, then its manifest.
    /// Returns false when there is no remote or the artifact is there already.
    pub fn upload(&self, artifact: &Artifact) -> Result<bool> {
        let Some(remote) = self.remote() else {
            return Ok(false);
        };
        let man = remote_manifest(&artifact.sha256);
        outside_runtime(|| {
            if remote.size(&man)?.is_some() {
                return Ok(false);
            }
            let dir = self.path_of(&artifact.sha256);
            let items: Vec<(PathBuf, String)> = artifact
                .files
                .iter()
                .map(|f| (dir.join(&f.path), remote_file(&artifact.sha256, &f.path)))
                .collect();
            remote.upload_many(&items)?;
            let manifest = RemoteManifest {
                format: MANIFEST_FORMAT.into(),
                sha256: artifact.sha256.clone(),
                size: artifact.size,
                files: remote_files(&artifact.files),
            };
            let bytes =
                serde_json::to_vec_pretty(&manifest).map_err(|source| RegistryError::Json {
                    context: format!("manifest of artifact {}", artifact.sha256),
                    source,
                })?;
            remote.put(&man, bytes)?;
            Ok(true)
        })
    }

    /// Downloads `artifact` from the remote into the local store (it must not be there),
    /// checking the remote manifest and every file's size and sha256 against the record
    /// before the folder is moved into place. Returns the artifact sealed with the local
    /// copy's mtimes.
    pub fn download(&self, artifact: &Artifact) -> Result<Artifact> {
        let sha = &artifact.sha256;
        let remote = self
            .remote()
            .ok_or_else(|| RegistryError::ArtifactCorrupt {
                path: self.path_of(sha),
                sha256: sha.clone(),
                reason: "the folder is missing and the registry has no remote artifact store"
                    .into(),
            })?;
        let refuse = |rel: &str, reason: String| RegistryError::RemoteArtifact {
            object: remote.url().object(rel),
            sha256: sha.clone(),
            reason,
        };
        let man_rel = remote_manifest(sha);
        let bytes = outside_runtime(|| remote.get(&man_rel))?.ok_or_else(|| {
            refuse(
                &man_rel,
                "no manifest: the artifact was never (completely) uploaded".into(),
            )
        })?;
        let manifest: RemoteManifest = serde_json::from_slice(&bytes)
            .map_err(|e| refuse(&man_rel, format!("not an artifact manifest: {e}")))?;
        if manifest.sha256 != *sha || manifest.files != remote_files(&artifact.files) {
            return Err(refuse(
                &man_rel,
                "the manifest describes other files than the registry recorded".into(),
            ));
        }
        fs::create_dir_all(&self.root).map_err(io_at(&self.root))?;
        let tmp = self.tmp_dir();
        fs::create_dir_all(&tmp).map_err(io_at(&tmp))?;
        let copied = (|| {
            for f in &artifact.files {
                let rel = remote_file(sha, &f.path);
                let data = outside_runtime(|| remote.get(&rel))?
                    .ok_or_else(|| refuse(&rel, format!("{} is missing", f.path)))?;
                if data.len() as u64 != f.size {
                    return Err(refuse(
                        &rel,
                        format!(
                            "{} has {} bytes, {} were registered",
                            f.path,
                            data.len(),
                            f.size
                        ),
                    ));
                }
                let to = tmp.join(&f.path);
                if let Some(p) = to.parent() {
                    fs::create_dir_all(p).map_err(io_at(p))?;
                }
                let mut w = File::create(&to).map_err(io_at(&to))?;
                let (got, _) = hash_reader(&mut &data[..], Some(&mut w)).map_err(io_at(&to))?;
                if got != f.sha256 {
                    return Err(refuse(
                        &rel,
                        format!("{} has sha256 {got}, {} was registered", f.path, f.sha256),
                    ));
                }
                w.sync_all().map_err(io_at(&to))?;
                let mut perms = w.metadata().map_err(io_at(&to))?.permissions();
                perms.set_readonly(true);
                fs::set_permissions(&to, perms).map_err(io_at(&to))?;
            }
            Ok(())
        })();
        if let Err(e) = copied {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e);
        }
        let dest = self.path_of(sha);
        place(&tmp, &dest)?;
        let mut fresh = artifact.clone();
        seal(&dest, &mut fresh.files)?;
        Ok(fresh)
    }

    /// Where the artifact `sha256` lives.
    pub fn path_of(&self, sha256: &str) -> PathBuf {
        self.root
            .join("sha256")
            .join(sha256.get(..2).unwrap_or("xx"))
            .join(sha256)
    }

    /// `file://` URI of the artifact folder.
    pub fn uri_of(&self, sha256: &str) -> String {
        format!("file://{}", self.path_of(sha256).display())
    }

    /// Copies every file of `checkpoint` in (hashing as it copies), names the copy by its
    /// manifest hash and seals it; a copy that is already there is verified and kept.
    pub fn ingest(&self, checkpoint: &Path) -> Result<Artifact> {
        let names = list_files(checkpoint)?;
        let tmp = self.tmp_dir();
        fs::create_dir_all(&tmp).map_err(io_at(&tmp))?;
        let copied = self.copy_in(checkpoint, &names, &tmp);
        let mut files = match copied {
            Ok(f) => f,
            Err(e) => {
                let _ = fs::remove_dir_all(&tmp);
                return Err(e);
            }
        };
        let sha256 = manifest_sha256(&files);
        let dest = self.path_of(&sha256);
        let existed = dest.exists();
        if existed {
            let _ = fs::remove_dir_all(&tmp);
        } else {
            place(&tmp, &dest)?;
        }
        // Seal what is now on disk (the folder that won, whichever process wrote it).
        seal(&dest, &mut files)?;
        let artifact = Artifact {
            size: files.iter().map(|f| f.size).sum(),
            sha256,
            files,
        };
        // A copy that was already there (registered before, or left by a registration that
        // never reached the database) is checked byte for byte before it is trusted.
        self.verify(&artifact, existed)?;
        Ok(artifact)
    }

    fn copy_in(&self, src: &Path, names: &[String], tmp: &Path) -> Result<Vec<ArtifactFile>> {
        let mut files = Vec::with_capacity(names.len());
        for name in names {
            let from = src.join(name);
            let to = tmp.join(name);
            if let Some(p) = to.parent() {
                fs::create_dir_all(p).map_err(io_at(p))?;
            }
            let mut r = File::open(&from).map_err(io_at(&from))?;
            let mut w = File::create(&to).map_err(io_at(&to))?;
            let (sha256, size) = hash_reader(&mut r, Some(&mut w)).map_err(io_at(&to))?;
            w.sync_all().map_err(io_at(&to))?;
            let mut perms = w.metadata().map_err(io_at(&to))?.permissions();
            perms.set_readonly(true);
            fs::set_permissions(&to, perms).map_err(io_at(&to))?;
            files.push(ArtifactFile {
                path: name.clone(),
                size,
                sha256,
                mtime_ns: 0,
            });
        }
        Ok(files)
    }

    /// Checks the registry's copy of `artifact`: every file present with its size; a file
    /// whose mtime differs from its seal (or every file, when `deep`) is re-hashed; a file
    /// not in the manifest is damage too. Returns the artifact with fresh seals when some
    /// file's mtime had changed but its contents had not (for the caller to store).
    pub fn verify(&self, artifact: &Artifact, deep: bool) -> Result<Option<Artifact>> {
        let mut resealed: Option<Artifact> = None;
        let dir = self.path_of(&artifact.sha256);
        let corrupt = |path: PathBuf, reason: String| RegistryError::ArtifactCorrupt {
            path,
            sha256: artifact.sha256.clone(),
            reason,
        };
        for f in &artifact.files {
            let p = dir.join(&f.path);
            let meta = match fs::metadata(&p) {
                Ok(m) => m,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(corrupt(p, format!("{} is missing", f.path)))
                }
                Err(e) => return Err(io_at(&p)(e)),
            };
            if meta.len() != f.size {
                return Err(corrupt(
                    p,
                    format!(
                        "{} has {} bytes, {} were registered",
                        f.path,
                        meta.len(),
                        f.size
                    ),
                ));
            }
            let mtime = mtime_ns(&meta);
            if deep || mtime != f.mtime_ns {
                let (sha, _) = sha256_file(&p)?;
                if sha != f.sha256 {
                    return Err(corrupt(
                        p,
                        format!("{} has sha256 {sha}, {} was registered", f.path, f.sha256),
                    ));
                }
                if mtime != f.mtime_ns {
                    let a = resealed.get_or_insert_with(|| artifact.clone());
                    if let Some(g) = a.files.iter_mut().find(|g| g.path == f.path) {
                        g.mtime_ns = mtime;
                    }
                }
            }
        }
        if deep {
            let on_disk = list_files(&dir)?;
            if let Some(stray) = on_disk
                .iter()
                .find(|n| !artifact.files.iter().any(|f| &f.path == *n))
            {
                return Err(corrupt(
                    dir.join(stray),
                    format!("{stray} is not part of the artifact"),
                ));
            }
        }
        Ok(resealed)
    }

    /// Copies the artifact to `dest` (a new folder), hashing every byte as it copies: what
    /// lands in `dest` is exactly what was registered, or nothing is left there.
    pub fn fetch(&self, artifact: &Artifact, dest: &Path) -> Result<()> {
        // create_dir fails if it exists: only a folder made here is ever cleaned up.
        fs::create_dir(dest).map_err(|source| RegistryError::Io {
            path: dest.to_path_buf(),
            source: if source.kind() == std::io::ErrorKind::AlreadyExists {
                std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "already exists (fetch writes a new folder)",
                )
            } else {
                source
            },
        })?;
        let src = self.path_of(&artifact.sha256);
        let result = (|| {
            for f in &artifact.files {
                let from = src.join(&f.path);
                let to = dest.join(&f.path);
                if let Some(p) = to.parent() {
                    fs::create_dir_all(p).map_err(io_at(p))?;
                }
                let mut r = File::open(&from).map_err(|e| match e.kind() {
                    std::io::ErrorKind::NotFound => RegistryError::ArtifactCorrupt {
                        path: from.clone(),
                        sha256: artifact.sha256.clone(),
                        reason: format!("{} is missing", f.path),
                    },
                    _ => io_at(&from)(e),
                })?;
                let mut w = File::create(&to).map_err(io_at(&to))?;
                let (sha, _) = hash_reader(&mut r, Some(&mut w)).map_err(io_at(&to))?;
                if sha != f.sha256 {
                    return Err(RegistryError::ArtifactCorrupt {
                        path: from,
                        sha256: artifact.sha256.clone(),
                        reason: format!("{} has sha256 {sha}, {} was registered", f.path, f.sha256),
                    });
                }
            }
            Ok(())
        })();
        if result.is_err() {
            let _ = fs::remove_dir_all(dest);
        }
        result
    }
}

/// Moves a finished temporary folder to `dest` (one rename; a concurrent writer of the same
/// content that got there first wins, and this copy is dropped), then syncs the parent.
fn place(tmp: &Path, dest: &Path) -> Result<()> {
    let parent = dest.parent().expect("sha256/xx");
    fs::create_dir_all(parent).map_err(io_at(parent))?;
    if let Err(e) = fs::rename(tmp, dest) {
        let _ = fs::remove_dir_all(tmp);
        if !dest.exists() {
            return Err(io_at(dest)(e));
        }
    }
    File::open(parent).and_then(|d| d.sync_all()).ok();
    Ok(())
}

/// Records the modification times of the files now in `dest` (the seal `verify` compares).
fn seal(dest: &Path, files: &mut [ArtifactFile]) -> Result<()> {
    for f in files {
        let p = dest.join(&f.path);
        f.mtime_ns = mtime_ns(&fs::metadata(&p).map_err(io_at(&p))?);
    }
    Ok(())
}
