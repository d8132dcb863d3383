//! The HTTP API: routes, their scopes, and the handlers (thin: each calls a crate from a
//! blocking thread and returns its JSON).

use super::auth;
use super::error::ApiError;
use super::scheduler;
use super::state::{check_dataset_name, Shared};
use super::upload::upload;
use axum::extract::rejection::{JsonRejection, PathRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Extension, MatchedPath, Path, Query, Request, State};
use axum::http::StatusCode;
use axum::middleware::{from_fn_with_state, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use collab_curate::{versions, DatasetReader};
use collab_registry::{ModelRef, Rules, Selector};
use serde::Deserialize;
use serde_json::{json, Value};
use std::time::Instant;

pub fn router(state: Shared) -> Router {
    let read = Router::new()
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/v1/datasets", get(datasets))
        .route("/v1/datasets/{name}", get(dataset))
        .route("/v1/datasets/{name}/versions", get(dataset_versions))
        .route("/v1/models", get(models))
        .route("/v1/models/{model}", get(model))
        .route("/v1/models/{model}/evaluations", get(evaluations))
        .route("/v1/models/{model}/history", get(history))
        .route("/v1/decisions/{id}", get(decision))
        .route("/v1/datasets/{name}/buffer", get(buffer))
        .route("/v1/scheduler", get(scheduler_all))
        .route("/v1/scheduler/{model}", get(scheduler_one))
        .route("/v1/jobs", get(jobs))
        .route("/v1/jobs/{id}", get(job))
        .route("/v1/jobs/{id}/logs", get(job_logs))
        .route_layer(from_fn_with_state(state.clone(), auth::read));
    let ingest = Router::new()
        .route("/v1/datasets/{name}/recordings", post(upload))
        .route_layer(from_fn_with_state(state.clone(), auth::ingest))
        .layer(DefaultBodyLimit::disable()); // upload.rs enforces max_upload_bytes itself
    let admin = Router::new()
        .route("/v1/models/{model}/promote", post(promote))
        .route("/v1/models/{model}/rollback", post(rollback))
        .route("/v1/jobs/{id}/cancel", post(cancel_job))
        .route_layer(from_fn_with_state(state.clone(), auth::admin));
    let page = Router::new()
        .route("/", get(super::status::page))
        .route_layer(from_fn_with_state(state.clone(), auth::page));
    Router::new()
        .route("/healthz", get(healthz))
        .merge(page)
        .merge(read)
        .merge(ingest)
        .merge(admin)
        .fallback(not_found)
        .layer(from_fn_with_state(state.clone(), track))
        .with_state(state)
}

/// Counts every request and its latency by route pattern.
async fn track(State(s): State<Shared>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |p| p.as_str().to_string());
    let t0 = Instant::now();
    let resp = next.run(req).await;
    let m = &s.metrics;
    m.request_seconds
        .with_label_values(&[&route])
        .observe(t0.elapsed().as_secs_f64());
    m.requests
        .with_label_values(&[&route, resp.status().as_str()])
        .inc();
    resp
}

async fn not_found() -> ApiError {
    ApiError::new(StatusCode::NOT_FOUND, "not_found", "no such route")
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

async fn healthz() -> Json<Value> {
    Json(json!({"status": "ok"}))
}

async fn readyz(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    blocking(move || {
        s.with_registry(|r| r.models().map(|m| m.len()))?;
        std::fs::create_dir_all(s.config.datasets_dir()).map_err(ApiError::internal)?;
        Ok(Json(json!({"ready": true})))
    })
    .await
}

async fn metrics(State(s): State<Shared>) -> impl IntoResponse {
    (
        [(
            axum::http::header::CONTENT_TYPE,
            "text/plain; version=0.0.4",
        )],
        s.metrics.render(),
    )
}

async fn datasets(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    blocking(move || {
        let names = s.dataset_names();
        Ok(Json(json!(names)))
    })
    .await
}

async fn dataset(
    State(s): State<Shared>,
    Path(name): Path<String>,
) -> Result<Json<Value>, ApiError> {
    check_dataset_name(&name)?;
    blocking(move || {
        let path = s.fresh_dataset_path(&name)?;
        let reader = DatasetReader::open(&path)?;
        let mut v = crate::cli::info::summary(&reader)?;
        v["dataset"] = json!(name);
        v["version"] = json!(reader.version());
        Ok(Json(v))
    })
    .await
}

async fn dataset_versions(
    State(s): State<Shared>,
    Path(name): Path<String>,
) -> Result<Json<Value>, ApiError> {
    check_dataset_name(&name)?;
    blocking(move || {
        let log = versions::open_log(s.fresh_dataset_path(&name)?)?;
        let Some(head) = log.head()? else {
            return Ok(Json(json!([])));
        };
        let commits = (0..=head)
            .rev()
            .map(|v| log.get(v).map(|c| crate::cli::log::commit_json(&c)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Json(json!(commits)))
    })
    .await
}

fn parse_ref(s: &str) -> Result<ModelRef, ApiError> {
    s.parse::<ModelRef>().map_err(ApiError::from)
}

async fn models(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    blocking(move || Ok(Json(json!(s.with_registry(|r| r.models())?)))).await
}

/// `GET /v1/models/NAME`: the model and its versions. `GET /v1/models/NAME@ALIAS` (or
/// `@N`): the deployment query, resolved and its artifact checked.
async fn model(
    State(s): State<Shared>,
    Path(model): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let r = parse_ref(&model)?;
    if model.contains('@') {
        // The deployment query answers inline: one indexed SQLite read and a few stats
        // (tens of µs, measured by bench/registry_resolve.py), less than the hand-off to the
        // blocking pool and back costs (bench/deploy_query_vs_mlflow.py).
        let res = s.with_registry(|reg| reg.resolve(&r))?;
        return Ok(Json(crate::cli::registry::resolved_json(&res)));
    }
    blocking(move || {
        let (m, v) = s.with_registry(|reg| Ok((reg.model(&r.name)?, reg.versions(&r.name)?)))?;
        Ok(Json(json!({"model": m, "versions": v})))
    })
    .await
}

async fn evaluations(
    State(s): State<Shared>,
    Path(model): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let r = parse_ref(&model)?;
    blocking(move || Ok(Json(json!(s.with_registry(|reg| reg.evaluations(&r))?)))).await
}

async fn history(
    State(s): State<Shared>,
    Path(model): Path<String>,
) -> Result<Json<Value>, ApiError> {
    let r = parse_ref(&model)?;
    blocking(move || {
        Ok(Json(json!(
            s.with_registry(|reg| reg.history(&r.name, None))?
        )))
    })
    .await
}

/// axum's own rejections (a malformed body or path) as our JSON errors.
fn bad_json(e: JsonRejection) -> ApiError {
    ApiError::new(e.status(), "bad_request", e.body_text())
}

fn bad_query(e: QueryRejection) -> ApiError {
    ApiError::new(e.status(), "bad_request", e.body_text())
}

fn bad_path(e: PathRejection) -> ApiError {
    ApiError::new(e.status(), "bad_request", e.body_text())
}

async fn decision(
    State(s): State<Shared>,
    id: Result<Path<i64>, PathRejection>,
) -> Result<Json<Value>, ApiError> {
    let Path(id) = id.map_err(bad_path)?;
    blocking(move || Ok(Json(json!(s.with_registry(|reg| reg.decision(id))?)))).await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PromoteBody {
    alias: String,
    /// Gate rules as TOML text (default: the registry's gate.toml, else the built-in rules).
    rules: Option<String>,
    #[serde(default)]
    force: bool,
    reason: Option<String>,
    user: Option<String>,
}

/// The audit log's "who": the token's name, and whom it acts for if the body says.
fn who(caller: &auth::Caller, on_behalf_of: Option<String>) -> String {
    match on_behalf_of {
        Some(u) => format!("{u} (token {})", caller.0),
        None => format!("token {}", caller.0),
    }
}

async fn promote(
    State(s): State<Shared>,
    Extension(caller): Extension<auth::Caller>,
    Path(model): Path<String>,
    body: Result<Json<PromoteBody>, JsonRejection>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    let Json(body) = body.map_err(bad_json)?;
    let r = parse_ref(&model)?;
    if matches!(r.selector, Selector::Latest) && !model.contains('@') {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            "bad_request",
            "promote NAME@VERSION (which version to promote)",
        ));
    }
    blocking(move || {
        let who = who(&caller, body.user);
        let p = s.with_registry(|reg| {
            if body.force {
                reg.force(&r, &body.alias, &who, body.reason.as_deref().unwrap_or(""))
            } else {
                let rules = match &body.rules {
                    Some(t) => Rules::parse(t, "request body rules")?,
                    None => reg.default_rules()?,
                };
                reg.promote(&r, &body.alias, &rules, &who)
            }
        })?;
        let status = if p.event.is_some() {
            StatusCode::OK
        } else {
            StatusCode::CONFLICT
        };
        Ok((status, Json(json!(p))))
    })
    .await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RollbackBody {
    alias: String,
    reason: Option<String>,
    user: Option<String>,
}

async fn rollback(
    State(s): State<Shared>,
    Extension(caller): Extension<auth::Caller>,
    Path(model): Path<String>,
    body: Result<Json<RollbackBody>, JsonRejection>,
) -> Result<Json<Value>, ApiError> {
    let Json(body) = body.map_err(bad_json)?;
    let r = parse_ref(&model)?;
    blocking(move || {
        let who = who(&caller, body.user);
        let e = s.with_registry(|reg| {
            reg.rollback(
                &r.name,
                &body.alias,
                &who,
                body.reason.as_deref().unwrap_or(""),
            )
        })?;
        Ok(Json(json!(e)))
    })
    .await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BufferQuery {
    /// Count from this dataset version (default: the whole dataset).
    since: Option<u64>,
}

/// `GET /v1/datasets/NAME/buffer?since=V`: expert frames and episodes committed after V.
async fn buffer(
    State(s): State<Shared>,
    Path(name): Path<String>,
    q: Result<Query<BufferQuery>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    check_dataset_name(&name)?;
    let Query(q) = q.map_err(bad_query)?;
    blocking(move || {
        let fill =
            collab_trainer::expert_buffer(&s.fresh_dataset_path(&name)?, q.since).map_err(|e| {
                match e {
                    collab_trainer::TrainerError::Dataset(c) => ApiError::from(c),
                    other => ApiError::internal(other),
                }
            })?;
        Ok(Json(json!(fill)))
    })
    .await
}

/// One model's scheduler: its saved state, the buffer as last counted, the thresholds.
fn scheduler_json(s: &Shared, m: &super::config::ModelConfig) -> Result<Value, ApiError> {
    let (state, revision) = s.with_registry(|reg| {
        Ok(match reg.scheduler_state(&m.name)? {
            Some(row) => (row.state, Some(row.revision)),
            None => (json!(collab_trainer::SchedulerState::new(&m.name)), None),
        })
    })?;
    Ok(json!({
        "model": m.name,
        "dataset": m.dataset,
        "alias": m.alias,
        "state": state,
        "revision": revision,
        "buffer": s.scheduler.fill(&m.name),
        "thresholds": m.buffer,
    }))
}

async fn scheduler_all(State(s): State<Shared>) -> Result<Json<Value>, ApiError> {
    blocking(move || {
        let all = s
            .config
            .models
            .iter()
            .map(|m| scheduler_json(&s, m))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Json(json!(all)))
    })
    .await
}

async fn scheduler_one(
    State(s): State<Shared>,
    Path(model): Path<String>,
) -> Result<Json<Value>, ApiError> {
    blocking(move || {
        let m = s
            .config
            .models
            .iter()
            .find(|m| m.name == model)
            .ok_or_else(|| {
                ApiError::new(
                    StatusCode::NOT_FOUND,
                    "not_found",
                    format!("no [[models]] entry named {model:?} in the config"),
                )
            })?;
        Ok(Json(scheduler_json(&s, m)?))
    })
    .await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobsQuery {
    model: Option<String>,
    limit: Option<usize>,
}

async fn jobs(
    State(s): State<Shared>,
    q: Result<Query<JobsQuery>, QueryRejection>,
) -> Result<Json<Value>, ApiError> {
    let Query(q) = q.map_err(bad_query)?;
    blocking(move || {
        let recs = s.with_registry(|reg| reg.jobs(q.model.as_deref(), q.limit.unwrap_or(100)))?;
        let out: Vec<Value> = recs.iter().map(|r| scheduler::job_json(&s, r)).collect();
        Ok(Json(json!(out)))
    })
    .await
}

fn find_job(s: &Shared, id: &str) -> Result<collab_registry::JobRecord, ApiError> {
    s.with_registry(|reg| reg.job(id))?.ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not_found",
            format!("no job {id:?} (GET /v1/jobs lists them)"),
        )
    })
}

async fn job(State(s): State<Shared>, Path(id): Path<String>) -> Result<Json<Value>, ApiError> {
    blocking(move || Ok(Json(scheduler::job_json(&s, &find_job(&s, &id)?)))).await
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LogsQuery {
    /// `stdout` (default) or `stderr`.
    stream: Option<String>,
    /// The last this many bytes (default 65536).
    tail: Option<u64>,
}

/// `GET /v1/jobs/ID/logs?stream=stderr&tail=N`: the newest attempt's log, as text.
async fn job_logs(
    State(s): State<Shared>,
    Path(id): Path<String>,
    q: Result<Query<LogsQuery>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(q) = q.map_err(bad_query)?;
    blocking(move || {
        let j = scheduler::job_json(&s, &find_job(&s, &id)?);
        let key = match q.stream.as_deref().unwrap_or("stdout") {
            "stdout" => "stdout_log",
            "stderr" => "stderr_log",
            other => {
                return Err(ApiError::new(
                    StatusCode::BAD_REQUEST,
                    "bad_request",
                    format!("stream={other:?}: expected stdout or stderr"),
                ))
            }
        };
        let Some(path) = j["status"][key].as_str().map(std::path::PathBuf::from) else {
            return Ok("".into_response());
        };
        let text = tail(&path, q.tail.unwrap_or(65536)).map_err(ApiError::internal)?;
        Ok((
            [(
                axum::http::header::CONTENT_TYPE,
                "text/plain; charset=utf-8",
            )],
            text,
        )
            .into_response())
    })
    .await
}

fn tail(path: &std::path::Path, n: u64) -> std::io::Result<String> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(String::new()),
        Err(e) => return Err(e),
    };
    let len = f.metadata()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(n)))?;
    let mut buf = Vec::new();
    f.read_to_end(&mut buf)?;
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

/// `POST /v1/jobs/ID/cancel` (admin): the job's process group is killed; its round ends
/// rejected.
async fn cancel_job(
    State(s): State<Shared>,
    Path(id): Path<String>,
) -> Result<Json<Value>, ApiError> {
    blocking(move || {
        let rec = find_job(&s, &id)?;
        if !s.scheduler.cancel(&id) {
            return Err(ApiError::new(
                StatusCode::CONFLICT,
                "conflict",
                format!("job {id:?} is not running (state {})", rec.state),
            ));
        }
        Ok(Json(json!({"id": id, "cancelled": true})))
    })
    .await
}
