//! File-system primitives with the crate's errors: atomic replace (temp file + rename) for
//! meta/, and put-if-absent publication (temp file + hard link) for immutable files. The
//! shared helpers underneath (temporary siblings, directory fsync, hashing) are
//! `collab_ingest::fsio`'s.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{CurateError, Result};

pub(crate) use collab_ingest::fsio::{sync_dir, sync_tree, temp_sibling};

pub(crate) fn create_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .map_err(|e| CurateError::io(parent, "create directory", e))?;
    }
    Ok(())
}

/// A file being written under a temporary name; removed on drop unless published.
pub(crate) struct TempFile {
    pub(crate) temp: PathBuf,
    pub(crate) final_path: PathBuf,
    /// The path reported in errors (relative to the dataset root).
    pub(crate) rel: String,
    done: bool,
}

impl TempFile {
    pub(crate) fn new(root: &Path, rel: &str) -> Result<(TempFile, File)> {
        let final_path = root.join(rel);
        create_parent(&final_path)?;
        let temp = temp_sibling(&final_path);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| CurateError::io(&temp, "create", e))?;
        Ok((
            TempFile {
                temp,
                final_path,
                rel: rel.to_string(),
                done: false,
            },
            file,
        ))
    }

    /// Publishes the file under its final name only if that name is free (hard link, then
    /// the temporary name is removed). Fails, leaving the existing file alone, otherwise.
    pub(crate) fn publish_new(mut self) -> Result<()> {
        match std::fs::hard_link(&self.temp, &self.final_path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(CurateError::AlreadyExists {
                    path: self.rel.clone().into(),
                    reason: "an immutable file with this name already exists".into(),
                });
            }
            Err(e) => return Err(CurateError::io(&self.final_path, "link", e)),
        }
        let _ = std::fs::remove_file(&self.temp);
        self.done = true;
        if let Some(p) = self.final_path.parent() {
            sync_dir(p);
        }
        Ok(())
    }

    /// Replaces the final file atomically (rename).
    pub(crate) fn publish_replace(mut self) -> Result<()> {
        std::fs::rename(&self.temp, &self.final_path)
            .map_err(|e| CurateError::io(&self.final_path, "rename", e))?;
        self.done = true;
        if let Some(p) = self.final_path.parent() {
            sync_dir(p);
        }
        Ok(())
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.temp);
        }
    }
}

fn write_all_synced(file: &mut File, temp: &Path, bytes: &[u8]) -> Result<()> {
    file.write_all(bytes)
        .map_err(|e| CurateError::io(temp, "write", e))?;
    file.sync_all()
        .map_err(|e| CurateError::io(temp, "sync", e))
}

/// Replaces `root/rel` with `bytes` atomically (temp file + rename).
pub(crate) fn write_atomic(root: &Path, rel: &str, bytes: &[u8]) -> Result<()> {
    let (t, mut f) = TempFile::new(root, rel)?;
    write_all_synced(&mut f, &t.temp, bytes)?;
    drop(f);
    t.publish_replace()
}

/// Replaces `root/rel` with `bytes` atomically, without waiting for the disk: for files that
/// can be rebuilt (meta/ is derived from the log, and checked against the version marker's
/// hash on open), so a power cut costs a rebuild, never a wrong answer.
pub(crate) fn write_atomic_unsynced(root: &Path, rel: &str, bytes: &[u8]) -> Result<()> {
    let (t, mut f) = TempFile::new(root, rel)?;
    f.write_all(bytes)
        .map_err(|e| CurateError::io(&t.temp, "write", e))?;
    drop(f);
    std::fs::rename(&t.temp, &t.final_path)
        .map_err(|e| CurateError::io(&t.final_path, "rename", e))?;
    let mut t = t;
    t.done = true;
    Ok(())
}

/// JSON like Python's `json.dump(obj, f, indent=4, ensure_ascii=False)`.
pub(crate) fn to_json_pretty<T: Serialize>(v: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    v.serialize(&mut ser)
        .expect("serializing to memory cannot fail");
    out
}
