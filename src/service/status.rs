//! `GET /`: gathers the status page's view (datasets, each configured model's scheduler,
//! jobs, versions with their evaluations and gate decisions) and renders it with
//! `status_page`. A browser cannot send a bearer header, so `/?token=T` (a read token)
//! answers with a cookie holding it and a redirect to `/`; the cookie is accepted on `/` only.

use super::config::ModelConfig;
use super::error::ApiError;
use super::state::Shared;
use super::status_page::{
    render, render_with_refresh, BufferRow, DatasetRow, DecisionRow, JobRow, ModelStatus,
    StatusView, SuccessRow, VersionRow,
};
use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use collab_curate::DatasetReader;
use collab_registry::{Evaluation, Registry};
use serde::Deserialize;

pub const COOKIE: &str = "collab_token";

#[derive(Debug, Deserialize)]
pub struct PageQuery {
    /// A read token, traded for a cookie (then the address bar no longer shows it).
    token: Option<String>,
    /// Seconds between reloads; 0 turns reloading off (default `status_page::REFRESH_S`).
    refresh: Option<u32>,
}

pub async fn page(
    State(s): State<Shared>,
    Query(q): Query<PageQuery>,
) -> Result<Response, ApiError> {
    if let Some(t) = q.token {
        // The auth layer already checked it (it accepts `?token=` on this route).
        let cookie = format!("{COOKIE}={t}; HttpOnly; SameSite=Strict; Path=/");
        let to = match q.refresh {
            Some(r) => format!("/?refresh={r}"),
            None => "/".into(),
        };
        return Ok((
            StatusCode::SEE_OTHER,
            [(header::SET_COOKIE, cookie), (header::LOCATION, to)],
        )
            .into_response());
    }
    let view = tokio::task::spawn_blocking(move || view(&s))
        .await
        .map_err(ApiError::internal)??;
    let html = match q.refresh {
        None => render(&view),
        Some(0) => render_with_refresh(&view, None),
        Some(n) => render_with_refresh(&view, Some(n)),
    };
    Ok(Html(html).into_response())
}

fn view(s: &Shared) -> Result<StatusView, ApiError> {
    let datasets = s
        .dataset_names()
        .iter()
        .filter_map(|n| {
            DatasetReader::open(s.dataset_path(n))
                .and_then(|r| dataset_row(n, &r))
                .ok()
        })
        .collect();
    let models = s.with_registry(|reg| {
        s.config
            .models
            .iter()
            .map(|m| model_status(s, reg, m))
            .collect::<collab_registry::Result<Vec<_>>>()
    })?;
    Ok(StatusView {
        generated_at: collab_ingest::writer::now_rfc3339(),
        service_version: env!("CARGO_PKG_VERSION").into(),
        datasets,
        models,
    })
}

fn dataset_row(name: &str, r: &DatasetReader) -> collab_curate::Result<DatasetRow> {
    Ok(DatasetRow {
        name: name.into(),
        version: r.version(),
        episodes: r.info().total_episodes,
        frames: r.info().total_frames,
        expert_frames: r
            .episodes()?
            .iter()
            .map(|e| {
                e.collab
                    .as_ref()
                    .map_or(0, |c| c.expert_steps.max(0) as u64)
            })
            .sum(),
    })
}

/// The 95% Wilson interval of `k` successes in `n`.
fn wilson(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (z, n, p) = (1.959964_f64, n as f64, k as f64 / n as f64);
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    ((c - h).max(0.0), (c + h).min(1.0))
}

fn success_row(e: &Evaluation) -> SuccessRow {
    let n = e.episodes.len() as u64;
    let k = e.episodes.iter().filter(|x| x.success).count() as u64;
    let (lo, hi) = wilson(k, n);
    SuccessRow {
        setting: e.setting(),
        rate: if n == 0 {
            f64::NAN
        } else {
            k as f64 / n as f64
        },
        lo,
        hi,
        episodes: n,
    }
}

fn model_status(
    s: &Shared,
    reg: &Registry,
    m: &ModelConfig,
) -> collab_registry::Result<ModelStatus> {
    let state = reg
        .scheduler_state(&m.name)?
        .and_then(|row| serde_json::from_value::<collab_trainer::SchedulerState>(row.state).ok())
        .unwrap_or_else(|| collab_trainer::SchedulerState::new(&m.name));
    let fill = s.scheduler.fill(&m.name);
    let buffer = BufferRow {
        expert_frames: fill.as_ref().map_or(0, |f| f.expert_frames),
        expert_episodes: fill.as_ref().map_or(0, |f| f.expert_episodes),
        need_frames: m.buffer.expert_frames,
        need_episodes: m.buffer.expert_episodes,
        since_version: state.since_version,
        head_version: fill.as_ref().and_then(|f| f.head_version),
    };
    let jobs = reg
        .jobs(Some(&m.name), 20)?
        .iter()
        .map(|r| job_row(&super::scheduler::job_json(s, r)))
        .collect();
    let (versions, production) = match reg.versions(&m.name) {
        Ok(vs) => {
            let decisions = reg.decisions(&m.name)?;
            let plan = super::scheduler::plan_setting(m);
            let mut rows = Vec::new();
            for v in &vs {
                let evs =
                    reg.evaluations(&collab_registry::ModelRef::version(&v.model, v.version))?;
                let ev = evs
                    .iter()
                    .rev()
                    .find(|e| e.setting() == plan)
                    .or(evs.last());
                let decision = decisions
                    .iter()
                    .rev()
                    .find(|d| d.candidate == v.version && d.alias == m.alias)
                    .map(|d| DecisionRow {
                        id: d.id,
                        outcome: d.outcome.as_str().into(),
                        reasons: d.reasons.clone(),
                        p_value: d.evidence["judgement"]["p_value"].as_f64(),
                    });
                rows.push(VersionRow {
                    version: v.version,
                    created_at: v.created_at.clone(),
                    dataset: v.dataset.as_ref().map_or_else(String::new, |p| {
                        let name = std::path::Path::new(&p.dir)
                            .file_name()
                            .map_or_else(|| p.dir.clone(), |n| n.to_string_lossy().into_owned());
                        match p.version {
                            Some(n) => format!("{name}@{n}"),
                            None => name,
                        }
                    }),
                    aliases: v.aliases.clone(),
                    success: ev.map(success_row),
                    decision,
                });
            }
            let production = vs
                .iter()
                .find(|v| v.aliases.contains(&m.alias))
                .map(|v| v.version);
            (rows, production)
        }
        Err(collab_registry::RegistryError::UnknownModel(_)) => (Vec::new(), None),
        Err(e) => return Err(e),
    };
    Ok(ModelStatus {
        name: m.name.clone(),
        dataset: m.dataset.clone(),
        phase: super::scheduler::serde_name(state.phase),
        rounds: state.rounds,
        buffer,
        production,
        jobs,
        versions,
    })
}

fn job_row(j: &serde_json::Value) -> JobRow {
    let st = &j["status"];
    let p = &st["progress"];
    let detail = match (p["step"].as_u64(), p["steps"].as_u64()) {
        (Some(a), Some(b)) => Some(match p["loss"].as_f64() {
            Some(l) => format!("step {a}/{b}, loss {l:.4}"),
            None => format!("step {a}/{b}"),
        }),
        _ => st["error"].as_str().map(String::from),
    };
    JobRow {
        id: j["id"].as_str().unwrap_or_default().into(),
        kind: j["kind"].as_str().unwrap_or_default().into(),
        state: j["state"].as_str().unwrap_or_default().into(),
        attempt: st["attempt"].as_u64().unwrap_or(0) as u32,
        fraction: st["fraction"].as_f64(),
        elapsed_s: st["elapsed_s"].as_f64().unwrap_or(0.0),
        detail,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn wilson_matches_known_intervals() {
        // 3 of 6 (the evaluate command prints [18.8%, 81.2%]).
        let (lo, hi) = super::wilson(3, 6);
        assert!(
            (lo - 0.1876).abs() < 1e-3 && (hi - 0.8124).abs() < 1e-3,
            "{lo} {hi}"
        );
        assert_eq!(super::wilson(0, 0), (0.0, 1.0));
        let (lo, hi) = super::wilson(3, 3);
        assert!((lo - 0.4385).abs() < 1e-3 && hi == 1.0, "{lo} {hi}");
    }
}
