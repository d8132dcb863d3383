//! `POST /v1/datasets/{name}/recordings`: the MCAP body is streamed to disk (hashed on the
//! way, refused past `max_upload_bytes` before the dataset is touched), then ingested by the
//! one ingest pipeline. The result is kept under the content's sha256: the same bytes sent
//! again are answered with the earlier result and add nothing.

use super::error::ApiError;
use super::state::{check_dataset_name, AppState, Shared};
use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::Json;
use collab_curate::pipeline::{self, QuarantinePolicy, Reader, Settings, Status};
use collab_ingest::LoadedMapping;
use futures::StreamExt;
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use tokio::io::AsyncWriteExt;

static UPLOADS: AtomicU64 = AtomicU64::new(0);

/// Removes the file it names when dropped (a client that goes away mid-upload, an error):
/// uploads never leave files behind.
struct Cleanup(std::path::PathBuf);

impl Drop for Cleanup {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn too_large(limit: u64) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "too_large",
        format!("the recording is larger than max_upload_bytes = {limit}"),
    )
}

/// `?mapping=NAME`: the body is a foreign MCAP (a ROS 2 bag, ...) read through the mapping the
/// config names so (`[mappings]`, docs/mapping.md); without it, a collab.v1 recording.
#[derive(Debug, serde::Deserialize)]
pub struct UploadQuery {
    pub mapping: Option<String>,
}

pub async fn upload(
    State(state): State<Shared>,
    Path(name): Path<String>,
    Query(query): Query<UploadQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    check_dataset_name(&name)?;
    let mapping = match &query.mapping {
        None => None,
        Some(m) => Some(
            state
                .config
                .loaded_mappings
                .get(m)
                .cloned()
                .ok_or_else(|| {
                    ApiError::new(
                        StatusCode::BAD_REQUEST,
                        "unknown_mapping",
                        format!(
                            "no mapping {m:?} in the service's [mappings] (it has: {})",
                            state
                                .config
                                .loaded_mappings
                                .keys()
                                .cloned()
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    )
                })?,
        ),
    };
    let limit = state.config.max_upload_bytes;
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit) {
        return Err(too_large(limit));
    }
    let dir = state.config.uploads_dir().join(&name);
    tokio::fs::create_dir_all(dir.join("results"))
        .await
        .map_err(ApiError::internal)?;
    let n = UPLOADS.fetch_add(1, Ordering::Relaxed);
    let tmp = Cleanup(dir.join(format!(".incoming-{}-{n}", std::process::id())));
    let (sha, bytes) = stream_to(&tmp.0, body, limit).await?;
    // The same bytes through another mapping are another import.
    let result_path = dir.join("results").join(match &query.mapping {
        None => format!("{sha}.json"),
        Some(m) => format!("{sha}.{m}.json"),
    });
    if let Some(v) = replay(&result_path) {
        return Ok((status_of(&v), Json(v)));
    }
    // Each request ingests its own file (two identical uploads at once never share one).
    let file = Cleanup(dir.join(format!("{sha}-{n}.mcap")));
    tokio::fs::rename(&tmp.0, &file.0)
        .await
        .map_err(ApiError::internal)?;
    let st = state.clone();
    let ds_name = name.clone();
    let rp = result_path.clone();
    let outcome = tokio::task::spawn_blocking(move || {
        let lock = st.dataset_lock(&name);
        let _held = lock.lock().unwrap_or_else(|p| p.into_inner());
        // The same bytes may have been ingested while this request waited for the lock.
        if let Some(v) = replay(&rp) {
            return Ok(Err(v));
        }
        let report = ingest_file(&st, &name, &file.0, mapping.as_ref())?;
        let v = result_json(&ds_name, &sha, bytes, &report);
        // Only a judged recording has a result worth replaying (not a run that could not
        // proceed); written under the dataset's lock, before the next upload looks.
        if report.failure.is_none() {
            let tmp_result = rp.with_extension("json.tmp");
            std::fs::write(&tmp_result, v.to_string())
                .and_then(|_| std::fs::rename(&tmp_result, &rp))
                .map_err(ApiError::internal)?;
        }
        Ok::<_, ApiError>(Ok((report, v, file)))
    })
    .await
    .map_err(ApiError::internal)??;
    // `_file` is removed when it drops: accepted, its episodes are in the dataset now;
    // rejected, the pipeline has moved it to the quarantine already.
    let (report, v, _file) = match outcome {
        Ok(v) => v,
        Err(replayed) => return Ok((status_of(&replayed), Json(replayed))),
    };
    count(&state, &report, bytes);
    Ok((status_of(&v), Json(v)))
}

/// Ingests one recording into the dataset `name` through the pipeline (the caller holds the
/// dataset's lock): what uploads and the inbox share. A remote dataset's mirror is pulled
/// first and the commit is won on the remote.
pub fn ingest_file(
    app: &AppState,
    name: &str,
    file: &std::path::Path,
    mapping: Option<&Arc<LoadedMapping>>,
) -> Result<pipeline::Report, ApiError> {
    let (dataset, store) = app.dataset_writer(name)?;
    let settings = Settings {
        quarantine: QuarantinePolicy::Dataset,
        tool: concat!("collabd ", env!("CARGO_PKG_VERSION")).into(),
        store,
        reader: mapping.map_or(Reader::CollabV1, |m| Reader::Mapped(Arc::clone(m))),
        ..Settings::default()
    };
    pipeline::ingest(
        &dataset,
        &[file.to_path_buf()],
        &settings,
        &mut pipeline::Silent,
    )
    .map_err(ApiError::internal)
}

/// Counts an ingest in the metrics and wakes the scheduler when it committed.
pub fn count(state: &AppState, report: &pipeline::Report, bytes: u64) {
    let m = &state.metrics;
    let Some(r) = report.recordings.first() else {
        return;
    };
    m.ingested_episodes.inc_by(r.episodes_added as u64);
    if matches!(
        r.status,
        Status::Ingested | Status::AlreadyPresent | Status::Truncated
    ) {
        m.ingested_bytes.inc_by(bytes);
    }
    if r.status == Status::Rejected {
        m.rejections
            .with_label_values(&[r.error_kind.as_deref().unwrap_or("unknown")])
            .inc();
    }
    if r.episodes_added > 0 {
        state.scheduler.wake();
    }
}

fn result_json(dataset: &str, sha: &str, bytes: u64, report: &pipeline::Report) -> Value {
    let rec = report.recordings.first();
    json!({
        "dataset": dataset,
        "sha256": sha,
        "bytes": bytes,
        "status": rec.map(|r| r.status),
        "version": rec.and_then(|r| r.version),
        "episodes_added": rec.map_or(0, |r| r.episodes_added),
        "episodes_skipped": rec.map_or(0, |r| r.episodes_skipped),
        "recording": rec,
        "failure": report.failure,
        "replayed": false,
    })
}

/// The stored result of an earlier upload of the same bytes, marked as replayed.
fn replay(result_path: &std::path::Path) -> Option<Value> {
    let text = std::fs::read_to_string(result_path).ok()?;
    let mut v: Value = serde_json::from_str(&text).ok()?;
    v["replayed"] = json!(true);
    Some(v)
}

fn status_of(v: &Value) -> StatusCode {
    if !v["failure"].is_null() {
        return StatusCode::SERVICE_UNAVAILABLE;
    }
    match v["status"].as_str() {
        Some("rejected") => StatusCode::UNPROCESSABLE_ENTITY,
        Some("publish_pending") => StatusCode::ACCEPTED,
        _ => StatusCode::OK,
    }
}

/// Streams `body` into `path`; returns (sha256, bytes). Refuses past `limit` bytes.
async fn stream_to(
    path: &std::path::Path,
    body: Body,
    limit: u64,
) -> Result<(String, u64), ApiError> {
    let mut f = tokio::fs::File::create(path)
        .await
        .map_err(ApiError::internal)?;
    let mut h = Sha256::new();
    let mut n = 0u64;
    let mut stream = body.into_data_stream();
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|e| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "bad_request",
                format!("reading the upload: {e}"),
            )
        })?;
        n += chunk.len() as u64;
        if n > limit {
            return Err(too_large(limit));
        }
        h.update(&chunk);
        f.write_all(&chunk).await.map_err(ApiError::internal)?;
    }
    f.sync_all().await.map_err(ApiError::internal)?;
    Ok((format!("{:x}", h.finalize()), n))
}

/// Removes what a service killed mid-upload left in `uploads/<dataset>/` (its in-flight
/// bodies and the copies it was ingesting; results stay, they answer re-sends). Only called
/// while holding the data folder's lock, so no live upload owns these files.
pub fn remove_leftovers(uploads: &std::path::Path) {
    let Ok(datasets) = std::fs::read_dir(uploads) else {
        return;
    };
    for d in datasets.flatten() {
        let Ok(files) = std::fs::read_dir(d.path()) else {
            continue;
        };
        for f in files.flatten() {
            let name = f.file_name().to_string_lossy().into_owned();
            if name.starts_with(".incoming-") || name.ends_with(".mcap") {
                tracing::info!(file = %f.path().display(), "removing a dead service's upload leftover");
                let _ = std::fs::remove_file(f.path());
            }
        }
    }
}
