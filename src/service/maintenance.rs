//! The maintenance pass: keeps every dataset the service appends to cheap to open however
//! many commits it makes. Every `compact_every` commits since the dataset's last compaction
//! it merges the small files the appends left (`Dataset::compact`), then runs gc, which
//! removes the files compactions older than `gc_grace_s` replaced and packs the old commits
//! into a log segment (`collab-data compact`, `collab-data gc --pack-log`; the formats are in
//! docs/dataset-format.md).
//!
//! It runs on the scheduler's thread between passes, holding the dataset's lock, so an
//! upload to that dataset waits for it rather than rebasing over it. gc is skipped while a
//! job runs: a training job reads the version it was given, which a compaction may have
//! replaced. A failure is logged and tried again at the next pass; it never touches
//! accepted data (both steps commit or do nothing).

use super::state::AppState;
use collab_curate::versions::{self, CompactOptions, Operation};
use collab_curate::{Dataset, GcOptions};
use std::collections::HashMap;
use std::sync::Mutex;
use std::time::Duration;

/// What the pass knows of each dataset: the HEAD it last looked at and the version of its
/// newest compaction (commits since then count towards the next).
#[derive(Default)]
pub struct Maintenance {
    seen: Mutex<HashMap<String, Seen>>,
}

#[derive(Clone, Copy)]
struct Seen {
    head: u64,
    last_compaction: u64,
}

/// One pass over every dataset.
pub fn pass(app: &AppState) {
    let every = app.config.maintenance.compact_every;
    if every == 0 {
        return;
    }
    for name in app.dataset_names() {
        if let Err(e) = maintain(app, &name, every) {
            tracing::warn!(dataset = %name, "maintenance: {e:#}");
        }
    }
}

fn maintain(app: &AppState, name: &str, every: u64) -> anyhow::Result<()> {
    if app.dataset_url(name).is_some() {
        // Compaction and gc run on local stores; a remote's are not built yet (docs/deploy.md).
        return Ok(());
    }
    let path = app.dataset_path(name);
    if !versions::has_log(&path) {
        return Ok(());
    }
    let log = versions::open_log(&path)?;
    let Some(head) = log.head()? else {
        return Ok(());
    };
    let known = app.maintenance.seen(name);
    if known.is_some_and(|s| s.head == head) {
        return Ok(());
    }
    let last_compaction = match known {
        Some(s) => s.last_compaction,
        None => last_compaction(&log, head, every)?,
    };
    app.maintenance.remember(name, head, last_compaction);
    if head - last_compaction < every {
        return Ok(());
    }
    let lock = app.dataset_lock(name);
    let _held = lock.lock().unwrap_or_else(|p| p.into_inner());
    let report = Dataset::open(&path)?.compact(&CompactOptions::default())?;
    // Nothing worth merging still resets the count: the next try is `every` commits on.
    let now = report.version.unwrap_or(report.base_version);
    app.maintenance.remember(name, now, now);
    if let Some(v) = report.version {
        app.metrics.compactions.with_label_values(&[name]).inc();
        tracing::info!(
            dataset = %name,
            version = v,
            data_files = format!("{} -> {}", report.data_files_removed, report.data_files_added),
            episodes_files = format!("{} -> {}", report.episodes_files_removed, report.episodes_files_added),
            "maintenance: compacted"
        );
    }
    if app.scheduler.has_jobs() {
        tracing::debug!(dataset = %name, "maintenance: gc waits for the running job");
        return Ok(());
    }
    let gc = collab_curate::gc_with(
        &path,
        &GcOptions {
            grace_period: Duration::from_secs(app.config.maintenance.gc_grace_s),
            dry_run: false,
            pack_log: app.config.maintenance.pack_log,
        },
    )?;
    app.metrics.gc_bytes_freed.inc_by(gc.bytes_freed);
    tracing::info!(
        dataset = %name,
        removed = gc.removed.len(),
        bytes_freed = gc.bytes_freed,
        packed = gc.log_packed.as_ref().map_or(0, |p| p.commits_packed),
        "maintenance: gc"
    );
    Ok(())
}

/// The version of the newest compaction among the last `window` commits up to `head`
/// (else the version `window` commits back: a dataset never compacted counts from there).
fn last_compaction(log: &versions::Log, head: u64, window: u64) -> anyhow::Result<u64> {
    let floor = head.saturating_sub(window);
    for v in (floor + 1..=head).rev() {
        if log
            .read(v)?
            .is_some_and(|c| c.operation == Operation::Compact)
        {
            return Ok(v);
        }
    }
    Ok(floor)
}

impl Maintenance {
    fn seen(&self, name: &str) -> Option<Seen> {
        self.lock().get(name).copied()
    }

    fn remember(&self, name: &str, head: u64, last_compaction: u64) {
        self.lock().insert(
            name.to_string(),
            Seen {
                head,
                last_compaction,
            },
        );
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<String, Seen>> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner())
    }
}
