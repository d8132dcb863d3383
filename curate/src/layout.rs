//! Where a dataset's files are, and how a new version becomes visible in one step.
//!
//! A dataset that users name `datasets/mt10` is two entries side by side:
//!
//! - `datasets/mt10.collab/`, the **store**: `_collab/log/` (the commits), `_collab/staging/`,
//!   `_collab/trees/`, `_collab/quarantine/`, and every committed immutable file once, at its
//!   LeRobot path (`data/…`, `meta/episodes/…`, `videos/…`).
//! - `datasets/mt10`, the **live link**: a symlink to one version's **tree**,
//!   `mt10.collab/_collab/trees/<version>.<id>/`, which holds hard links to exactly that
//!   version's files and that version's `meta/` files. Nothing else: no symlink back into
//!   the store, so tools that walk or copy the live path (`cp -r`, `shutil.copytree`, a hub
//!   upload) see a plain LeRobot root and never loop.
//!
//! LeRobot opens `datasets/mt10` as a plain root. A new version is published by building its
//! tree beside the others and switching the link with one `rename(2)`: a reader of the live
//! path sees one version or the next, never a mix, whenever a writer dies. Readers that already
//! opened files keep reading the old tree (trees are pruned only after a grace period).
//!
//! Two older shapes are read as they are and moved to this one by their first append:
//! [`LayoutKind::InPlace`] (a dataset whose log sits inside the folder LeRobot opens) and
//! [`LayoutKind::Plain`] (a LeRobot root with no log, e.g. written by LeRobot itself).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

use crate::error::{CurateError, Result};
use crate::fsio;
use crate::versions::log::commit_path;

/// The store of `NAME` is the sibling folder `NAME.collab`.
pub const STORE_SUFFIX: &str = ".collab";
/// Version trees, relative to the store.
pub const TREES_DIR: &str = "_collab/trees";
/// Files moved aside by `repair` (never deleted by us), relative to the store.
pub const LOST_FOUND_DIR: &str = "_collab/lost+found";

/// Trees older than the newest few are removed once they are this old (a reader that resolved
/// the link just before a switch has this long to open its files).
const TREE_GRACE: Duration = Duration::from_secs(600);
/// How many of the newest trees are always kept.
const TREES_KEPT: usize = 3;

/// What shape a dataset path has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayoutKind {
    /// A live link and its store (what every writer leaves).
    Linked,
    /// A folder holding its own `_collab/log/` (datasets versioned before trees existed).
    InPlace,
    /// A LeRobot root without a log.
    Plain,
    /// Nothing at the path, and no store beside it.
    Missing,
}

/// A dataset path resolved: the path users open, and the store behind it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// The path LeRobot opens (a symlink for `Linked`).
    pub live: PathBuf,
    /// Where the log, staging and the immutable files are (`live` itself for `InPlace` and
    /// `Plain`).
    pub store: PathBuf,
    pub kind: LayoutKind,
}

fn store_of(live: &Path) -> Result<PathBuf> {
    let name = live.file_name().ok_or_else(|| {
        CurateError::not_found(live, "dataset", "a dataset path must name a folder")
    })?;
    Ok(live.with_file_name(format!("{}{STORE_SUFFIX}", name.to_string_lossy())))
}

impl Layout {
    /// Resolves `path` (the live path, or the store `NAME.collab` itself). Reads only.
    pub fn resolve(path: impl AsRef<Path>) -> Result<Layout> {
        let path = clean(path.as_ref());
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(base) = name.strip_suffix(STORE_SUFFIX) {
            if !base.is_empty() && path.join("_collab").is_dir() {
                return Ok(Layout {
                    live: path.with_file_name(base),
                    store: path,
                    kind: LayoutKind::Linked,
                });
            }
        }
        let store = store_of(&path)?;
        if store.join("_collab").is_dir() {
            return Ok(Layout {
                live: path,
                store,
                kind: LayoutKind::Linked,
            });
        }
        let kind = if std::fs::metadata(&path).is_err() {
            LayoutKind::Missing
        } else if path.join(commit_path(0)).exists() {
            LayoutKind::InPlace
        } else {
            LayoutKind::Plain
        };
        Ok(Layout {
            store: path.clone(),
            live: path,
            kind,
        })
    }

    /// The layout a new dataset at `live` gets.
    pub(crate) fn linked(live: &Path) -> Result<Layout> {
        let live = clean(live);
        Ok(Layout {
            store: store_of(&live)?,
            live,
            kind: LayoutKind::Linked,
        })
    }

    /// Whether the dataset has a log.
    pub fn versioned(&self) -> bool {
        matches!(self.kind, LayoutKind::Linked | LayoutKind::InPlace)
    }

    /// The version the live path shows, from the link's target (Linked only).
    pub fn live_version(&self) -> Option<u64> {
        self.live_tree().and_then(|t| tree_version(&t))
    }

    /// The tree the live link points at, relative to the store (Linked only).
    pub fn live_tree(&self) -> Option<String> {
        if self.kind != LayoutKind::Linked {
            return None;
        }
        let target = std::fs::read_link(&self.live).ok()?;
        let name = target.file_name()?.to_string_lossy().into_owned();
        Some(format!("{TREES_DIR}/{name}"))
    }

    /// Where rejected recordings go by default (`<store>/_collab/quarantine`).
    pub fn quarantine_dir(&self) -> PathBuf {
        self.store.join("_collab").join("quarantine")
    }

    /// The command that repairs this dataset, for error messages.
    pub fn repair_command(&self) -> String {
        format!("collab-data repair {}", self.live.display())
    }
}

/// `a/b/` and `a/./b` as `a/b`, so sibling names come out right.
fn clean(p: &Path) -> PathBuf {
    p.components().collect()
}

/// The version a tree's folder name says (`<version>.<id>`).
pub(crate) fn tree_version(tree: &str) -> Option<u64> {
    let name = tree.rsplit('/').next()?;
    name.split('.').next()?.parse().ok()
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// A name no other tree (or temporary link) has: time, process and a counter.
fn unique() -> String {
    let t = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros();
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    format!("{t:x}{:x}{n:x}", std::process::id())
}

/// Builds a tree for one version: `fill` writes its files into the (temporary) folder it is
/// given; the folder is then renamed into `_collab/trees/` under a fresh name, returned
/// relative to the store. A failed or killed build leaves only a hidden temporary folder.
pub(crate) fn build_tree(
    store: &Path,
    version: u64,
    fill: impl FnOnce(&Path) -> Result<()>,
) -> Result<String> {
    let trees = store.join(TREES_DIR);
    std::fs::create_dir_all(&trees).map_err(|e| CurateError::io(&trees, "create directory", e))?;
    let id = unique();
    let tmp = trees.join(format!(".tmp-{version:020}.{id}"));
    let rel = format!("{TREES_DIR}/{version:020}.{id}");
    std::fs::create_dir(&tmp).map_err(|e| CurateError::io(&tmp, "create directory", e))?;
    let built = fill(&tmp).and_then(|()| {
        fsio::sync_tree(&tmp);
        std::fs::rename(&tmp, store.join(&rel))
            .map_err(|e| CurateError::io(store.join(&rel), "rename", e))
    });
    match built {
        Ok(()) => {
            fsio::sync_dir(&trees);
            Ok(rel)
        }
        Err(e) if e.is_injected_fault() => Err(e),
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

/// Hard-links `rel` from `from_root` into `to_root` (creating folders).
pub(crate) fn link_into(from_root: &Path, to_root: &Path, rel: &str) -> Result<()> {
    let to = to_root.join(rel);
    fsio::create_parent(&to)?;
    std::fs::hard_link(from_root.join(rel), &to)
        .map_err(|e| CurateError::io(from_root.join(rel), "link", e))
}

/// Points the live link at `tree` (relative to the store) with one rename: a new symlink under
/// a temporary name, renamed over the old one.
pub(crate) fn switch_live(layout: &Layout, tree: &str) -> Result<()> {
    let store_name = layout
        .store
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let target = format!("{store_name}/{tree}");
    let name = layout
        .live
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = layout
        .live
        .with_file_name(format!(".{name}.link-{}", unique()));
    #[cfg(unix)]
    std::os::unix::fs::symlink(&target, &tmp).map_err(|e| CurateError::io(&tmp, "symlink", e))?;
    if let Err(e) = std::fs::rename(&tmp, &layout.live) {
        let _ = std::fs::remove_file(&tmp);
        return Err(CurateError::io(&layout.live, "switch the live link", e));
    }
    if let Some(parent) = layout.live.parent() {
        fsio::sync_dir(if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        });
    }
    Ok(())
}

/// Removes trees no reader should still be on: all but the newest [`TREES_KEPT`] and the live
/// one, once older than [`TREE_GRACE`]; and temporary trees of interrupted builds as old.
/// Returns what it removed (relative to the store). `grace` overrides the default.
pub(crate) fn prune_trees(
    store: &Path,
    live: Option<&str>,
    grace: Option<Duration>,
) -> Vec<String> {
    let grace = grace.unwrap_or(TREE_GRACE);
    let trees = store.join(TREES_DIR);
    let Ok(rd) = std::fs::read_dir(&trees) else {
        return Vec::new();
    };
    let mut names: Vec<String> = rd
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let finished: Vec<&String> = names.iter().filter(|n| !n.starts_with('.')).collect();
    let keep_from = finished.len().saturating_sub(TREES_KEPT);
    let now = SystemTime::now();
    let mut removed = Vec::new();
    for name in &names {
        let rel = format!("{TREES_DIR}/{name}");
        let newest = !name.starts_with('.')
            && finished
                .iter()
                .position(|n| *n == name)
                .is_some_and(|p| p >= keep_from);
        if newest || Some(rel.as_str()) == live {
            continue;
        }
        let path = trees.join(name);
        let age = std::fs::symlink_metadata(&path)
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| now.duration_since(t).ok())
            .unwrap_or_default();
        if age < grace {
            continue;
        }
        if std::fs::remove_dir_all(&path).is_ok() {
            removed.push(rel);
        }
    }
    removed
}
