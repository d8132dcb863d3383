//! File-system helpers both crates use (curate builds on them): hashing a file, hidden
//! temporary siblings, making renames and links durable.

use std::fs::File;
use std::io::{self, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Size and BLAKE3 of a file's bytes (read in 1 MiB blocks).
pub fn hash_file(path: &Path) -> io::Result<(u64, blake3::Hash)> {
    let mut hasher = blake3::Hasher::new();
    let mut file = File::open(path)?;
    let mut buf = vec![0u8; 1 << 20];
    let mut size = 0u64;
    loop {
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        hasher.update(&buf[..n]);
        size += n as u64;
    }
    Ok((size, hasher.finalize()))
}

/// Size and BLAKE3 (hex) of a file's bytes, as commit logs and reason files record them.
pub fn file_digest(path: &Path) -> io::Result<(u64, String)> {
    let (size, hash) = hash_file(path)?;
    Ok((size, hash.to_hex().to_string()))
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A temporary sibling of `path` for an atomic replace or publish: hidden, unique to this
/// process and call, and not ending in `.parquet`/`.json`/`.mcap`, so globs never see it.
pub fn temp_sibling(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    path.with_file_name(format!(".{name}.tmp-{}-{n}", std::process::id()))
}

/// Best effort: makes a rename, link or removal in `dir` durable (not every file system can).
pub fn sync_dir(dir: &Path) {
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// [`sync_dir`] on every folder under `root` and on `root`: a tree of new links is durable.
pub fn sync_tree(root: &Path) {
    if let Ok(rd) = std::fs::read_dir(root) {
        for e in rd.flatten() {
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                sync_tree(&e.path());
            }
        }
    }
    sync_dir(root);
}

/// The folder holding `path` (`.` for a bare name).
pub fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}
