//! Log segments: old commits packed into one zstd file, so the log stays small however many
//! versions it has, and every version is still read from it.
//!
//! `_collab/log/<first:020>.<last:020>.segment.jsonl.zst` holds the commits `first..=last`,
//! one per line, each exactly the bytes of its commit file. `gc` packs the commits up to the
//! newest checkpoint (HEAD never needs them: it opens from that checkpoint) and then empties
//! their commit files: the empty file keeps the version's name taken, so a writer's
//! put-if-absent still fails on it and HEAD is still found by probing names, and a reader
//! that finds a commit file empty reads the commit from the segment instead. At most one
//! segment is kept: each `gc` writes the next one over `1..=newest checkpoint` (the old
//! segment's lines and the newly packed files) and removes the ones it covers. Version 0 is
//! never packed (it says the dataset has a log).
//!
//! Crash safety: the segment is written (atomically, fsynced) before any commit file is
//! emptied, and older segments are removed only after; a crash anywhere leaves every commit
//! either in its file or in a segment (or both: the same bytes). `gc` runs it under
//! `_collab/pack.lock`, so two at once never remove each other's segment.

use std::path::Path;
use std::sync::{Arc, Mutex};

use bytes::Bytes;
use serde::Serialize;

use super::log::{commit_path, LOG_DIR};
use super::store::Store;
use crate::error::{CurateError, Result};

const SUFFIX: &str = ".segment.jsonl.zst";
/// zstd level: fast to write, ~6x smaller than the commits it packs.
const LEVEL: i32 = 9;
pub(crate) const PACK_LOCK: &str = "_collab/pack.lock";

/// The segment of commits `first..=last`.
pub fn segment_path(first: u64, last: u64) -> String {
    format!("{LOG_DIR}/{first:020}.{last:020}{SUFFIX}")
}

/// `(first, last)` of a segment's file name.
pub(crate) fn parse_name(name: &str) -> Option<(u64, u64)> {
    let stem = name.strip_suffix(SUFFIX)?;
    let (a, b) = stem.split_once('.')?;
    Some((a.parse().ok()?, b.parse().ok()?))
}

/// The segments in the log, by `(first, last, path)`.
pub(crate) fn list(root: &Path) -> Vec<(u64, u64, String)> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(root.join(LOG_DIR)) {
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some((a, b)) = parse_name(&name) {
                out.push((a, b, format!("{LOG_DIR}/{name}")));
            }
        }
    }
    out.sort();
    out
}

/// One segment, decompressed: line `i` is commit `first + i`.
#[derive(Debug)]
pub(crate) struct Segment {
    pub first: u64,
    pub last: u64,
    lines: Vec<Bytes>,
}

impl Segment {
    pub(crate) fn load(store: &Store, rel: &str) -> Result<Option<Segment>> {
        let name = rel.rsplit('/').next().unwrap_or(rel);
        let (first, last) =
            parse_name(name).ok_or_else(|| CurateError::log(rel, "not a segment name"))?;
        let Some(packed) = store.get(rel)? else {
            return Ok(None);
        };
        let raw = zstd::decode_all(&packed[..])
            .map_err(|e| CurateError::log(rel, format!("not a zstd segment: {e}")))?;
        let raw = Bytes::from(raw);
        let mut lines = Vec::with_capacity((last + 1 - first) as usize);
        let mut at = 0;
        while at < raw.len() {
            let end = raw[at..]
                .iter()
                .position(|b| *b == b'\n')
                .map_or(raw.len(), |p| at + p);
            lines.push(raw.slice(at..end));
            at = end + 1;
        }
        if first == 0 || last < first || lines.len() as u64 != last - first + 1 {
            return Err(CurateError::log(
                rel,
                format!(
                    "holds {} commits, its name says {first}..={last}",
                    lines.len()
                ),
            ));
        }
        Ok(Some(Segment { first, last, lines }))
    }

    pub(crate) fn get(&self, version: u64) -> Option<Bytes> {
        (self.first..=self.last)
            .contains(&version)
            .then(|| self.lines[(version - self.first) as usize].clone())
    }
}

/// The segments a log has read (shared by the clones of a `Log`).
#[derive(Debug, Default, Clone)]
pub(crate) struct Cache(Arc<Mutex<Vec<Arc<Segment>>>>);

impl Cache {
    /// Commit `version`'s bytes from a segment (its commit file is empty: packed).
    pub(crate) fn commit(&self, store: &Store, version: u64) -> Result<Bytes> {
        let mut held = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(b) = held.iter().find_map(|s| s.get(version)) {
            return Ok(b);
        }
        // The widest segment holding it (after a crashed gc an older one may remain); twice,
        // in case a gc removed the one listed after writing a wider one.
        for _ in 0..2 {
            let mut found: Vec<(u64, u64, String)> = list(store.root())
                .into_iter()
                .filter(|(a, b, _)| (*a..=*b).contains(&version))
                .collect();
            found.sort_by_key(|(a, b, _)| std::cmp::Reverse(b - a));
            for (_, _, rel) in found {
                if let Some(s) = Segment::load(store, &rel)? {
                    let b = s.get(version).expect("the segment covers it");
                    held.push(Arc::new(s));
                    return Ok(b);
                }
            }
        }
        Err(CurateError::log(
            commit_path(version),
            "is empty (packed into a segment by gc), but no segment in the log holds it",
        ))
    }

    /// Forgets what was read (after packing changed the segments).
    pub(crate) fn clear(&self) {
        self.0.lock().unwrap_or_else(|e| e.into_inner()).clear();
    }
}

/// What packing did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct PackReport {
    /// The segment written (None: nothing new to pack).
    pub segment: Option<String>,
    /// The versions it holds.
    pub first: u64,
    pub last: u64,
    /// Commit files emptied now (their commits are in the segment).
    pub commits_packed: u64,
    /// Bytes of those commit files, and of the segment.
    pub commit_bytes: u64,
    pub segment_bytes: u64,
    /// Older segments it replaces, removed.
    pub segments_removed: Vec<String>,
}

/// Packs commits `1..=upto` into one segment (see the module). `dry_run`: only says what it
/// would pack. The caller holds [`PACK_LOCK`].
pub(crate) fn pack(log: &super::Log, upto: u64, dry_run: bool) -> Result<PackReport> {
    let store = log.store();
    let existing = list(store.root());
    // What is packed already: the widest segment from version 1.
    let packed_to = existing
        .iter()
        .filter(|(a, _, _)| *a == 1)
        .map(|(_, b, _)| *b)
        .max()
        .unwrap_or(0);
    let mut report = PackReport {
        segment: None,
        first: 1,
        last: packed_to,
        commits_packed: 0,
        commit_bytes: 0,
        segment_bytes: 0,
        segments_removed: Vec::new(),
    };
    // Never less than is packed already.
    let upto = upto.max(packed_to);
    if upto == 0 {
        return Ok(report);
    }
    let mut body: Vec<u8> = Vec::new();
    // Commit files still holding their commit (a crashed gc may have left some inside the
    // packed range: the segment holds the same bytes, they are emptied again).
    let mut newly: Vec<u64> = Vec::new();
    for v in 1..=upto {
        let rel = commit_path(v);
        let bytes = match store.get(&rel)? {
            Some(b) if !b.is_empty() => {
                newly.push(v);
                report.commit_bytes += b.len() as u64;
                b
            }
            Some(_) => log.segments().commit(store, v)?,
            None => return Err(CurateError::log(&rel, "missing from the log")),
        };
        // Exactly the commit of this version, on one line.
        let c: super::commit::Commit<serde::de::IgnoredAny> = serde_json::from_slice(&bytes)
            .map_err(|e| CurateError::log(&rel, format!("not a valid commit: {e}")))?;
        if c.version != v || bytes.contains(&b'\n') {
            return Err(CurateError::log(
                &rel,
                format!("holds version {}, expected {v} on one line", c.version),
            ));
        }
        body.extend_from_slice(&bytes);
        body.push(b'\n');
    }
    let rel = segment_path(1, upto);
    report.segment = Some(rel.clone());
    report.last = upto;
    report.commits_packed = newly.len() as u64;
    // Segments the new one covers (after a crashed gc, also with nothing new to pack).
    report.segments_removed = existing
        .iter()
        .filter(|(a, b, r)| *a >= 1 && *b <= upto && *r != rel)
        .map(|(_, _, r)| r.clone())
        .collect();
    if dry_run {
        return Ok(report);
    }
    if !newly.is_empty() {
        let packed = zstd::encode_all(&body[..], LEVEL)
            .map_err(|e| CurateError::log(&rel, format!("zstd: {e}")))?;
        report.segment_bytes = packed.len() as u64;
        store.put(&rel, packed)?;
        // Only now may the commits' own files be emptied.
        for v in &newly {
            store.put(&commit_path(*v), Vec::new())?;
        }
    } else {
        report.segment_bytes = store.size(&rel)?.unwrap_or(0);
    }
    for old in &report.segments_removed {
        let p = store.root().join(old);
        if let Err(e) = std::fs::remove_file(&p) {
            if e.kind() != std::io::ErrorKind::NotFound {
                return Err(CurateError::io(&p, "remove", e));
            }
        }
    }
    log.segments().clear();
    Ok(report)
}
