//! `collab-curate`: the LeRobot v3.0 dataset store.
//!
//! - [`Dataset`] creates a dataset and appends [`collab_ingest::Episode`]s to it, in two
//!   phases ([`Dataset::write_files`], [`Dataset::refresh_meta`]).
//! - [`DatasetReader`] reads any LeRobot v3.0 dataset (ours or LeRobot's own).
//! - [`validate()`] checks one against LeRobot's invariants and ours.
//! - [`stats`] computes and aggregates stats as LeRobot does.
//! - [`versions`]: the commit log (Delta Lake style), checkout, diff, verify, gc.
//!
//! The format is documented in docs/dataset-format.md.

pub mod dataset_ref;
pub mod episodes;
pub mod error;
pub mod features;
pub mod frames;
mod fsio;
pub mod info;
pub mod layout;
pub mod loader;
pub mod operators;
pub mod options;
mod parquet_io;
pub mod pipeline;
pub mod reader;
pub mod remote;
pub mod select;
pub mod stage;
pub mod stats;
pub mod tasks;
pub mod validate;
pub mod versions;
pub mod writer;

pub use dataset_ref::{DatasetRef, VersionSpec};
pub use episodes::{CollabEpisode, EpisodeRecord, VideoSpan};
pub use error::{CurateError, Result};
pub use features::{Feature, Features};
pub use info::DatasetInfo;
pub use layout::{Layout, LayoutKind};
pub use loader::{Batch, Loader, LoaderOptions, Selection, Windows};
pub use options::StoreOptions;
pub use pipeline::{Report as IngestReport, Settings as IngestSettings};
pub use reader::{
    CameraFrame, CameraInfo, CameraStorage, DatasetReader, EpisodeFrames, VectorColumn,
};
pub use select::{expert_share, EpisodeFilter};
pub use stage::{SkippedEpisode, StagedAppend};
pub use stats::{FeatureStats, Stats};
pub use validate::{validate, Violation};
pub use versions::{
    checkout, checkout_ref, diff, gc, gc_with, repair, verify, Commit, GcOptions, Log, Problem,
    ProblemKind, RepairReport, Snapshot, VerifyReport, VersionDiff,
};
pub use writer::{AppendReport, AppendedEpisode, Dataset, DatasetSpec};
