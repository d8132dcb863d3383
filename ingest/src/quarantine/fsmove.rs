//! Moving a file or folder without ever losing it.
//!
//! `rename` where source and destination share a file system (atomic: the file is in one place
//! or the other); across file systems, copy to a hidden temporary name beside the destination,
//! fsync, check the copy's hash, rename it into place, and only then remove the source. A crash
//! at any point leaves the source intact (plus, at worst, a hidden partial copy).

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::Path;

pub(crate) use crate::fsio::{hash_file, parent, sync_dir, temp_sibling};

/// Moves `src` (a regular file or a folder) to `dst`, which must not exist. `expect` is the
/// hash the source had when it was judged: a cross-device copy that differs (the file changed
/// meanwhile) is abandoned and the source kept. `allow_rename: false` forces the copy path
/// (tests use it; everyone else passes true).
pub(crate) fn move_path(
    src: &Path,
    dst: &Path,
    expect: Option<&blake3::Hash>,
    allow_rename: bool,
) -> io::Result<()> {
    if fs::symlink_metadata(dst).is_ok() {
        return Err(io::Error::new(
            io::ErrorKind::AlreadyExists,
            format!("{} already exists", dst.display()),
        ));
    }
    if allow_rename {
        match fs::rename(src, dst) {
            Ok(()) => {
                sync_dir(parent(dst));
                sync_dir(parent(src));
                return Ok(());
            }
            Err(e) if crosses_devices(&e) => {}
            Err(e) => return Err(e),
        }
    }
    copy_then_remove(src, dst, expect)
}

fn copy_then_remove(src: &Path, dst: &Path, expect: Option<&blake3::Hash>) -> io::Result<()> {
    let name = dst
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    // Hidden, so quarantine listings skip it; the pid keeps two processes apart.
    let tmp = dst.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    let _ = remove_tree(&tmp); // a leftover of an earlier crash of this very pid
    let copied = if fs::symlink_metadata(src)?.is_dir() {
        copy_dir(src, &tmp).map(|()| None)
    } else {
        copy_file(src, &tmp).map(Some)
    };
    let check = match (&copied, expect) {
        (Ok(Some(got)), Some(want)) if got != want => Err(io::Error::other(format!(
            "{} changed while it was being moved (BLAKE3 {} now, {} when it was read)",
            src.display(),
            got.to_hex(),
            want.to_hex()
        ))),
        (Ok(_), _) => Ok(()),
        (Err(e), _) => Err(io::Error::new(e.kind(), e.to_string())),
    };
    if let Err(e) = check.and_then(|()| fs::rename(&tmp, dst)) {
        let _ = remove_tree(&tmp);
        return Err(e);
    }
    sync_dir(parent(dst));
    remove_tree(src)?;
    sync_dir(parent(src));
    Ok(())
}

/// Copies a file to `dst` (created new), fsyncs it, and returns the BLAKE3 of what it copied.
fn copy_file(src: &Path, dst: &Path) -> io::Result<blake3::Hash> {
    let mut from = File::open(src)?;
    let mut to = OpenOptions::new().write(true).create_new(true).open(dst)?;
    let mut hasher = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = match from.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        hasher.update(&buf[..n]);
        to.write_all(&buf[..n])?;
    }
    to.sync_all()?;
    Ok(hasher.finalize())
}

/// Copies a folder tree (files, folders, symbolic links as links); anything else is an error,
/// so the source is then kept.
fn copy_dir(src: &Path, dst: &Path) -> io::Result<()> {
    fs::create_dir(dst)?;
    for entry in fs::read_dir(src)? {
        let entry = entry?;
        let (from, to) = (entry.path(), dst.join(entry.file_name()));
        let ty = entry.file_type()?;
        if ty.is_dir() {
            copy_dir(&from, &to)?;
        } else if ty.is_file() {
            copy_file(&from, &to)?;
        } else if ty.is_symlink() {
            copy_symlink(&from, &to)?;
        } else {
            return Err(io::Error::other(format!(
                "{} is neither a file, a folder nor a link",
                from.display()
            )));
        }
    }
    File::open(dst)?.sync_all().or(Ok(()))
}

#[cfg(unix)]
fn copy_symlink(from: &Path, to: &Path) -> io::Result<()> {
    std::os::unix::fs::symlink(fs::read_link(from)?, to)
}

#[cfg(not(unix))]
fn copy_symlink(from: &Path, _to: &Path) -> io::Result<()> {
    Err(io::Error::other(format!(
        "{}: cannot copy a link here",
        from.display()
    )))
}

/// Removes a file, a link or a whole folder.
pub(crate) fn remove_tree(path: &Path) -> io::Result<()> {
    if fs::symlink_metadata(path)?.is_dir() {
        fs::remove_dir_all(path)
    } else {
        fs::remove_file(path)
    }
}

/// `rename` failed because source and destination are on different file systems.
fn crosses_devices(e: &io::Error) -> bool {
    // EXDEV on Unix, ERROR_NOT_SAME_DEVICE on Windows (ErrorKind::CrossesDevices needs 1.85).
    const CODE: i32 = if cfg!(windows) { 17 } else { 18 };
    e.raw_os_error() == Some(CODE)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copy_path_moves_files_and_folders_and_keeps_the_source_on_a_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("a.mcap");
        fs::write(&src, b"recording bytes").unwrap();
        let (size, hash) = hash_file(&src).unwrap();
        assert_eq!(size, 15);

        // A changed file (hash mismatch) is not moved, and no partial copy is left behind.
        let wrong = blake3::hash(b"other");
        let err = move_path(&src, &dir.path().join("q.mcap"), Some(&wrong), false).unwrap_err();
        assert!(err.to_string().contains("changed while"), "{err}");
        assert!(src.exists());
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);

        move_path(&src, &dir.path().join("q.mcap"), Some(&hash), false).unwrap();
        assert!(!src.exists());
        assert_eq!(
            fs::read(dir.path().join("q.mcap")).unwrap(),
            b"recording bytes"
        );

        // Never onto an existing name.
        fs::write(&src, b"second").unwrap();
        let err = move_path(&src, &dir.path().join("q.mcap"), None, true).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::AlreadyExists);
        assert_eq!(
            fs::read(dir.path().join("q.mcap")).unwrap(),
            b"recording bytes"
        );

        let folder = dir.path().join("session.mcap");
        fs::create_dir_all(folder.join("inner")).unwrap();
        fs::write(folder.join("inner/x"), b"x").unwrap();
        move_path(&folder, &dir.path().join("moved"), None, false).unwrap();
        assert!(!folder.exists());
        assert_eq!(fs::read(dir.path().join("moved/inner/x")).unwrap(), b"x");
    }
}
