//! Creating, opening and appending to a versioned dataset.
//!
//! An append ([`Dataset::append`]) is:
//! 1. [`Dataset::write_files`]: the new immutable files, staged under
//!    `_collab/staging/<txn>/` (invisible: LeRobot only globs `data/` and `meta/episodes/`);
//!    episodes already committed are skipped.
//! 2. [`Dataset::commit`]: version N+1 created put-if-absent in `_collab/log/`. Losing the
//!    race to another writer gives [`CurateError::VersionConflict`]; `append` then throws its
//!    staging away, re-reads the log and stages again on the new HEAD.
//! 3. [`Dataset::refresh_meta`]: the committed files are moved (hard links) into `data/` and
//!    `meta/episodes/`, then `meta/` is rewritten from the log (`versions::repair`).
//!
//! A crash before 2 leaves only staging (removed by `gc`); after 2, the next open finishes 3.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use collab_ingest::Episode;

use crate::error::{CurateError, Result};
use crate::features::{self, Features};
use crate::frames;
use crate::info::{self, DatasetInfo, INFO_PATH, TASKS_PATH};
use crate::layout::{Layout, LayoutKind};
use crate::options::StoreOptions;
use crate::stage::{self, SkippedEpisode, StagedAppend, StatsCache};
use crate::stats::Stats;
use crate::tasks;
use crate::versions::adopt;
use crate::versions::commit::{Commit, Operation, StatsFold};
use crate::versions::compact::{self, CompactOptions, CompactReport};
use crate::versions::consistency;
use crate::versions::fault;
use crate::versions::log::{commit_path, Log};
use crate::versions::meta::CollabMeta;
use crate::versions::repair;
use crate::versions::snapshot::Snapshot;
use crate::versions::store::{Put, Store};

pub use crate::versions::meta::COLLAB_META_PATH;

/// How often an append re-stages after losing the race for a version before giving up.
const MAX_ATTEMPTS: u32 = 64;

/// What a new dataset is: its features, fps and robot type.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub fps: u32,
    pub robot_type: Option<String>,
    pub features: Features,
}

impl DatasetSpec {
    /// The spec of a dataset holding episodes like `ep` (standard + collaboration columns).
    pub fn for_episode(ep: &Episode) -> Result<Self> {
        Ok(DatasetSpec {
            fps: frames::episode_fps(ep)?,
            robot_type: (!ep.meta.robot_type.is_empty()).then(|| ep.meta.robot_type.clone()),
            features: Features::for_episode(&ep.meta),
        })
    }

    /// Checks episodes against a dataset that would have this spec (features, fps, each
    /// episode's own consistency) without writing anything: what [`Dataset::check`] checks,
    /// for a dataset not created yet.
    pub fn check(&self, episodes: &[Episode]) -> Result<()> {
        check_fit(&self.features, self.fps, episodes)?;
        episodes.iter().try_for_each(frames::check_episode)
    }

    fn matches(&self, info: &DatasetInfo) -> bool {
        self.fps == info.fps && self.robot_type == info.robot_type && self.features == info.features
    }
}

/// One appended episode.
#[derive(Debug, Clone, PartialEq)]
pub struct AppendedEpisode {
    pub episode_index: i64,
    pub recording_uid: String,
    pub uid: String,
    pub frames: u64,
    pub data_file: String,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
}

/// What an append did.
#[derive(Debug, Clone, PartialEq)]
pub struct AppendReport {
    /// The version committed (None when every episode was already there).
    pub version: Option<u64>,
    pub episodes: Vec<AppendedEpisode>,
    /// Episodes not added: already committed (same uid and content), or given twice.
    pub skipped: Vec<SkippedEpisode>,
    pub data_files: Vec<String>,
    pub episodes_file: String,
    pub new_tasks: Vec<String>,
    pub frames: u64,
    /// Commit attempts (more than 1: other writers committed first and this one rebased).
    pub attempts: u32,
    /// The dataset's totals after the append (HEAD, which may include other writers' work).
    pub total_episodes: u64,
    pub total_frames: u64,
}

/// A versioned LeRobot v3.0 dataset on the local file system, open for appending.
#[derive(Debug)]
pub struct Dataset {
    layout: Layout,
    /// Where the log and the immutable files are (`layout.store`).
    root: PathBuf,
    opts: StoreOptions,
    log: Log,
    /// The newest version this handle knows (before the log exists: the version 0 it will
    /// commit, `pending_first`).
    snap: Snapshot,
    /// A LeRobot root without a log: version 0 (what it holds), committed by the first append.
    pending_first: Option<Commit>,
    /// stats.json at `snap`, as this process computed it (fresh episode stats keep their
    /// float32 flags, as in LeRobot's writer) or as read from the log.
    stats: Option<Stats>,
    stats_cache: StatsCache,
}

fn dir_entries(root: &Path) -> Result<Vec<String>> {
    match std::fs::read_dir(root) {
        Ok(rd) => Ok(rd
            .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
            .collect()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(CurateError::io(root, "list", e)),
    }
}

fn check_spec(spec: &DatasetSpec) -> Result<()> {
    if spec.fps == 0 {
        return Err(CurateError::format(INFO_PATH, "fps", "must be positive"));
    }
    spec.features.data_schema()?;
    if let Some(k) = spec.features.keys().find(|k| k.contains('/')) {
        return Err(CurateError::format(
            INFO_PATH,
            format!("features.{k}"),
            "LeRobot feature names must not contain '/'",
        ));
    }
    for k in features::DEFAULT_FEATURE_KEYS {
        if !spec.features.contains(k) {
            return Err(CurateError::format(
                INFO_PATH,
                format!("features.{k}"),
                "LeRobot requires this feature",
            ));
        }
    }
    Ok(())
}

/// Moves a dataset whose log (or, for a LeRobot root, whose files) sit in the folder users open
/// to the linked layout: the folder is renamed to its store (one rename), its stale meta/
/// files removed, and the live link created by rolling forward. Between the rename and the
/// link the live path is briefly absent (never a mix); a crash there is finished by the next
/// writer or `repair`. Returns the new layout.
pub(crate) fn migrate(layout: &Layout) -> Result<Layout> {
    let linked = Layout::linked(&layout.live)?;
    if linked.store.exists() {
        return Err(CurateError::AlreadyExists {
            path: linked.store,
            reason: format!(
                "cannot move {} to the versioned layout: this folder is in the way",
                layout.live.display()
            ),
        });
    }
    std::fs::rename(&layout.live, &linked.store)
        .map_err(|e| CurateError::io(&layout.live, "move into its store", e))?;
    for rel in [
        INFO_PATH,
        crate::info::STATS_PATH,
        TASKS_PATH,
        COLLAB_META_PATH,
    ] {
        let _ = std::fs::remove_file(linked.store.join(rel));
    }
    tracing::info!(dataset = %layout.live.display(), store = %linked.store.display(), "moved to the versioned layout");
    Ok(linked)
}

/// The episodes' features and fps against a dataset's.
fn check_fit(features: &Features, fps: u32, episodes: &[Episode]) -> Result<()> {
    for ep in episodes {
        let mut diffs = features.differences(&Features::for_episode(&ep.meta));
        // Datasets written before `recorded_timestamp_s` existed keep their columns: the
        // recorded time is then simply not stored (columns follow the dataset's schema).
        if !features.contains(features::RECORDED_TIMESTAMP) {
            diffs.retain(|d| !d.contains(features::RECORDED_TIMESTAMP));
        }
        let ep_fps = frames::episode_fps(ep)?;
        if ep_fps != fps {
            diffs.push(format!("fps {fps} (dataset) vs {ep_fps} (episode)"));
        }
        if !diffs.is_empty() {
            return Err(CurateError::FeatureMismatch {
                episode: ep.uid.clone(),
                path: INFO_PATH.into(),
                differences: diffs,
            });
        }
    }
    Ok(())
}

fn check_codebase(info: &DatasetInfo) -> Result<()> {
    if info.codebase_version != info::CODEBASE_VERSION {
        return Err(CurateError::format(
            INFO_PATH,
            "codebase_version",
            format!(
                "is {}, only {} is supported",
                info.codebase_version,
                info::CODEBASE_VERSION
            ),
        ));
    }
    Ok(())
}

impl Dataset {
    /// Creates an empty dataset at `path` (version 0: its features, no episodes): the store
    /// `path.collab/` and the live link `path`, which appears only once version 0's tree is
    /// complete. `path` must not exist, be empty, or hold only `_collab/` (a quarantine).
    ///
    /// Two processes creating the same dataset at once both succeed when their specs agree
    /// (the log's version 0, created put-if-absent, decides); otherwise the second gets
    /// AlreadyExists.
    pub fn create(path: impl AsRef<Path>, repo_id: &str, spec: &DatasetSpec) -> Result<Dataset> {
        Self::create_with(path, repo_id, spec, &StoreOptions::default())
    }

    /// [`create`](Self::create) with explicit options.
    #[tracing::instrument(level = "debug", skip_all, fields(dataset = %path.as_ref().display()))]
    pub fn create_with(
        path: impl AsRef<Path>,
        repo_id: &str,
        spec: &DatasetSpec,
        opts: &StoreOptions,
    ) -> Result<Dataset> {
        let found = Layout::resolve(path.as_ref())?;
        match found.kind {
            // A store whose version 0 is not there yet is another creator's, mid-way (or a
            // quarantine made first): the put-if-absent of version 0 below decides.
            LayoutKind::Linked if !found.store.join(commit_path(0)).exists() => {}
            LayoutKind::Linked | LayoutKind::InPlace => {
                return Self::join_creation(&found.live, repo_id, spec, opts)
            }
            LayoutKind::Plain => {
                let entries = dir_entries(&found.live)?;
                if entries.iter().any(|e| e == "meta") {
                    return Self::join_creation(&found.live, repo_id, spec, opts);
                }
                if entries.iter().any(|e| e != "_collab") {
                    return Err(CurateError::AlreadyExists {
                        path: found.live,
                        reason: "the directory is not empty".into(),
                    });
                }
            }
            LayoutKind::Missing => {}
        }
        check_spec(spec)?;
        let layout = Layout::linked(&found.live)?;
        if found.kind == LayoutKind::Plain && !layout.store.exists() {
            // Empty, or only a quarantine: it becomes the store (one rename).
            std::fs::rename(&found.live, &layout.store)
                .map_err(|e| CurateError::io(&found.live, "move into its store", e))?;
        }
        let collab = layout.store.join("_collab");
        std::fs::create_dir_all(&collab)
            .map_err(|e| CurateError::io(&collab, "create directory", e))?;
        let info = DatasetInfo::new(spec.fps, spec.features.clone(), spec.robot_type.clone());
        let first = adopt::create_commit(repo_id, &info);
        let log = Log::new(Store::open(&layout.store)?, opts);
        if log.try_commit(&first)? == Put::AlreadyExists {
            return Self::join_creation(&layout.live, repo_id, spec, opts);
        }
        let mut ds = Dataset {
            root: layout.store.clone(),
            layout,
            opts: opts.clone(),
            log,
            snap: Snapshot::from_first(&first)?,
            pending_first: None,
            stats: None,
            stats_cache: HashMap::new(),
        };
        ds.refresh_meta()?;
        Ok(ds)
    }

    /// `create` found a dataset already here: open it if it is the same.
    fn join_creation(
        path: &Path,
        repo_id: &str,
        spec: &DatasetSpec,
        opts: &StoreOptions,
    ) -> Result<Dataset> {
        let ds = Dataset::open_with(path, opts)?;
        if !spec.matches(ds.info()) || ds.repo_id() != repo_id {
            return Err(CurateError::AlreadyExists {
                path: path.to_path_buf(),
                reason: "a different dataset is already here".into(),
            });
        }
        Ok(ds)
    }

    /// Opens an existing LeRobot v3.0 dataset for appending. Opening writes nothing: a
    /// dataset without a log is adopted by its first append (version 0 = what it held), one in
    /// an older layout is moved to the linked layout by it, and a crash that left the live
    /// path behind the log is finished by it.
    pub fn open(path: impl AsRef<Path>) -> Result<Dataset> {
        Self::open_with(path, &StoreOptions::default())
    }

    /// [`open`](Self::open) with explicit options.
    pub fn open_with(path: impl AsRef<Path>, opts: &StoreOptions) -> Result<Dataset> {
        let layout = Layout::resolve(path.as_ref())?;
        if layout.kind == LayoutKind::Missing {
            return Err(CurateError::not_found(
                &layout.live,
                "dataset",
                "no dataset here (the folder does not exist)",
            ));
        }
        let log = Log::new(Store::open(&layout.store)?, opts);
        let versioned = layout.versioned() && log.exists()?;
        if !versioned {
            if layout.kind == LayoutKind::Linked {
                return Err(CurateError::not_found(
                    &layout.live,
                    "dataset",
                    "no dataset here (no meta/info.json and no log)",
                ));
            }
            let info = DatasetInfo::load(&layout.live)?;
            check_codebase(&info)?;
            // Adopted with the first append, not now: opening (or an append that is refused)
            // leaves such a dataset byte-identical.
            let first = Self::first_commit_from_meta(&layout.live, info)?;
            return Ok(Dataset {
                root: layout.store.clone(),
                layout,
                opts: opts.clone(),
                log,
                stats: first.meta.stats.clone(),
                snap: Snapshot::from_first(&first)?,
                pending_first: Some(first),
                stats_cache: HashMap::new(),
            });
        }
        let head = log
            .head()?
            .ok_or_else(|| CurateError::log(crate::versions::log::LOG_DIR, "missing version 0"))?;
        let snap = log.snapshot(head)?;
        check_codebase(&snap.info)?;
        Ok(Dataset {
            root: layout.store.clone(),
            layout,
            opts: opts.clone(),
            log,
            stats: snap.stats.clone(),
            snap,
            pending_first: None,
            stats_cache: HashMap::new(),
        })
    }

    /// Version 0 for a dataset that has no log yet, from its meta/.
    fn first_commit_from_meta(root: &Path, info: DatasetInfo) -> Result<Commit> {
        let repo_id = match CollabMeta::load(root)? {
            Some(m) => m.repo_id,
            None => format!(
                "local/{}",
                root.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default()
            ),
        };
        let tasks = if root.join(TASKS_PATH).exists() {
            let t = tasks::load(root)?;
            for (pos, (idx, _)) in t.rows.iter().enumerate() {
                if *idx != pos as i64 {
                    return Err(CurateError::format(
                        TASKS_PATH,
                        "task_index",
                        format!("row {pos} has task_index {idx}; rows must be sorted 0..n"),
                    ));
                }
            }
            t.by_position()
        } else {
            Vec::new()
        };
        let stats = Stats::load(root)?;
        adopt::first_commit(root, &repo_id, &info, &tasks, stats)
    }

    /// The path users (and LeRobot) open: the live link.
    pub fn root(&self) -> &Path {
        &self.layout.live
    }

    /// Where the dataset's log, staging and immutable files are.
    pub fn store(&self) -> &Path {
        &self.root
    }

    /// The dataset's layout (live path and store).
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    pub fn repo_id(&self) -> &str {
        &self.snap.repo_id
    }

    /// meta/info.json of the newest version this handle knows.
    pub fn info(&self) -> &DatasetInfo {
        &self.snap.info
    }

    pub fn features(&self) -> &Features {
        &self.snap.info.features
    }

    /// Task strings by task_index.
    pub fn tasks(&self) -> &[String] {
        &self.snap.tasks
    }

    /// The dataset's stats (meta/stats.json); None before the first append.
    pub fn stats(&self) -> Option<&Stats> {
        self.stats.as_ref()
    }

    /// The newest version this handle knows (None before the first append of a new dataset).
    pub fn version(&self) -> Option<u64> {
        self.pending_first.is_none().then_some(self.snap.version)
    }

    /// The dataset at [`version`](Self::version).
    pub fn snapshot(&self) -> &Snapshot {
        &self.snap
    }

    /// The commit log.
    pub fn log(&self) -> &Log {
        &self.log
    }

    /// Takes a snapshot (from the log) as this handle's state.
    fn take(&mut self, s: Snapshot) {
        if s.version != self.snap.version {
            self.stats = s.stats.clone();
        }
        self.snap = s;
    }

    /// Commits version 0 if this handle created the dataset and nothing is committed yet;
    /// if another process committed a version 0 first, takes the log's.
    fn ensure_first(&mut self) -> Result<()> {
        let Some(first) = self.pending_first.take() else {
            return Ok(());
        };
        match self.log.try_commit(&first) {
            Ok(Put::Created) => Ok(()),
            Ok(Put::AlreadyExists) => {
                let s = self.log.snapshot(0)?;
                self.stats = s.stats.clone();
                self.snap = s;
                Ok(())
            }
            Err(e) => {
                self.pending_first = Some(first);
                Err(e)
            }
        }
    }

    /// Moves this handle to HEAD (other writers' commits).
    fn catch_up(&mut self) -> Result<()> {
        let head = self
            .log
            .head()?
            .ok_or_else(|| CurateError::log(crate::versions::log::LOG_DIR, "missing version 0"))?;
        if head > self.snap.version {
            let mut s = self.snap.clone();
            self.log.advance(&mut s, head)?;
            self.take(s);
        }
        Ok(())
    }

    /// Appends episodes as one new version: stage, commit (re-staging on the new HEAD while
    /// other writers win), move into place, refresh meta/. Episodes already committed (same
    /// recording uid, episode uid and content hash) are skipped and reported; one with a
    /// committed uid but other content refuses the whole append. On error nothing visible
    /// changes.
    #[tracing::instrument(level = "debug", skip_all, fields(dataset = %self.layout.live.display(), episodes = episodes.len()))]
    pub fn append(&mut self, episodes: &[Episode]) -> Result<AppendReport> {
        self.append_with(episodes, &[])
    }

    /// [`append`](Self::append), keeping the validation reports of the imported files the
    /// episodes come from in the commit (`Commit::imports`).
    pub fn append_with(
        &mut self,
        episodes: &[Episode],
        imports: &[serde_json::Value],
    ) -> Result<AppendReport> {
        self.check(episodes)?;
        self.prepare_write()?;
        let mut attempts = 0u32;
        let staged = loop {
            attempts += 1;
            self.ensure_first()?;
            self.catch_up()?;
            // Against HEAD: a concurrent first commit may have other features.
            self.check_features(episodes)?;
            let mut staged = stage::stage(
                &self.root,
                &self.snap,
                self.stats.as_ref(),
                episodes,
                &mut self.stats_cache,
            )?;
            if staged.is_empty() {
                break staged;
            }
            staged.imports = imports.to_vec();
            match self.commit(&staged) {
                Ok(_) => break staged,
                Err(CurateError::VersionConflict { .. }) if attempts < MAX_ATTEMPTS => {
                    stage::discard(&self.root, &staged);
                    // Back off a little, more with each loss, so writers spread out.
                    let jitter = (std::process::id() as u64 * 7 + attempts as u64 * 13) % 5;
                    std::thread::sleep(Duration::from_millis(
                        (attempts as u64).min(20) * 2 + jitter,
                    ));
                }
                Err(CurateError::VersionConflict { .. }) => {
                    stage::discard(&self.root, &staged);
                    return Err(CurateError::TooManyRetries { attempts });
                }
                Err(e) if e.is_injected_fault() => return Err(e),
                Err(e) => {
                    stage::discard(&self.root, &staged);
                    return Err(e);
                }
            }
        };
        let version = (!staged.is_empty()).then_some(self.snap.version);
        if let Err(e) = self.refresh_meta() {
            return Err(match version {
                Some(version) if !e.is_injected_fault() => CurateError::PublishPending {
                    version,
                    source: Box::new(e),
                },
                _ => e,
            });
        }
        Ok(AppendReport {
            version,
            episodes: staged
                .entries
                .iter()
                .map(|e| AppendedEpisode {
                    episode_index: e.episode_index,
                    recording_uid: e.recording_uid.clone(),
                    uid: e.episode_uid.clone(),
                    frames: e.length as u64,
                    data_file: e.data_file.clone(),
                    dataset_from_index: e.dataset_from_index,
                    dataset_to_index: e.dataset_to_index,
                })
                .collect(),
            skipped: staged.skipped.clone(),
            data_files: staged.data_files.clone(),
            episodes_file: staged.episodes_file.clone(),
            new_tasks: staged.new_tasks.clone(),
            frames: staged.frames,
            attempts,
            total_episodes: self.snap.info.total_episodes,
            total_frames: self.snap.info.total_frames,
        })
    }

    /// Checks the episodes against the dataset (features, fps, internal consistency)
    /// without writing anything.
    pub fn check(&self, episodes: &[Episode]) -> Result<()> {
        if episodes.is_empty() {
            return Err(CurateError::episode(
                "<none>",
                "episodes",
                "nothing to append",
            ));
        }
        self.check_features(episodes)?;
        for ep in episodes {
            frames::check_episode(ep)?;
        }
        Ok(())
    }

    /// The episodes' features and fps against the dataset's.
    fn check_features(&self, episodes: &[Episode]) -> Result<()> {
        check_fit(&self.info().features, self.info().fps, episodes)
    }

    /// Phase 1: checks the episodes, skips those already committed, and stages the rest on
    /// this handle's version under `_collab/staging/<txn>/`. Nothing visible changes.
    pub fn write_files(&mut self, episodes: &[Episode]) -> Result<StagedAppend> {
        self.check(episodes)?;
        let snap = &self.snap;
        stage::stage(
            &self.root,
            snap,
            self.stats.as_ref(),
            episodes,
            &mut self.stats_cache,
        )
    }

    /// Phase 2: commits staged files as version `base_version + 1`, put-if-absent. Fails
    /// with [`CurateError::VersionConflict`] if another writer has that version (the staged
    /// files are then stale: [`discard`](Self::discard) them and stage again). The files
    /// become visible with [`refresh_meta`](Self::refresh_meta).
    #[tracing::instrument(level = "debug", skip_all, fields(base = staged.base_version, files = staged.files.len()))]
    pub fn commit(&mut self, staged: &StagedAppend) -> Result<u64> {
        if staged.is_empty() {
            return Err(CurateError::episode(
                "<none>",
                "episodes",
                "nothing staged to commit",
            ));
        }
        self.ensure_first()?;
        if staged.base_version != self.snap.version {
            return Err(CurateError::VersionConflict {
                version: staged.base_version + 1,
            });
        }
        let version = staged.base_version + 1;
        let mut c = adopt::header(version, Operation::Append, staged.txn.clone());
        c.staging = Some(staged.staging.clone());
        c.files_added = staged.files.clone();
        c.episodes_added = staged.entries.clone();
        c.imports = staged.imports.clone();
        c.idempotency_keys = staged
            .entries
            .iter()
            .filter_map(|e| e.key().map(|k| format!("{k}@{}", e.content_hash)))
            .collect();
        c.meta.total_episodes = self.snap.info.total_episodes + staged.entries.len() as u64;
        c.meta.total_frames = self.snap.info.total_frames + staged.frames;
        c.meta.total_tasks = staged.tasks.len() as u64;
        c.meta.tasks_added = staged.new_tasks.clone();
        match self.stats_fold(staged) {
            Some(fold) => {
                c.format = crate::versions::commit::LOG_FORMAT_V2.into();
                c.meta.stats_fold = Some(fold);
            }
            None => c.meta.stats = staged.stats_after.clone(),
        }
        fault::point("before-commit")?;
        if self.log.try_commit(&c)? == Put::AlreadyExists {
            return Err(CurateError::VersionConflict { version });
        }
        fault::point("after-commit")?;
        self.snap.apply(&c)?;
        // The snapshot holds what the log says (a stats_fold commit's stats are what folding
        // its episodes gives, which is `stats_after`), without this process's float32 flags;
        // `self.stats` keeps them, to fold the next append as LeRobot's writer would.
        self.snap.stats = staged.stats_after.clone().map(Stats::into_stored);
        self.stats = staged.stats_after.clone();
        Ok(version)
    }

    /// Whether an append's commit may leave its stats out (`stats_fold`: readers fold its
    /// episodes' stats into the version before's, getting exactly `stats_after`; the whole
    /// stats.json is kept once per checkpoint, and in compactions): not without checkpoints
    /// (folds would pile up), nor when the stats before are a fresh episode's own (float32
    /// arrays in memory, which the log cannot say), nor when its episodes disagree on which
    /// stats are float32.
    fn stats_fold(&self, staged: &StagedAppend) -> Option<StatsFold> {
        let base = self.stats.as_ref()?;
        if self.log.checkpoint_interval() == 0 {
            return None;
        }
        if base.has_float32_flags() {
            return None;
        }
        let flags = |s: &Stats| -> Vec<String> {
            s.0.iter()
                .filter(|(_, f)| f.float32)
                .map(|(k, _)| k.clone())
                .collect()
        };
        let first = flags(staged.episode_stats.first()?);
        if staged.episode_stats.iter().any(|s| flags(s) != first)
            || staged.episode_stats.len() != staged.entries.len()
        {
            return None;
        }
        Some(StatsFold { float32: first })
    }

    /// Merges the small data and episodes files at the end of the dataset into larger ones,
    /// as a new version (`compact`) with the same frames and episodes: staged, committed
    /// put-if-absent (redone on the new HEAD when an append commits first) and published
    /// like an append. The replaced files stay for the older versions until `gc`. Returns
    /// a report with `version` None when there was nothing worth merging.
    #[tracing::instrument(level = "debug", skip_all, fields(dataset = %self.layout.live.display()))]
    pub fn compact(&mut self, opts: &CompactOptions) -> Result<CompactReport> {
        self.prepare_write()?;
        // Finish what a crashed writer left (its files then are all in place).
        self.refresh_meta()?;
        let mut attempts = 0u32;
        loop {
            attempts += 1;
            self.catch_up()?;
            let in_staging = crate::versions::staged_files(&self.log, &self.root, &self.snap)?;
            let Some(st) = compact::stage(&self.root, &in_staging, &self.snap, opts)? else {
                return Ok(CompactReport {
                    version: None,
                    base_version: self.snap.version,
                    data_files_removed: 0,
                    data_files_added: 0,
                    episodes_files_removed: 0,
                    episodes_files_added: 0,
                    episodes_rewritten: 0,
                    bytes_written: 0,
                    files_removed: Vec::new(),
                    files_added: Vec::new(),
                    attempts,
                });
            };
            let version = st.base_version + 1;
            let mut c = adopt::header(version, Operation::Compact, st.txn.clone());
            c.staging = Some(st.staging.clone());
            c.files_added = st.files.clone();
            c.files_removed = st.files_removed.clone();
            c.data_files_moved = st.data_files_moved.clone();
            c.files_forgotten = self
                .snap
                .retired
                .iter()
                .filter(|r| !self.root.join(&r.path).exists())
                .map(|r| r.path.clone())
                .collect();
            c.meta.total_episodes = self.snap.info.total_episodes;
            c.meta.total_frames = self.snap.info.total_frames;
            c.meta.total_tasks = self.snap.tasks.len() as u64;
            // The whole stats.json: replaying a later version then never needs the episodes
            // files this compaction replaces (gc may remove them).
            c.meta.stats = self.stats.clone();
            let discard = |root: &Path| {
                let _ = std::fs::remove_dir_all(root.join(&st.staging));
            };
            fault::point("before-commit")?;
            match self.log.try_commit(&c) {
                Ok(Put::Created) => {}
                Ok(Put::AlreadyExists) if attempts < MAX_ATTEMPTS => {
                    discard(&self.root);
                    continue;
                }
                Ok(Put::AlreadyExists) => {
                    discard(&self.root);
                    return Err(CurateError::TooManyRetries { attempts });
                }
                Err(e) if e.is_injected_fault() => return Err(e),
                Err(e) => {
                    discard(&self.root);
                    return Err(e);
                }
            }
            fault::point("after-commit")?;
            self.snap.apply(&c)?;
            if let Err(e) = self.refresh_meta() {
                return Err(if e.is_injected_fault() {
                    e
                } else {
                    CurateError::PublishPending {
                        version,
                        source: Box::new(e),
                    }
                });
            }
            return Ok(st.report(Some(version), attempts));
        }
    }

    /// Throws away staged files that will not be committed.
    pub fn discard(&self, staged: &StagedAppend) {
        stage::discard(&self.root, staged);
    }

    /// Phase 3: makes every committed version visible (moves its files into place, builds
    /// HEAD's tree and switches the live link to it); HEAD may be newer than this handle's
    /// last commit.
    pub fn refresh_meta(&mut self) -> Result<()> {
        self.ensure_first()?;
        self.ensure_linked()?;
        let rf = repair::roll_forward(&self.log, &self.layout, Some(self.snap.clone()))?;
        self.take(rf.snapshot);
        if let Some(up) = &self.opts.upstream {
            up.publish(&self.log, &self.snap)?;
        }
        Ok(())
    }

    /// Before the first write: adopt a dataset without a log, move an older layout to the
    /// linked one, and refuse to extend a dataset the cheap consistency check finds damaged.
    fn prepare_write(&mut self) -> Result<()> {
        self.ensure_first()?;
        self.ensure_linked()?;
        self.catch_up()?;
        let problems = consistency::check(&self.layout, &self.log, &self.snap)?;
        if !problems.is_empty() {
            return Err(consistency::refusal(&self.layout, &problems));
        }
        Ok(())
    }

    /// Moves an in-place dataset (log inside the folder users open) to the linked layout.
    fn ensure_linked(&mut self) -> Result<()> {
        if self.layout.kind == LayoutKind::Linked {
            return Ok(());
        }
        self.layout = migrate(&self.layout)?;
        self.root = self.layout.store.clone();
        self.log = Log::new(Store::open(&self.root)?, &self.opts);
        Ok(())
    }
}
