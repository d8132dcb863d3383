//! Services sharing one registry database (`[registry] database = "postgres://..."`): which
//! of them drives each model's scheduler.
//!
//! The saved scheduler state's compare-and-swap makes two saves from one revision impossible,
//! but not two services each starting the job the state names (a job starts before the state
//! changes again), registering its checkpoint, or deciding its gate. So one service holds
//! each model: the state carries `"claim": {"owner": ID}` (ID: this host and the canonical
//! data folder, the same across restarts of this service), taken by a compare-and-swap save
//! at the revision read, and renewed by a heartbeat thread (`Store::renew_scheduler_state`
//! refreshes the row's `updated_at` at an unchanged revision, every quarter of `lease_s`).
//! The others leave the model alone while the claim is fresh; a claim not renewed for
//! `lease_s` (its service died or hangs) is taken over by the next service to look, which
//! resumes the state machine where it stood. A service that finds its claim taken stops
//! the jobs it still runs of that model. A restarted service finds its own claim and goes on
//! at once. Clocks of the services' hosts are assumed to agree to well within `lease_s`.
//!
//! With SQLite (one service per registry) there are no claims: nothing here runs.

use super::super::state::AppState;
use super::ModelConfig;
use collab_registry::Registry;
use serde_json::{json, Value};
use std::sync::mpsc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// The lease, when the registry is shared (a database URL); None with SQLite.
pub(super) fn lease(app: &AppState) -> Option<Duration> {
    app.config.registry_database()?;
    Some(Duration::from_secs_f64(
        app.config.registry.lease_s.max(0.5),
    ))
}

/// This service's name in claims: `host:/canonical/data_dir`.
pub(super) fn owner(app: &AppState) -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "localhost".into());
    let dir = app.config.data_dir();
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    format!("{host}:{}", dir.display())
}

/// The saved state as this service saves it: with its claim when the registry is shared.
pub(super) fn stamp(app: &AppState, mut state: Value) -> Value {
    if lease(app).is_some() {
        state["claim"] = json!({ "owner": owner(app) });
    }
    state
}

fn holder(state: &Value) -> Option<&str> {
    state.pointer("/claim/owner").and_then(Value::as_str)
}

/// Seconds since the epoch of an RFC 3339 UTC time as the store writes it
/// (`YYYY-MM-DDTHH:MM:SSZ`, fractions ignored).
fn epoch_seconds(at: &str) -> Option<i64> {
    let num = |r: std::ops::Range<usize>| at.get(r)?.parse::<i64>().ok();
    let (y, mo, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (h, mi, s) = (num(11..13)?, num(14..16)?, num(17..19)?);
    // Howard Hinnant's days_from_civil.
    let y = if mo <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (mo + if mo > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days * 86_400 + h * 3600 + mi * 60 + s)
}

/// Whether a row saved or renewed at `updated_at` is younger than `lease` (an unreadable
/// time counts as expired: a model is never stuck behind it).
fn fresh(updated_at: &str, lease: Duration) -> bool {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() as i64);
    epoch_seconds(updated_at).is_some_and(|t| now - t < lease.as_secs_f64().ceil() as i64)
}

/// Whether this service may advance `m` now: always with SQLite; with a shared database when
/// it holds the claim, or took it (compare-and-swap) because nobody held it or its holder
/// stopped renewing it.
pub(super) fn hold(app: &AppState, reg: &mut Registry, m: &ModelConfig) -> anyhow::Result<bool> {
    let Some(lease) = lease(app) else {
        return Ok(true);
    };
    let me = owner(app);
    let row = reg.scheduler_state(&m.name)?;
    let (state, revision) = match &row {
        Some(r) => (r.state.clone(), Some(r.revision)),
        None => (
            serde_json::to_value(collab_trainer::SchedulerState::new(&m.name))?,
            None,
        ),
    };
    let other = holder(&state).filter(|h| *h != me).map(String::from);
    if holder(&state) == Some(me.as_str()) {
        return Ok(true);
    }
    if let (Some(other), Some(r)) = (&other, &row) {
        if fresh(&r.updated_at, lease) {
            stop_lost_jobs(app, m, other);
            return Ok(false);
        }
    }
    let mut claimed = state;
    claimed["claim"] = json!({ "owner": me });
    match reg.save_scheduler_state(&m.name, &claimed, revision)? {
        Some(_) => {
            match &other {
                Some(o) => {
                    tracing::warn!(model = %m.name, from = %o, "took over the scheduler of a service that stopped renewing its claim")
                }
                None => tracing::info!(model = %m.name, "claimed the scheduler"),
            }
            Ok(true)
        }
        None => Ok(false), // another service claimed or saved first
    }
}

/// Jobs of `m` this process still runs although `other` holds the model: cancelled (the
/// holder runs them now).
fn stop_lost_jobs(app: &AppState, m: &ModelConfig, other: &str) {
    let prefix = format!("{}-r", m.name);
    let ours = |id: &str| {
        id.strip_prefix(&prefix)
            .and_then(|rest| rest.split('-').next())
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
    };
    let lost: Vec<(String, Box<dyn collab_trainer::JobHandle>)> = {
        let mut jobs = app.scheduler.lock_jobs();
        let ids: Vec<String> = jobs.keys().filter(|id| ours(id)).cloned().collect();
        ids.into_iter()
            .filter_map(|id| jobs.remove(&id).map(|h| (id, h)))
            .collect()
    };
    for (id, h) in lost {
        tracing::warn!(job = %id, holder = %other, "another service holds this model now; stopping our run of the job");
        h.cancel();
    }
}

/// Renews this service's claims while it lives (its own thread, so a long inbox scan or
/// maintenance pass on the scheduler's thread never lets a claim lapse). Stops when dropped.
pub(super) struct Heartbeat {
    _stop: mpsc::Sender<()>,
}

impl Heartbeat {
    pub(super) fn start<'s>(
        scope: &'s std::thread::Scope<'s, '_>,
        app: &'s AppState,
    ) -> Option<Heartbeat> {
        let every = lease(app)? / 4;
        let (tx, rx) = mpsc::channel::<()>();
        let me = owner(app);
        let spawned = std::thread::Builder::new()
            .name("scheduler-heartbeat".into())
            .spawn_scoped(scope, move || {
                let mut reg: Option<Registry> = None;
                while let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(every) {
                    if reg.is_none() {
                        reg = app.config.open_registry(true).ok();
                    }
                    let Some(r) = reg.as_mut() else { continue };
                    for m in &app.config.models {
                        if let Err(e) = renew(r, &m.name, &me) {
                            tracing::warn!(model = %m.name, "renewing the scheduler claim: {e}");
                        }
                    }
                }
            });
        if let Err(e) = spawned {
            tracing::error!("starting the scheduler heartbeat: {e}");
        }
        Some(Heartbeat { _stop: tx })
    }
}

fn renew(reg: &mut Registry, model: &str, me: &str) -> collab_registry::Result<()> {
    if let Some(row) = reg.scheduler_state(model)? {
        if holder(&row.state) == Some(me) {
            // False: the scheduler saved meanwhile (which renewed it too), or lost it.
            reg.renew_scheduler_state(model, row.revision)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_times_read_back_as_epoch_seconds() {
        assert_eq!(epoch_seconds("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(epoch_seconds("2000-03-01T00:00:00Z"), Some(951_868_800));
        assert_eq!(epoch_seconds("2026-12-15T20:57:10Z"), Some(1_797_368_230));
        assert_eq!(epoch_seconds("garbage"), None);
        let now = collab_ingest::writer::now_rfc3339();
        assert!(fresh(&now, Duration::from_secs(5)));
        assert!(!fresh("2000-01-01T00:00:00Z", Duration::from_secs(5)));
        assert!(!fresh("not a time", Duration::from_secs(5)));
    }
}
