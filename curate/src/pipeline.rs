//! The ingest pipeline: recordings in, versions committed, rejects quarantined, one report out.
//!
//! [`run`] (with [`ingest`] and [`retry`] as shorthands) is the one implementation behind
//! `collab-data ingest`, `collab-data quarantine retry` and the service: plain data in (a
//! [`Request`]), a serde-serializable [`Report`] out, progress through an [`Observer`]. It never
//! prints and reads no environment variables; every setting is in [`Settings`].
//!
//! A run:
//! 1. **Inputs**: files as given, folders searched recursively for `*.mcap` ([`expand_inputs`]);
//!    for a retry, the quarantine's entries ([`Selection`]).
//! 2. **Dataset**: opened for appending; a missing or empty folder (or one holding only
//!    `_collab/`, e.g. a quarantine) is a new dataset, created at the first commit with the spec
//!    of the first accepted recording ([`DatasetSpec::for_episode`]). A dataset that cannot be
//!    opened (damaged, needs repair) stops the run before anything is read.
//! 3. **Read**: recordings are read on several threads and judged in input order
//!    (`collab_ingest::read_recording`); a recording is accepted whole or not at all, except a
//!    truncated one (recorder killed), whose complete episodes are accepted.
//! 4. **Check**: each accepted recording's episodes are checked against the dataset
//!    ([`Dataset::check`]: features, state/action sizes, cameras and image shapes, fps, internal
//!    consistency), or, for a new dataset, against the first accepted recording's spec. A
//!    recording the dataset refuses is rejected like one the reader refuses: a located error
//!    (file, episode, field), quarantined, and the other recordings go on.
//! 5. **Commit**: accepted recordings accumulate; when their decoded size reaches
//!    [`Settings::batch_bytes`] (default [`DEFAULT_BATCH_BYTES`], 256 MiB) they are appended as
//!    one version ([`Dataset::append`]), and once more at the end. So a small run is one commit,
//!    and a large folder becomes several commits, each holding whole recordings (a recording is
//!    never split across versions). Episodes already in the dataset are skipped and reported.
//!    An append that refuses one recording's episodes (a concurrent writer changed the dataset,
//!    a re-sent uid with other content) rejects that recording and appends the rest.
//! 6. **Quarantine** and **release**: a rejected recording is moved into the quarantine as soon
//!    as it is judged (`Quarantine::admit`; one already in the quarantine gets its reason
//!    updated in place). The dataset's own quarantine is in its store
//!    ([`default_quarantine_dir`]); one made before the dataset existed moves into the store when
//!    the dataset is created, and the report gives the paths where the files are at the end. An accepted recording that was in the quarantine (a retry, or a fixed
//!    file ingested by hand) is released once its episodes are committed, never before: a crash
//!    in between leaves it in quarantine, and a second try skips its episodes as already present.
//!
//! Memory: at most about `batch_bytes` of decoded episodes wait for a commit, plus a read-ahead
//! of at most `batch_bytes` of recording files (on-disk size) read but not yet judged, plus one
//! recording larger than either; the append itself holds its batch while it writes. Peak is
//! therefore about 3 × `batch_bytes` plus the largest recording, however many recordings a run
//! is given. Measured on 1.6 GB of recordings (120 files, 120k incompressible 96×96 frames, two
//! cores): peak RSS 294 MiB with a 64 MiB batch (40 commits, 11.0 s), 858 MiB with 256 MiB
//! (12 commits, 13.4 s), 3.2 GiB with 4 GiB (one commit, 13.8 s: what holding every recording
//! for one append costs).
//!
//! A run that stops part way ([`Report::failure`]: the dataset needs repair, the store failed,
//! a publish is pending, cancelled) keeps what it committed before, says so, and marks the
//! recordings it did not get to as [`Status::NotIngested`]; they stay where they were.

mod inputs;
mod read;
#[cfg(test)]
mod tests;

use std::collections::{HashMap, HashSet};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use collab_ingest::{Episode, IngestError, Location, Quarantine, Recording};
use serde::{Deserialize, Serialize};

use crate::error::{CurateError, Result};
use crate::layout::Layout;
use crate::options::StoreOptions;
use crate::writer::{AppendReport, Dataset, DatasetSpec};

pub use inputs::{expand_inputs, RequestError, Selection};

/// Decoded bytes of accepted recordings that trigger a commit: 256 MiB.
pub const DEFAULT_BATCH_BYTES: u64 = 256 << 20;

/// The channel an episode's start event (fps, dims, cameras) is on, named in the location of a
/// dataset-stage rejection about those.
const EPISODE_CHANNEL: &str = "/collab/episode";

// -------------------------------------------------------------------------------------------
// what goes in

/// How a run behaves; every setting is explicit (nothing is read from the environment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// repo_id of a dataset the run creates (default `local/<folder name>`).
    pub repo_id: Option<String>,
    /// Where rejected recordings go.
    pub quarantine: QuarantinePolicy,
    /// Decoded bytes of accepted recordings gathered before they are committed as one version.
    pub batch_bytes: u64,
    /// Recordings read at once (0: one per available core).
    pub read_threads: usize,
    /// Who judges, as quarantine reason files record it (e.g. `collab-data 0.1.0`).
    pub tool: String,
    /// The dataset handle's settings (lock timeout, checkpoints).
    #[serde(skip)]
    pub store: StoreOptions,
    /// How files are read: collab.v1 recordings, or foreign MCAP through a mapping.
    #[serde(skip)]
    pub reader: Reader,
}

/// How the pipeline reads a file.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum Reader {
    /// `collab.v1` recordings (`collab_ingest::read_recording`).
    #[default]
    CollabV1,
    /// Any MCAP (ROS 2, protobuf, JSON channels) through a mapping
    /// (`collab_ingest::import_recording`, docs/mapping.md); each file's validation report
    /// goes into its [`RecordingReport::import`] and into the commit.
    Mapped(std::sync::Arc<collab_ingest::LoadedMapping>),
}

impl Reader {
    pub fn read(&self, path: &Path) -> std::result::Result<Recording, IngestError> {
        match self {
            Reader::CollabV1 => collab_ingest::read_recording(path),
            Reader::Mapped(m) => collab_ingest::import_recording(path, m),
        }
    }
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            repo_id: None,
            quarantine: QuarantinePolicy::Dataset,
            batch_bytes: DEFAULT_BATCH_BYTES,
            read_threads: 0,
            tool: concat!("collab-curate ", env!("CARGO_PKG_VERSION")).into(),
            store: StoreOptions::default(),
            reader: Reader::CollabV1,
        }
    }
}

/// Where rejected recordings go.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QuarantinePolicy {
    /// The dataset's own quarantine, `<dataset>/_collab/quarantine`.
    #[default]
    Dataset,
    /// This folder.
    Folder(PathBuf),
    /// Nowhere: rejected recordings stay where they are.
    Off,
}

impl QuarantinePolicy {
    /// The quarantine of `dataset` under this policy.
    pub fn folder(&self, dataset: &Path) -> Option<Quarantine> {
        match self {
            QuarantinePolicy::Dataset => Some(Quarantine::new(default_quarantine_dir(dataset))),
            QuarantinePolicy::Folder(dir) => Some(Quarantine::new(dir)),
            QuarantinePolicy::Off => None,
        }
    }
}

/// Where a dataset keeps its quarantine: in its store (`<dataset>.collab/_collab/quarantine`
/// for a versioned dataset; `<dataset>/_collab/quarantine` for one in an older layout, and for
/// one not created yet, whose folder becomes the store when it is).
pub fn default_quarantine_dir(dataset: &Path) -> PathBuf {
    match Layout::resolve(dataset) {
        Ok(l) => l.quarantine_dir(),
        Err(_) => dataset.join(collab_ingest::quarantine::DEFAULT_DIR),
    }
}

/// What to read.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Inputs {
    /// Recordings: `.mcap` files, or folders searched recursively for `*.mcap`.
    Paths(Vec<PathBuf>),
    /// Entries of the quarantine (a retry): read again, ingested if now accepted (and released),
    /// their reason updated if not.
    Quarantined(Selection),
}

/// One run of the pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Request {
    /// The dataset root; created when it does not exist.
    pub dataset: PathBuf,
    pub inputs: Inputs,
    #[serde(default)]
    pub settings: Settings,
}

// -------------------------------------------------------------------------------------------
// progress

/// What the pipeline tells its [`Observer`] while it runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The run starts: this many recordings, this many bytes on disk.
    Started { recordings: usize, bytes: u64 },
    /// A recording has been read (reads finish in any order; `bytes` is its size on disk).
    Read { path: PathBuf, bytes: u64 },
    /// Accepted recordings are being committed as one version.
    Committing {
        recordings: usize,
        episodes: usize,
        frames: u64,
    },
    /// A commit (or a try that found every episode already there: `commit` is None).
    Committed { commit: Option<CommitReport> },
    /// An episode already in the dataset, not added again.
    AlreadyPresent { skipped: Skipped },
    /// A rejected recording moved into the quarantine (`to`), or its reason updated in place.
    Quarantined { path: PathBuf, to: PathBuf },
    /// A rejected recording left where it is, and why.
    NotQuarantined {
        path: PathBuf,
        why: String,
        failed: bool,
    },
    /// An accepted recording removed from the quarantine (its episodes are committed).
    Released { path: PathBuf, name: String },
    /// An accepted recording that could not be removed from the quarantine.
    NotReleased {
        path: PathBuf,
        name: String,
        why: String,
    },
    /// A recording reached its final status (rejected ones as soon as judged, accepted ones
    /// once committed).
    Recording { report: RecordingReport },
    /// The run stopped early.
    Stopped { failure: Failure },
}

/// Receives [`Event`]s (on the thread that called [`run`]) and may cancel the run. Any
/// `FnMut(&Event)` is an observer.
pub trait Observer {
    fn event(&mut self, event: &Event);
    /// Checked before each recording is judged: `true` stops the run (what was accepted is
    /// still committed; the rest is [`Status::NotIngested`]).
    fn cancelled(&self) -> bool {
        false
    }
}

impl<F: FnMut(&Event)> Observer for F {
    fn event(&mut self, event: &Event) {
        self(event)
    }
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {
    fn event(&mut self, _: &Event) {}
}

// -------------------------------------------------------------------------------------------
// what comes out

/// What became of one recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Accepted: its episodes are in the dataset (some may have been there already:
    /// `episodes_skipped`).
    Ingested,
    /// Cut short (recorder killed): its complete episodes are in the dataset, the cut one is
    /// reported in `error`. Never quarantined (it may still be being written).
    Truncated,
    /// Accepted, and every episode was already in the dataset: nothing added.
    AlreadyPresent,
    /// Refused, by the reader or by the dataset: nothing of it was added (`error`, `stage`).
    Rejected,
    /// A retry's quarantine entry whose recording is not in the folder.
    Missing,
    /// Committed as `version`, but not visible yet: the publish failed (see `failure.repair`).
    PublishPending,
    /// The run stopped (see [`Report::failure`]) before this recording was committed or judged;
    /// it is where it was.
    NotIngested,
}

/// Which stage refused a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The recording itself is malformed (collab_ingest's reader).
    Read,
    /// The recording is well formed but does not fit the dataset (`Dataset::check` or append).
    Dataset,
}

/// Where in a recording an error is.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ErrorLocation {
    pub channel: Option<String>,
    pub episode: Option<String>,
    pub step: Option<u64>,
    /// The field or feature (dataset-stage rejections).
    pub field: Option<String>,
}

/// One recording's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingReport {
    pub path: PathBuf,
    /// Its quarantine entry name (a retry).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    pub status: Status,
    /// Complete episodes read.
    pub episodes: usize,
    /// Steps of those episodes.
    pub frames: usize,
    /// Episodes added to the dataset, and those already there.
    pub episodes_added: usize,
    pub episodes_skipped: usize,
    /// The version holding its new episodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
    /// Why it was rejected (or, truncated, where it was cut): the whole located message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_kind: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<Stage>,
    /// For a dataset-stage rejection: the store's own error kind (`feature_mismatch`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset_error_kind: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub location: Option<ErrorLocation>,
    /// Where a rejected recording went (its path in the quarantine folder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quarantined: Option<PathBuf>,
    /// Why a rejected recording was left in place (or an accepted one not released).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quarantine_error: Option<String>,
    /// An accepted recording removed from the quarantine.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub released: bool,
    /// An imported file's validation report (`collab-data import`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub import: Option<Box<collab_ingest::ImportReport>>,
}

impl RecordingReport {
    fn new(path: PathBuf, name: Option<String>) -> Self {
        RecordingReport {
            path,
            name,
            status: Status::NotIngested,
            episodes: 0,
            frames: 0,
            episodes_added: 0,
            episodes_skipped: 0,
            version: None,
            error: None,
            error_kind: None,
            stage: None,
            dataset_error_kind: None,
            location: None,
            quarantined: None,
            quarantine_error: None,
            released: false,
            import: None,
        }
    }

    fn set_error(&mut self, e: &IngestError) {
        let at = e.location();
        self.error = Some(e.to_string());
        self.error_kind = Some(e.kind().to_string());
        self.location = Some(ErrorLocation {
            channel: at.channel.clone(),
            episode: at.episode.clone(),
            step: at.step,
            field: at
                .field
                .clone()
                .or_else(|| self.location.take().and_then(|l| l.field)),
        });
    }
}

/// One version a run committed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommitReport {
    pub version: u64,
    /// Commit attempts (more than 1: other writers committed first, this one rebased). None
    /// when the writer could not say (publish pending).
    pub attempts: Option<u32>,
    /// Episodes and frames it added (None: publish pending, the writer could not say).
    pub episodes: Option<usize>,
    pub frames: Option<u64>,
    /// Recordings with new episodes in it.
    pub recordings: usize,
    /// Whether it is visible (false: committed and durable, but `collab-data repair` must
    /// finish publishing it).
    pub published: bool,
}

/// An episode not added because the dataset already holds it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Skipped {
    /// The recording it came from.
    pub path: PathBuf,
    pub recording_uid: String,
    pub episode_uid: String,
    pub episode_index: Option<i64>,
    pub version: Option<u64>,
    pub reason: String,
}

/// Why a run stopped early.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Failure {
    /// The store's error kind ([`CurateError::kind`]: `needs_repair`, `publish_pending`,
    /// `store`, ...), or `cancelled`.
    pub kind: String,
    pub message: String,
    /// The file it is about (relative to the dataset where it is in it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// The command that repairs the dataset, where one does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub repair: Option<String>,
    /// `publish_pending`: the version that is committed but not yet visible.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
}

impl Failure {
    fn from_error(dataset: &Path, e: &CurateError) -> Self {
        let (repair, version) = match e {
            CurateError::NeedsRepair { repair, .. } => (Some(repair.clone()), None),
            CurateError::PublishPending { version, .. } => (
                Some(format!("collab-data repair {}", dataset.display())),
                Some(*version),
            ),
            _ => (None, None),
        };
        Failure {
            kind: e.kind().to_string(),
            message: e.to_string(),
            file: e.file(),
            repair,
            version,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub dataset: PathBuf,
    /// One per recording, in input order.
    pub recordings: Vec<RecordingReport>,
    /// The newest version this run committed (None: nothing new was added).
    pub version: Option<u64>,
    /// Every version this run committed, oldest first (several when the run was larger than
    /// `batch_bytes`).
    pub commits: Vec<CommitReport>,
    /// Commit attempts over all commits (more than `commits.len()`: a race was lost and the
    /// append rebased).
    pub attempts: u32,
    pub episodes_added: usize,
    pub frames_added: u64,
    /// Episodes already in the dataset (same recording, uid and content): not added again.
    pub skipped: Vec<Skipped>,
    /// The dataset's totals at the end (HEAD, which may include other writers' work).
    pub total_episodes: u64,
    pub total_frames: u64,
    /// The quarantine folder (absent when off).
    pub quarantine: Option<PathBuf>,
    /// Why the run stopped early (absent when it ran to the end).
    pub failure: Option<Failure>,
}

impl Report {
    /// 0: every recording accepted (or already present); 1: some recording rejected (or, in a
    /// retry, missing); 2: the run could not proceed ([`Report::failure`]).
    pub fn exit_code(&self) -> u8 {
        if self.failure.is_some() {
            2
        } else if self
            .recordings
            .iter()
            .any(|r| matches!(r.status, Status::Rejected | Status::Missing))
        {
            1
        } else {
            0
        }
    }

    /// Recordings with this status.
    pub fn count(&self, status: Status) -> usize {
        self.recordings
            .iter()
            .filter(|r| r.status == status)
            .count()
    }
}

// -------------------------------------------------------------------------------------------
// entry points

/// `collab-data ingest`: the recordings at `inputs` into `dataset`.
pub fn ingest(
    dataset: &Path,
    inputs: &[PathBuf],
    settings: &Settings,
    observer: &mut dyn Observer,
) -> std::result::Result<Report, RequestError> {
    let req = Request {
        dataset: dataset.into(),
        inputs: Inputs::Paths(inputs.to_vec()),
        settings: settings.clone(),
    };
    run(&req, observer)
}

/// `collab-data quarantine retry`: quarantine entries read again.
pub fn retry(
    dataset: &Path,
    which: Selection,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> std::result::Result<Report, RequestError> {
    let req = Request {
        dataset: dataset.into(),
        inputs: Inputs::Quarantined(which),
        settings: settings.clone(),
    };
    run(&req, observer)
}

/// Runs the pipeline. `Err` only for a request that cannot run at all (no recordings in a
/// folder, an unknown quarantine entry): nothing was read or changed. Everything else,
/// including a dataset that cannot be opened, is in the report (see [`Report::failure`]).
pub fn run(
    req: &Request,
    observer: &mut dyn Observer,
) -> std::result::Result<Report, RequestError> {
    let q = req.settings.quarantine.folder(&req.dataset);
    let items = match &req.inputs {
        Inputs::Paths(paths) => expand_inputs(paths, q.as_ref().map(|q| q.dir()))?
            .into_iter()
            .map(|p| (p, None))
            .collect::<Vec<_>>(),
        Inputs::Quarantined(which) => {
            let q = q.as_ref().ok_or(RequestError::NoQuarantine)?;
            inputs::resolve(q, which)?
                .into_iter()
                .map(|n| (q.path_of(&n), Some(n)))
                .collect()
        }
    };
    let sink = match DatasetSink::open(&req.dataset, &req.settings) {
        Ok(s) => Ok(s),
        Err(e) => Err(Failure::from_error(&req.dataset, &e)),
    };
    Ok(run_with(req, q, items, sink, observer))
}

// -------------------------------------------------------------------------------------------
// the dataset side

/// What the pipeline needs of a dataset (a trait so tests can make it fail on purpose).
trait Sink {
    fn check(&mut self, episodes: &[Episode]) -> Result<()>;
    fn append(
        &mut self,
        episodes: &[Episode],
        imports: &[serde_json::Value],
    ) -> Result<AppendReport>;
    fn totals(&self) -> (u64, u64);
}

/// The dataset at a root: open, or to be created with the first accepted recording's spec.
struct DatasetSink {
    root: PathBuf,
    repo_id: String,
    store: StoreOptions,
    ds: Option<Dataset>,
    /// A new dataset's spec, from the first accepted recording.
    spec: Option<DatasetSpec>,
}

impl DatasetSink {
    fn open(root: &Path, settings: &Settings) -> Result<Self> {
        let repo_id = settings.repo_id.clone().unwrap_or_else(|| {
            let name = root
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "dataset".into());
            format!("local/{name}")
        });
        let ds = match Dataset::open_with(root, &settings.store) {
            Ok(ds) => Some(ds),
            Err(_) if is_new(root)? => None,
            Err(e) => return Err(e),
        };
        Ok(DatasetSink {
            root: root.into(),
            repo_id,
            store: settings.store.clone(),
            ds,
            spec: None,
        })
    }
}

/// Whether `root`, which does not open as a dataset, holds none yet: missing, empty, or only
/// `_collab/` (a quarantine made before the first accepted recording), as [`Dataset::create`]
/// accepts. A link is never new (it is a dataset's live path, perhaps damaged).
fn is_new(root: &Path) -> Result<bool> {
    if root
        .symlink_metadata()
        .is_ok_and(|m| m.file_type().is_symlink())
    {
        return Ok(false);
    }
    match std::fs::read_dir(root) {
        Ok(rd) => {
            for e in rd {
                let e = e.map_err(|e| CurateError::io(root, "list", e))?;
                if e.file_name() != "_collab" {
                    return Ok(false);
                }
            }
            Ok(true)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(true),
        Err(e) => Err(CurateError::io(root, "list", e)),
    }
}

impl Sink for DatasetSink {
    fn check(&mut self, episodes: &[Episode]) -> Result<()> {
        if let Some(ds) = &self.ds {
            return ds.check(episodes);
        }
        // A new dataset: the first accepted recording's spec is the dataset's.
        let spec = match &self.spec {
            Some(s) => s.clone(),
            None => DatasetSpec::for_episode(&episodes[0])?,
        };
        spec.check(episodes)?;
        self.spec = Some(spec);
        Ok(())
    }

    fn append(
        &mut self,
        episodes: &[Episode],
        imports: &[serde_json::Value],
    ) -> Result<AppendReport> {
        if self.ds.is_none() {
            let spec = match &self.spec {
                Some(s) => s.clone(),
                None => DatasetSpec::for_episode(&episodes[0])?,
            };
            self.ds = Some(Dataset::create_with(
                &self.root,
                &self.repo_id,
                &spec,
                &self.store,
            )?);
        }
        self.ds
            .as_mut()
            .expect("created above")
            .append_with(episodes, imports)
    }

    fn totals(&self) -> (u64, u64) {
        self.ds.as_ref().map_or((0, 0), |ds| {
            (ds.info().total_episodes, ds.info().total_frames)
        })
    }
}

// -------------------------------------------------------------------------------------------
// the run

/// Accepted recordings waiting for a commit; their episodes are in one `Vec`, each
/// recording's a contiguous range of it.
#[derive(Default)]
struct Batch {
    episodes: Vec<Episode>,
    /// (row, first episode, episode count), in input order.
    members: Vec<(usize, usize, usize)>,
    bytes: u64,
}

impl Batch {
    fn push(&mut self, row: usize, rec: Recording) {
        self.bytes += decoded_bytes(&rec);
        self.members
            .push((row, self.episodes.len(), rec.episodes.len()));
        self.episodes.extend(rec.episodes);
    }

    /// Takes member `m` (its episodes) out of the batch.
    fn remove(&mut self, m: usize) {
        let (_, start, len) = self.members.remove(m);
        self.episodes.drain(start..start + len);
        for member in &mut self.members[m..] {
            member.1 -= len;
        }
    }

    fn frames(&self) -> u64 {
        self.episodes.iter().map(|e| e.len() as u64).sum()
    }
}

struct Run<'a> {
    dataset: &'a Path,
    settings: &'a Settings,
    q: Option<Quarantine>,
    sink: Option<Box<dyn Sink + 'a>>,
    rows: Vec<RecordingReport>,
    batch: Batch,
    commits: Vec<CommitReport>,
    attempts: u32,
    skipped: Vec<Skipped>,
    totals: (u64, u64),
    failure: Option<Failure>,
    /// Paths moved into the quarantine by this run (a path given twice is moved once).
    moved: HashSet<PathBuf>,
    /// (was, now): quarantine folders that moved during the run (into a new dataset's store).
    relocated: std::sync::Arc<std::sync::Mutex<Vec<(PathBuf, PathBuf)>>>,
    observer: &'a mut dyn Observer,
}

fn run_with<'a>(
    req: &'a Request,
    q: Option<Quarantine>,
    items: Vec<(PathBuf, Option<String>)>,
    sink: std::result::Result<impl Sink + 'a, Failure>,
    observer: &'a mut dyn Observer,
) -> Report {
    let mut run = Run {
        dataset: &req.dataset,
        settings: &req.settings,
        q,
        sink: None,
        rows: items
            .into_iter()
            .map(|(p, n)| RecordingReport::new(p, n))
            .collect(),
        batch: Batch::default(),
        commits: Vec::new(),
        attempts: 0,
        skipped: Vec::new(),
        totals: (0, 0),
        failure: None,
        moved: HashSet::new(),
        relocated: Default::default(),
        observer,
    };
    match sink {
        Ok(s) => {
            run.totals = s.totals();
            run.sink = Some(Box::new(s));
        }
        Err(f) => run.stop(f),
    }
    if run.failure.is_none() {
        run.read_all();
    }
    run.report()
}

impl Run<'_> {
    fn emit(&mut self, e: Event) {
        self.observer.event(&e);
    }

    fn stop(&mut self, failure: Failure) {
        self.emit(Event::Stopped {
            failure: failure.clone(),
        });
        self.failure = Some(failure);
    }

    fn read_all(&mut self) {
        // A retry's entries whose recording is gone are reported, not read.
        let mut to_read = Vec::new();
        for (i, row) in self.rows.iter_mut().enumerate() {
            if row.name.is_some() && row.path.symlink_metadata().is_err() {
                row.status = Status::Missing;
                row.error = Some("the recording is not in the quarantine folder".into());
            } else {
                to_read.push(i);
            }
        }
        let missing: Vec<usize> = (0..self.rows.len())
            .filter(|i| self.rows[*i].status == Status::Missing)
            .collect();
        for i in missing {
            self.emit(Event::Recording {
                report: self.rows[i].clone(),
            });
        }
        let paths: Vec<PathBuf> = to_read.iter().map(|&i| self.rows[i].path.clone()).collect();
        let sizes: Vec<u64> = paths
            .iter()
            .map(|p| std::fs::metadata(p).map_or(0, |m| m.len()))
            .collect();
        self.emit(Event::Started {
            recordings: paths.len(),
            bytes: sizes.iter().sum(),
        });
        // Where a file is now (the quarantine moves when this run creates the dataset).
        let relocated = std::sync::Arc::clone(&self.relocated);
        let read = |i: usize| {
            let path = relocate(&paths[i], &relocated.lock().unwrap());
            self.settings.reader.read(&path)
        };
        let threads = match self.settings.read_threads {
            0 => std::thread::available_parallelism().map_or(4, |n| n.get()),
            n => n,
        };
        let budget = self.settings.batch_bytes.max(1);
        read::read_in_order(&sizes, read, threads, budget, |d| match d {
            read::Delivery::Read { index, bytes } => {
                self.emit(Event::Read {
                    path: self.rows[to_read[index]].path.clone(),
                    bytes,
                });
                ControlFlow::Continue(())
            }
            read::Delivery::Ready { index, result } => {
                if self.observer.cancelled() {
                    self.flush();
                    if self.failure.is_none() {
                        self.stop(Failure {
                            kind: "cancelled".into(),
                            message: "the run was cancelled".into(),
                            file: None,
                            repair: None,
                            version: None,
                        });
                    }
                    return ControlFlow::Break(());
                }
                self.judge(to_read[index], result);
                if self.batch.bytes >= budget {
                    self.flush();
                }
                if self.failure.is_some() {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            }
        });
        if self.failure.is_none() {
            self.flush();
        }
    }

    /// A recording, read: rejected, or accepted into the batch.
    fn judge(&mut self, row: usize, result: std::result::Result<Recording, IngestError>) {
        let rec = match result {
            Ok(rec) => rec,
            Err(e) => return self.reject(row, Stage::Read, &e, None),
        };
        let r = &mut self.rows[row];
        r.episodes = rec.episodes.len();
        r.frames = rec.frames();
        r.import = rec.import.clone();
        if let Some(t) = &rec.truncated {
            r.set_error(&t.to_error(&rec.path));
        }
        if !rec.episodes.is_empty() {
            let sink = self.sink.as_mut().expect("a run with a dataset");
            if let Err(e) = sink.check(&rec.episodes) {
                return self.reject_by_dataset(row, &e);
            }
        }
        self.batch.push(row, rec);
    }

    /// Rejects a recording the dataset refused.
    fn reject_by_dataset(&mut self, row: usize, e: &CurateError) {
        let path = self.rows[row].path.clone();
        // An imported file has no collab.v1 episode channel to point at.
        let as_ingest = dataset_rejection(&path, self.rows[row].import.is_some(), e);
        self.reject(row, Stage::Dataset, &as_ingest, Some(e));
    }

    fn reject(&mut self, row: usize, stage: Stage, e: &IngestError, cause: Option<&CurateError>) {
        let r = &mut self.rows[row];
        r.status = Status::Rejected;
        r.episodes = 0;
        r.frames = 0;
        r.stage = Some(stage);
        r.location = cause.map(|c| ErrorLocation {
            field: rejected_field(c),
            ..Default::default()
        });
        r.set_error(e);
        r.dataset_error_kind = cause.map(|c| c.kind().to_string());
        let path = r.path.clone();
        if let Some(q) = self.q.clone() {
            let outcome = if !collab_ingest::Quarantine::applies_to(e) {
                Err((format!("{} errors are not quarantined", e.kind()), false))
            } else if self.moved.contains(&path) {
                Err(("given twice; quarantined once".to_string(), false))
            } else {
                match q.admit(&path, e, &self.settings.tool) {
                    Ok(reason) => Ok(q.path_of(&reason.name)),
                    Err(err) => Err((err.to_string(), true)),
                }
            };
            match outcome {
                Ok(to) => {
                    self.moved.insert(path.clone());
                    self.rows[row].quarantined = Some(to.clone());
                    self.emit(Event::Quarantined { path, to });
                }
                Err((why, failed)) => {
                    self.rows[row].quarantine_error = Some(why.clone());
                    self.emit(Event::NotQuarantined { path, why, failed });
                }
            }
        }
        self.emit(Event::Recording {
            report: self.rows[row].clone(),
        });
    }

    /// The dataset's own quarantine lives in its store: a dataset created by this run took the
    /// folder (and the quarantine in it) as its store, so entries quarantined before moved.
    fn follow_quarantine(&mut self) {
        let (Some(q), QuarantinePolicy::Dataset) = (&self.q, &self.settings.quarantine) else {
            return;
        };
        let now = default_quarantine_dir(self.dataset);
        let was = q.dir().to_path_buf();
        if now == was {
            return;
        }
        self.relocated
            .lock()
            .unwrap()
            .push((was.clone(), now.clone()));
        let moved = |p: &mut PathBuf| *p = relocate(p, &[(was.clone(), now.clone())]);
        for r in &mut self.rows {
            moved(&mut r.path);
            if let Some(p) = &mut r.quarantined {
                moved(p);
            }
        }
        for s in &mut self.skipped {
            moved(&mut s.path);
        }
        self.moved = self
            .moved
            .drain()
            .map(|mut p| {
                moved(&mut p);
                p
            })
            .collect();
        self.q = Some(Quarantine::new(now));
    }

    /// Commits the batch as one version. An append that refuses one recording's episodes
    /// rejects that recording and tries again with the others.
    fn flush(&mut self) {
        if self.failure.is_some() {
            return;
        }
        let mut batch = std::mem::take(&mut self.batch);
        while !batch.members.is_empty() {
            if batch.episodes.is_empty() {
                // Recordings with no complete episode: accepted, nothing to commit.
                return self.settle(&batch, None);
            }
            self.emit(Event::Committing {
                recordings: batch.members.len(),
                episodes: batch.episodes.len(),
                frames: batch.frames(),
            });
            let imports: Vec<serde_json::Value> = batch
                .members
                .iter()
                .filter_map(|&(row, _, _)| self.rows[row].import.as_ref())
                .filter_map(|r| serde_json::to_value(r).ok())
                .collect();
            let sink = self.sink.as_mut().expect("a run with a dataset");
            let appended = sink.append(&batch.episodes, &imports);
            self.follow_quarantine();
            match appended {
                Ok(rep) => return self.settle(&batch, Some(rep)),
                Err(e) => match culprit(&batch, &e) {
                    Some(m) => {
                        let row = batch.members[m].0;
                        batch.remove(m);
                        self.reject_by_dataset(row, &e);
                    }
                    None => return self.fail_batch(&batch, &e),
                },
            }
        }
    }

    /// The batch's recordings after a successful append (or none needed).
    fn settle(&mut self, batch: &Batch, rep: Option<AppendReport>) {
        let mut added: HashMap<(&str, &str), usize> = HashMap::new();
        if let Some(rep) = &rep {
            for e in &rep.episodes {
                *added
                    .entry((e.recording_uid.as_str(), e.uid.as_str()))
                    .or_default() += 1;
            }
        }
        let version = rep.as_ref().and_then(|r| r.version);
        let mut with_new = 0;
        let mut source: HashMap<(String, String), PathBuf> = HashMap::new();
        for &(row, start, len) in &batch.members {
            let (mut n_added, mut n_skipped) = (0, 0);
            for ep in &batch.episodes[start..start + len] {
                source
                    .entry((ep.recording_uid.clone(), ep.uid.clone()))
                    .or_insert_with(|| self.rows[row].path.clone());
                match added.get_mut(&(ep.recording_uid.as_str(), ep.uid.as_str())) {
                    Some(n) if *n > 0 => {
                        *n -= 1;
                        n_added += 1;
                    }
                    _ => n_skipped += 1,
                }
            }
            let r = &mut self.rows[row];
            r.episodes_added = n_added;
            r.episodes_skipped = n_skipped;
            r.version = if n_added > 0 { version } else { None };
            r.status = if r.error_kind.as_deref() == Some("truncated") {
                Status::Truncated
            } else if len > 0 && n_added == 0 {
                Status::AlreadyPresent
            } else {
                Status::Ingested
            };
            with_new += usize::from(n_added > 0);
        }
        if let Some(rep) = rep {
            self.totals = (rep.total_episodes, rep.total_frames);
            let commit = rep.version.map(|v| CommitReport {
                version: v,
                attempts: Some(rep.attempts),
                episodes: Some(rep.episodes.len()),
                frames: Some(rep.frames),
                recordings: with_new,
                published: true,
            });
            if let Some(c) = &commit {
                self.attempts += rep.attempts;
                self.commits.push(c.clone());
            }
            self.emit(Event::Committed { commit });
            for s in rep.skipped {
                let key = (s.recording_uid.clone(), s.episode_uid.clone());
                let skipped = Skipped {
                    path: source.get(&key).cloned().unwrap_or_default(),
                    recording_uid: s.recording_uid,
                    episode_uid: s.episode_uid,
                    episode_index: s.episode_index,
                    version: s.version,
                    reason: s.reason.to_string(),
                };
                self.skipped.push(skipped.clone());
                self.emit(Event::AlreadyPresent { skipped });
            }
        }
        self.release(batch);
    }

    /// The batch's accepted recordings that came from the quarantine leave it (their episodes
    /// are committed); then each reaches its final status.
    fn release(&mut self, batch: &Batch) {
        for &(row, _, _) in &batch.members {
            if let Some(q) = self.q.clone() {
                let path = self.rows[row].path.clone();
                if let Some(name) = self.rows[row].name.clone().or_else(|| q.name_of(&path)) {
                    match q.release(&name) {
                        Ok(()) => {
                            self.rows[row].released = true;
                            self.emit(Event::Released { path, name });
                        }
                        Err(e) => {
                            self.rows[row].quarantine_error = Some(e.to_string());
                            self.emit(Event::NotReleased {
                                path,
                                name,
                                why: e.to_string(),
                            });
                        }
                    }
                }
            }
            self.emit(Event::Recording {
                report: self.rows[row].clone(),
            });
        }
    }

    /// An append failed for a reason that is not one recording's: the run stops. A commit that
    /// landed but did not publish is reported as such.
    fn fail_batch(&mut self, batch: &Batch, e: &CurateError) {
        if let CurateError::PublishPending { version, .. } = e {
            for &(row, _, _) in &batch.members {
                let r = &mut self.rows[row];
                r.status = Status::PublishPending;
                r.version = Some(*version);
            }
            self.commits.push(CommitReport {
                version: *version,
                attempts: None,
                episodes: None,
                frames: None,
                recordings: batch.members.len(),
                published: false,
            });
            self.stop(Failure::from_error(self.dataset, e));
            // The episodes are committed (durable): the recordings may leave the quarantine.
            return self.release(batch);
        }
        self.stop(Failure::from_error(self.dataset, e));
        for &(row, _, _) in &batch.members {
            self.emit(Event::Recording {
                report: self.rows[row].clone(),
            });
        }
    }

    fn report(self) -> Report {
        let committed =
            |r: &&RecordingReport| matches!(r.status, Status::Ingested | Status::Truncated);
        Report {
            dataset: self.dataset.to_path_buf(),
            version: self.commits.last().map(|c| c.version),
            attempts: self.attempts,
            episodes_added: self
                .rows
                .iter()
                .filter(committed)
                .map(|r| r.episodes_added)
                .sum(),
            frames_added: self.commits.iter().filter_map(|c| c.frames).sum(),
            commits: self.commits,
            skipped: self.skipped,
            total_episodes: self.totals.0,
            total_frames: self.totals.1,
            quarantine: self.q.map(|q| q.dir().to_path_buf()),
            failure: self.failure,
            recordings: self.rows,
        }
    }
}

/// `p` after the folder moves in `moves` (each `(was, now)`, in order).
fn relocate(p: &Path, moves: &[(PathBuf, PathBuf)]) -> PathBuf {
    let mut p = p.to_path_buf();
    for (was, now) in moves {
        if let Ok(rest) = p.strip_prefix(was) {
            p = now.join(rest);
        }
    }
    p
}

/// The batch member an append error is about, when it is about one recording's episodes (the
/// dataset refuses them); None when the error is about the dataset or the store.
fn culprit(batch: &Batch, e: &CurateError) -> Option<usize> {
    let holds = |m: &(usize, usize, usize), rec: Option<&str>, uid: &str| {
        batch.episodes[m.1..m.1 + m.2]
            .iter()
            .any(|ep| ep.uid == uid && rec.is_none_or(|r| ep.recording_uid == r))
    };
    match e {
        CurateError::FeatureMismatch { episode, .. }
        | CurateError::InvalidEpisode { episode, .. } => {
            batch.members.iter().position(|m| holds(m, None, episode))
        }
        // The later of two with one identity is the one that conflicts.
        CurateError::EpisodeConflict {
            recording_uid,
            episode_uid,
            ..
        } => batch
            .members
            .iter()
            .rposition(|m| holds(m, Some(recording_uid), episode_uid)),
        _ => None,
    }
}

/// The field a dataset-stage rejection is about: the error's own, or the first feature a
/// feature mismatch names.
fn rejected_field(e: &CurateError) -> Option<String> {
    if let Some(f) = e.field() {
        return Some(f.to_string());
    }
    match e {
        CurateError::FeatureMismatch { differences, .. } => {
            let d = differences.first()?;
            if let Some(rest) = d.strip_prefix('`') {
                return rest.split_once('`').map(|(k, _)| k.to_string());
            }
            d.starts_with("fps ").then(|| "fps".to_string())
        }
        CurateError::EpisodeConflict { .. } => Some("episode_uid".into()),
        _ => None,
    }
}

/// A dataset-stage rejection as the located [`IngestError`] that the report and the quarantine
/// reason carry: the recording's file, the episode, and where it applies the episode-start
/// channel (features, sizes, cameras and fps come from the episode's start event).
// TODO(ingest): a dedicated IngestError variant (e.g. kind `incompatible`) would name these
// better than `bad_episode_start` / `invalid_field`; until then the store's kind is in
// `RecordingReport::dataset_error_kind`.
fn dataset_rejection(path: &Path, imported: bool, e: &CurateError) -> IngestError {
    let mut at = Location::file(path);
    if !imported {
        at = at.with_channel(EPISODE_CHANNEL);
    }
    if let Some(uid) = e.episode_uid() {
        at = at.with_episode(uid);
    }
    let at = Box::new(at);
    match e {
        CurateError::FeatureMismatch { path: info, differences, .. } => IngestError::IncompatibleEpisode {
            at,
            reason: format!("{} ({})", differences.join("; "), info.display()),
        },
        CurateError::InvalidEpisode { field, reason, .. } => {
            IngestError::IncompatibleEpisode { at, reason: format!("{}: {reason}", field.trim_start_matches("meta.")) }
        }
        CurateError::EpisodeConflict { recording_uid, committed, committed_hash, new_hash, .. } => {
            IngestError::EpisodeConflict {
                at,
                reason: format!(
                    "recording {recording_uid} {committed} with content hash {committed_hash}, this one has \
                     {new_hash}: same uid, different content"
                ),
            }
        }
        other => IngestError::IncompatibleEpisode { at, reason: format!("the dataset refuses it: {other}") },
    }
}

/// Decoded size of a recording's episodes: what it holds in memory until committed, and what
/// [`Settings::batch_bytes`] is measured in.
pub fn decoded_bytes(rec: &Recording) -> u64 {
    rec.episodes.iter().map(episode_bytes).sum()
}

fn episode_bytes(ep: &Episode) -> u64 {
    let n = ep.len() as u64;
    let columns = 8 * ep.timestamps.len() as u64
        + 4 * (ep.states.len() + ep.actions.len() + ep.expert_latency_s.len() + ep.rewards.len())
            as u64
        + 2 * n;
    let frames: u64 = ep
        .cameras
        .values()
        .flat_map(|c| &c.frames)
        .map(|f| f.len() as u64 + 24)
        .sum();
    columns + frames + 1024
}
