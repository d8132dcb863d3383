//! `ArtifactStore`: checkpoints copied into the registry, content-addressed.
//!
//! `artifacts/sha256/<first two hex>/<sha256>/` holds a checkpoint's files, read-only. The
//! sha256 names the artifact's *manifest*: for every file, sorted by path, the line
//! `path NUL size NUL sha256-of-contents LF`. Registering the same checkpoint twice stores
//! it once. Every resolve checks each file's size and modification time against the seal
//! recorded at registration and re-hashes any file whose seal differs; every fetch re-hashes
//! everything.

use crate::error::{io_at, RegistryError, Result};
use crate::records::{Artifact, ArtifactFile};
use sha2::{Digest, Sha256};
use std::fs::{self, File};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::UNIX_EPOCH;

pub struct ArtifactStore {
    root: PathBuf,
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
        ArtifactStore { root: root.into() }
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
        let tmp = self.root.join(format!(
            ".incoming-{}-{}",
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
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
            let parent = dest.parent().expect("sha256/xx");
            fs::create_dir_all(parent).map_err(io_at(parent))?;
            if let Err(e) = fs::rename(&tmp, &dest) {
                let _ = fs::remove_dir_all(&tmp);
                if !dest.exists() {
                    return Err(io_at(&dest)(e));
                } // else: a concurrent registration of the same content won
            }
            File::open(parent).and_then(|d| d.sync_all()).ok();
        }
        // Seal what is now on disk (the folder that won, whichever process wrote it).
        for f in &mut files {
            let p = dest.join(&f.path);
            let meta = fs::metadata(&p).map_err(io_at(&p))?;
            f.mtime_ns = mtime_ns(&meta);
        }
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
