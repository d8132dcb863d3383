//! Quarantine: where rejected recordings go, each with a machine-readable reason beside it.
//!
//! A quarantine is a folder (by default `<dataset>/_collab/quarantine/`: LeRobot reads only
//! `meta/`, `data/` and `videos/`, so it never sees it) holding, per rejected recording, the
//! recording under a name unique in the folder and `<name>.reason.json` (a [`Reason`]).
//!
//! Why the order of operations: [`Quarantine::admit`] first creates the reason file with
//! create-new semantics, which reserves the name against concurrent ingests (an earlier entry
//! of the same name is never overwritten: the next free `stem.N.ext` is taken), and only then
//! moves the recording in (see [`fsmove`]). A crash in between leaves a reason whose file is
//! missing and the recording still where it was, never a lost recording. [`Quarantine::release`]
//! deletes the file before its reason for the same reason: what is left is always visible.

mod fsmove;

use crate::error::IngestError;
use serde::{Deserialize, Serialize};
use std::fs::{self, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// Where a dataset keeps its quarantine, relative to the dataset root.
pub const DEFAULT_DIR: &str = "_collab/quarantine";
/// A reason file is the quarantined name plus this suffix.
pub const REASON_SUFFIX: &str = ".reason.json";
/// `format` of every reason file written by this version.
pub const REASON_FORMAT: &str = "collab.quarantine.v1";

/// Why a recording is in quarantine: the reason file's contents.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Reason {
    /// [`REASON_FORMAT`].
    pub format: String,
    /// The recording's name in the quarantine folder.
    pub name: String,
    /// Where it was found (absolute, links not resolved).
    pub original_path: PathBuf,
    /// Its file name there.
    pub file_name: String,
    /// Bytes; `None` for a folder.
    pub size: Option<u64>,
    /// BLAKE3 of the bytes (hex); `None` for a folder.
    pub blake3: Option<String>,
    /// [`IngestError::kind`].
    pub kind: String,
    /// The whole error message, as `collab-data ingest` printed it.
    pub message: String,
    /// The message without its location prefix (for one-line summaries).
    pub detail: String,
    pub channel: Option<String>,
    pub episode: Option<String>,
    pub step: Option<u64>,
    /// The field (an imported file's mapped field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// When it was first quarantined (RFC 3339 UTC).
    pub quarantined_at: String,
    /// When it was last read and rejected (first quarantine, or the last failed retry).
    pub checked_at: String,
    /// How many times it has been read and rejected.
    pub checks: u32,
    /// The program that judged it last, e.g. `collab-data 0.1.0`.
    pub tool: String,
}

impl Reason {
    /// A reason quarantined now, not judged yet: no size or hash, no verdict (`set_verdict`
    /// gives one).
    fn unjudged(name: String, original_path: PathBuf, file_name: String) -> Reason {
        Reason {
            format: REASON_FORMAT.into(),
            name,
            original_path,
            file_name,
            size: None,
            blake3: None,
            kind: String::new(),
            message: String::new(),
            detail: String::new(),
            channel: None,
            episode: None,
            step: None,
            field: None,
            quarantined_at: crate::writer::now_rfc3339(),
            checked_at: String::new(),
            checks: 0,
            tool: String::new(),
        }
    }

    /// Writes the verdict of `err` (kind, message, location, when, by whom) into `self`.
    fn set_verdict(&mut self, err: &IngestError, tool: &str) {
        let message = err.to_string();
        let prefix = format!("{}: ", err.location());
        self.detail = message
            .strip_prefix(&prefix)
            .unwrap_or(&message)
            .to_string();
        self.message = message;
        self.kind = err.kind().to_string();
        self.channel = err.channel().map(str::to_string);
        self.episode = err.episode_uid().map(str::to_string);
        self.step = err.step();
        self.field = err.location().field.clone();
        self.checked_at = crate::writer::now_rfc3339();
        self.checks += 1;
        self.tool = tool.to_string();
    }
}

/// One entry of a quarantine folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Entry {
    pub name: String,
    /// The parsed reason file, or why there is none (missing, unreadable, not JSON).
    pub reason: Result<Reason, String>,
    /// Whether the quarantined file (or folder) itself is there.
    pub present: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum QuarantineError {
    #[error("{}: {op}: {source}", path.display())]
    Io {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: io::Error,
    },
    /// Only regular files and folders are moved (never a link, a device, a pipe...).
    #[error("{}: left in place: {what}", path.display())]
    NotMovable { path: PathBuf, what: String },
    #[error("{}: no quarantined recording named {name:?}", dir.display())]
    NotFound { dir: PathBuf, name: String },
    #[error("{name:?} is not a quarantine entry name (expected a plain file name)")]
    BadName { name: String },
}

fn io_err(path: &Path, op: &'static str) -> impl FnOnce(io::Error) -> QuarantineError {
    let path = path.to_path_buf();
    move |source| QuarantineError::Io { path, op, source }
}

/// Size and BLAKE3 (hex) of a file's bytes, as a reason file records them (so a quarantined
/// file can be checked against its reason).
pub use crate::fsio::file_digest;

/// A quarantine folder.
#[derive(Debug, Clone)]
pub struct Quarantine {
    dir: PathBuf,
}

impl Quarantine {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Quarantine { dir: dir.into() }
    }

    /// The dataset's own quarantine, `<root>/_collab/quarantine`.
    pub fn of_dataset(root: &Path) -> Self {
        Quarantine::new(root.join(DEFAULT_DIR))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Where the entry `name` keeps its recording.
    pub fn path_of(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn reason_path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}{REASON_SUFFIX}"))
    }

    /// Whether an error means the recording itself is bad. `io` errors are not (the file may
    /// be missing or unreadable for reasons that pass), nor are `write` errors (writer only).
    pub fn applies_to(err: &IngestError) -> bool {
        !matches!(err.kind(), "io" | "write")
    }

    /// Moves the recording at `path`, rejected with `err`, into the quarantine and writes its
    /// reason file; returns the reason. A recording already in this quarantine stays where it
    /// is and gets the new verdict.
    pub fn admit(
        &self,
        path: &Path,
        err: &IngestError,
        tool: &str,
    ) -> Result<Reason, QuarantineError> {
        self.admit_with(path, err, tool, true)
    }

    fn admit_with(
        &self,
        path: &Path,
        err: &IngestError,
        tool: &str,
        allow_rename: bool,
    ) -> Result<Reason, QuarantineError> {
        let meta = fs::symlink_metadata(path).map_err(io_err(path, "inspect"))?;
        let ty = meta.file_type();
        if !(ty.is_file() || ty.is_dir()) {
            let what = if ty.is_symlink() {
                "a symbolic link"
            } else {
                "not a regular file or folder"
            };
            return Err(QuarantineError::NotMovable {
                path: path.into(),
                what: format!("{what}; quarantine moves only files and folders"),
            });
        }
        fs::create_dir_all(&self.dir).map_err(io_err(&self.dir, "create folder"))?;
        if let Some(name) = self.name_of(path) {
            return self.recheck(&name, err, tool);
        }
        let original = std::path::absolute(path).map_err(io_err(path, "resolve"))?;
        if self.dir_is_inside(&original)? {
            return Err(QuarantineError::NotMovable {
                path: path.into(),
                what: "the quarantine folder is inside it".into(),
            });
        }
        let file_name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recording".into());
        let hashed = if ty.is_file() {
            Some(fsmove::hash_file(path).map_err(io_err(path, "read"))?)
        } else {
            None
        };
        let mut reason = Reason {
            size: hashed.map(|(s, _)| s),
            blake3: hashed.map(|(_, h)| h.to_hex().to_string()),
            // Named once a free name is found below.
            ..Reason::unjudged(String::new(), original, file_name.clone())
        };
        reason.set_verdict(err, tool);
        for n in 0u32.. {
            let name = numbered(&file_name, n);
            let dst = self.path_of(&name);
            if fs::symlink_metadata(&dst).is_ok() {
                continue;
            }
            reason.name = name.clone();
            let reason_path = self.reason_path(&name);
            match write_new_json(&reason_path, &reason) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(io_err(&reason_path, "create")(e)),
            }
            match fsmove::move_path(path, &dst, hashed.as_ref().map(|(_, h)| h), allow_rename) {
                Ok(()) => return Ok(reason),
                Err(e) => {
                    let _ = fs::remove_file(&reason_path);
                    if e.kind() == io::ErrorKind::AlreadyExists {
                        continue;
                    }
                    return Err(io_err(path, "move into quarantine")(e));
                }
            }
        }
        unreachable!("u32 names run out before a folder fills")
    }

    /// Records a new rejection of the entry `name` (e.g. a failed retry): the new verdict,
    /// and the file's current size and hash (it may have been edited in place).
    pub fn recheck(
        &self,
        name: &str,
        err: &IngestError,
        tool: &str,
    ) -> Result<Reason, QuarantineError> {
        let entry = self.entry(name)?;
        let path = self.path_of(name);
        let mut reason = match entry.reason {
            Ok(r) => r,
            // No usable reason file (dropped in by hand, or damaged): start one.
            Err(_) => Reason::unjudged(name.into(), path.clone(), name.into()),
        };
        if fs::metadata(&path).is_ok_and(|m| m.is_file()) {
            let (size, hash) = fsmove::hash_file(&path).map_err(io_err(&path, "read"))?;
            reason.size = Some(size);
            reason.blake3 = Some(hash.to_hex().to_string());
        }
        reason.set_verdict(err, tool);
        let reason_path = self.reason_path(name);
        replace_json(&reason_path, &reason).map_err(io_err(&reason_path, "write"))?;
        Ok(reason)
    }

    /// Removes the entry `name` (its recording, then its reason file), e.g. once it has been
    /// ingested after all.
    pub fn release(&self, name: &str) -> Result<(), QuarantineError> {
        check_name(name)?;
        self.remove_durably(&self.path_of(name), fsmove::remove_tree)?;
        self.remove_durably(&self.reason_path(name), |p| fs::remove_file(p))
    }

    /// `remove(path)`, made durable. Already gone is fine: an entry may lack either half (a
    /// reason without its file, a file dropped in by hand, a release cut short).
    fn remove_durably(
        &self,
        path: &Path,
        remove: impl FnOnce(&Path) -> io::Result<()>,
    ) -> Result<(), QuarantineError> {
        match remove(path) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_err(path, "remove")(e)),
        }
        fsmove::sync_dir(&self.dir);
        Ok(())
    }

    /// The entry `name`.
    pub fn entry(&self, name: &str) -> Result<Entry, QuarantineError> {
        check_name(name)?;
        let present = fs::symlink_metadata(self.path_of(name)).is_ok();
        let reason_path = self.reason_path(name);
        if !present && fs::symlink_metadata(&reason_path).is_err() {
            return Err(QuarantineError::NotFound {
                dir: self.dir.clone(),
                name: name.into(),
            });
        }
        Ok(Entry {
            name: name.into(),
            reason: read_reason(&reason_path),
            present,
        })
    }

    /// Every entry, oldest first. A missing folder is an empty quarantine. Hidden names
    /// (temporary files of a move or an update) are skipped.
    pub fn entries(&self) -> Result<Vec<Entry>, QuarantineError> {
        let rd = match fs::read_dir(&self.dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io_err(&self.dir, "list")(e)),
        };
        let mut names = std::collections::BTreeSet::new();
        for item in rd {
            let item = item.map_err(io_err(&self.dir, "list"))?;
            let name = item.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue;
            }
            names.insert(match name.strip_suffix(REASON_SUFFIX) {
                Some(stem) if !stem.is_empty() => stem.to_string(),
                _ => name,
            });
        }
        let mut out = names
            .into_iter()
            .map(|n| self.entry(&n))
            .collect::<Result<Vec<_>, _>>()?;
        out.sort_by(|a, b| {
            let when = |e: &Entry| e.reason.as_ref().map(|r| r.quarantined_at.clone()).ok();
            when(a).cmp(&when(b)).then_with(|| a.name.cmp(&b.name))
        });
        Ok(out)
    }

    /// The entry name of `path` when `path` is directly in this quarantine folder.
    pub fn name_of(&self, path: &Path) -> Option<String> {
        let dir = self.dir.canonicalize().ok()?;
        let parent = fsmove::parent(path).canonicalize().ok()?;
        let name = path.file_name()?.to_string_lossy().into_owned();
        (parent == dir && check_name(&name).is_ok()).then_some(name)
    }

    /// Whether the quarantine folder lies inside `path` (a folder can't be moved into itself).
    fn dir_is_inside(&self, path: &Path) -> Result<bool, QuarantineError> {
        let dir = self
            .dir
            .canonicalize()
            .map_err(io_err(&self.dir, "resolve"))?;
        Ok(path.canonicalize().is_ok_and(|p| dir.starts_with(p)))
    }
}

/// `name` itself for `n == 0`, else `stem.N.ext` (`bad.mcap` -> `bad.1.mcap`).
fn numbered(name: &str, n: u32) -> String {
    if n == 0 {
        return name.to_string();
    }
    match name.rfind('.') {
        Some(i) if i > 0 => format!("{}.{n}{}", &name[..i], &name[i..]),
        _ => format!("{name}.{n}"),
    }
}

/// Entry names are plain file names: never a path that could reach outside the folder.
fn check_name(name: &str) -> Result<(), QuarantineError> {
    let plain = !name.is_empty()
        && !name.starts_with('.')
        && !name.contains(['/', '\\', '\0'])
        && !name.ends_with(REASON_SUFFIX);
    if plain {
        Ok(())
    } else {
        Err(QuarantineError::BadName { name: name.into() })
    }
}

fn read_reason(path: &Path) -> Result<Reason, String> {
    let text = fs::read_to_string(path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => "no reason file".to_string(),
        _ => format!("reason file unreadable: {e}"),
    })?;
    serde_json::from_str(&text).map_err(|e| format!("reason file is not valid: {e}"))
}

fn to_json(reason: &Reason) -> Vec<u8> {
    let mut out = serde_json::to_vec_pretty(reason).expect("a Reason serializes");
    out.push(b'\n');
    out
}

/// Creates `path` (failing if it exists), writes the reason and fsyncs it.
fn write_new_json(path: &Path, reason: &Reason) -> io::Result<()> {
    let mut f = OpenOptions::new().write(true).create_new(true).open(path)?;
    let result = f.write_all(&to_json(reason)).and_then(|()| f.sync_all());
    if result.is_err() {
        let _ = fs::remove_file(path);
    }
    result?;
    fsmove::sync_dir(fsmove::parent(path));
    Ok(())
}

/// Replaces `path` atomically (temporary sibling + rename).
fn replace_json(path: &Path, reason: &Reason) -> io::Result<()> {
    let tmp = fsmove::temp_sibling(path);
    let result = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(&to_json(reason))?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result?;
    fsmove::sync_dir(fsmove::parent(path));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Location;

    fn err(file: &Path) -> IngestError {
        IngestError::NonFinite {
            at: Box::new(
                Location::file(file)
                    .with_channel("/collab/step")
                    .with_episode("e1")
                    .with_step(3),
            ),
            field: "action[1]".into(),
            value: f64::NAN,
        }
    }

    #[test]
    fn names_are_numbered_before_the_extension() {
        assert_eq!(numbered("bad.mcap", 0), "bad.mcap");
        assert_eq!(numbered("bad.mcap", 2), "bad.2.mcap");
        assert_eq!(numbered("a.b.mcap", 1), "a.b.1.mcap");
        assert_eq!(numbered("noext", 1), "noext.1");
        assert_eq!(numbered(".hidden", 1), ".hidden.1");
    }

    #[test]
    fn names_that_leave_the_folder_are_refused() {
        for bad in ["", "..", "../x", "a/b", ".x", "a.mcap.reason.json", "a\\b"] {
            assert!(check_name(bad).is_err(), "{bad:?}");
        }
        assert!(check_name("bad.1.mcap").is_ok());
    }

    #[test]
    fn admit_never_overwrites_and_release_removes_both_files() {
        let dir = tempfile::tempdir().unwrap();
        let q = Quarantine::new(dir.path().join("q"));
        let src = dir.path().join("bad.mcap");
        for (i, bytes) in [b"first".as_slice(), b"second"].iter().enumerate() {
            fs::write(&src, bytes).unwrap();
            // The second one goes through the copy path, as across file systems.
            let r = q.admit_with(&src, &err(&src), "test 1", i == 0).unwrap();
            assert_eq!(r.name, if i == 0 { "bad.mcap" } else { "bad.1.mcap" });
            assert_eq!(
                r.blake3.as_deref(),
                Some(blake3::hash(bytes).to_hex().as_str())
            );
            assert_eq!(r.size, Some(bytes.len() as u64));
            assert_eq!((r.kind.as_str(), r.step), ("non_finite", Some(3)));
            assert_eq!(r.detail, "action[1] is NaN");
            assert!(!src.exists());
        }
        assert_eq!(fs::read(q.path_of("bad.mcap")).unwrap(), b"first");
        assert_eq!(fs::read(q.path_of("bad.1.mcap")).unwrap(), b"second");
        let entries = q.entries().unwrap();
        assert_eq!(entries.len(), 2);
        assert!(entries.iter().all(|e| e.present && e.reason.is_ok()));

        // Admitting a file that is already in the quarantine only updates its reason.
        let inside = q.path_of("bad.mcap");
        let r = q.admit(&inside, &err(&inside), "test 2").unwrap();
        assert_eq!((r.checks, r.tool.as_str()), (2, "test 2"));
        assert!(inside.exists());

        q.release("bad.mcap").unwrap();
        assert!(matches!(
            q.entry("bad.mcap"),
            Err(QuarantineError::NotFound { .. })
        ));
        assert_eq!(q.entries().unwrap().len(), 1);
    }

    #[test]
    fn a_file_without_a_reason_is_listed_and_recheck_gives_it_one() {
        let dir = tempfile::tempdir().unwrap();
        let q = Quarantine::new(dir.path());
        fs::write(dir.path().join("dropped.mcap"), b"x").unwrap();
        let e = q.entry("dropped.mcap").unwrap();
        assert_eq!(e.reason, Err("no reason file".to_string()));
        let r = q
            .recheck("dropped.mcap", &err(&q.path_of("dropped.mcap")), "t")
            .unwrap();
        assert_eq!((r.checks, r.size), (1, Some(1)));
        assert!(q.entry("dropped.mcap").unwrap().reason.is_ok());
    }

    #[cfg(unix)]
    #[test]
    fn links_and_devices_are_left_in_place() {
        let dir = tempfile::tempdir().unwrap();
        let q = Quarantine::new(dir.path().join("q"));
        let link = dir.path().join("link.mcap");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        let e = q.admit(&link, &err(&link), "t").unwrap_err();
        assert!(matches!(e, QuarantineError::NotMovable { .. }), "{e}");
        let dev = Path::new("/dev/null");
        assert!(q.admit(dev, &err(dev), "t").is_err());
        assert!(link.exists() && dev.exists());
        assert!(q.entries().unwrap().is_empty());
    }
}
