//! The flywheel (the paper's Algorithm 1, run continuously): per configured model, one
//! persisted state machine (`collab_trainer::SchedulerState`, saved in the registry's database,
//! SQLite or PostgreSQL, by compare-and-swap) driven by one scheduler thread:
//!
//! `collecting` (count the expert frames committed since the last trigger) -> `training`
//! (`collab train`, from scratch while the alias is empty, else `--init` its holder) ->
//! `evaluating` (`collab evaluate` of the incumbent, unless it already has an evaluation on
//! this plan, and of the candidate, on the same seeds) -> the gate -> `promoted` | `rejected`
//! -> `collecting`.
//!
//! Every step is written so that running it again is harmless, because a service can die
//! between any two: a state is saved before the job it names is started; a job that is not
//! running in this process is looked up in the job table (finished: its result is used) or
//! started again (after stopping what a dead service left of it; training resumes from its
//! `train_state.pt`); a checkpoint is registered once (found by its weights); an evaluation
//! is added once (found by its plan); a promotion that already happened is seen in the alias.
//! Services sharing one PostgreSQL registry take turns per model by a claim in the saved
//! state (`claim.rs`): only its holder starts jobs, registers and promotes.

use super::config::{Config, ModelConfig, RunnerKind};
use super::state::AppState;
use anyhow::{anyhow, Context};
use collab_registry::{
    parse_evaluation, Evaluation, JobRecord, ModelRef, Registry, Rules, Selector,
};
use collab_trainer::{
    expert_buffer, BufferFill, JobHandle, JobKind, JobRunner, JobSpec, JobState, JobStatus,
    LocalRunner, Phase, RayRunner, SchedulerState, Thresholds,
};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex, OnceLock};
use std::time::Duration;

mod claim;

/// Who the registry's audit log names for the scheduler's writes.
const WHO: &str = "collabd scheduler";

/// The scheduler's shared parts: the job runner, the jobs this process started, the last
/// buffer fill per model, and the wake-up signal.
pub struct Scheduler {
    /// Chosen from `[runner]` on first use (`runner`).
    runner: OnceLock<Result<Box<dyn JobRunner>, String>>,
    jobs: Mutex<HashMap<String, Box<dyn JobHandle>>>,
    fills: Mutex<HashMap<String, BufferFill>>,
    signal: Mutex<Signal>,
    changed: Condvar,
}

#[derive(Default)]
struct Signal {
    woken: bool,
    stop: bool,
}

impl Default for Scheduler {
    fn default() -> Self {
        Scheduler {
            runner: OnceLock::new(),
            jobs: Mutex::new(HashMap::new()),
            fills: Mutex::new(HashMap::new()),
            signal: Mutex::new(Signal::default()),
            changed: Condvar::new(),
        }
    }
}

/// The job runner `[runner]` names: local processes, or Ray tasks through the
/// `collab.ray.job` driver (its interpreter from `collab`: `RayRunner::python_for`).
fn make_runner(config: &Config) -> Result<Box<dyn JobRunner>, String> {
    match config.runner.kind {
        RunnerKind::Local => Ok(Box::new(LocalRunner::new())),
        RunnerKind::Ray => match config.runner.address.as_deref().map(str::trim) {
            Some(a) if !a.is_empty() => Ok(Box::new(RayRunner::new(
                a,
                RayRunner::python_for(&config.collab),
            ))),
            _ => Err(format!(
                "{}: [runner] kind = \"ray\" needs address = \"HOST:PORT\" (the cluster's GCS)",
                config.path.display()
            )),
        },
    }
}

impl Scheduler {
    /// The job runner (`[runner]`), chosen once.
    fn runner(&self, config: &Config) -> anyhow::Result<&dyn JobRunner> {
        match self.runner.get_or_init(|| make_runner(config)) {
            Ok(r) => Ok(r.as_ref()),
            Err(e) => Err(anyhow!("{e}")),
        }
    }

    /// Runs the next pass now (an upload committed).
    pub fn wake(&self) {
        let mut s = self.signal.lock().unwrap_or_else(|p| p.into_inner());
        s.woken = true;
        self.changed.notify_all();
    }

    /// Ends the loop after the pass in progress (SIGTERM).
    pub fn stop(&self) {
        let mut s = self.signal.lock().unwrap_or_else(|p| p.into_inner());
        s.stop = true;
        self.changed.notify_all();
    }

    /// Waits up to `d` or until woken; false once stopped.
    fn wait(&self, d: Duration) -> bool {
        let mut s = self.signal.lock().unwrap_or_else(|p| p.into_inner());
        if !s.woken && !s.stop {
            s = self
                .changed
                .wait_timeout(s, d)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        s.woken = false;
        !s.stop
    }

    /// The live status of a job this process started.
    pub fn live_status(&self, id: &str) -> Option<JobStatus> {
        self.lock_jobs().get(id).map(|h| h.status())
    }

    /// Cancels a job this process runs; false if it runs no such job.
    pub fn cancel(&self, id: &str) -> bool {
        match self.lock_jobs().get(id) {
            Some(h) => {
                h.cancel();
                self.wake();
                true
            }
            None => false,
        }
    }

    /// Shutdown: kills every running job's process group and records it as interrupted
    /// (the saved state still names it; the next start runs it again).
    pub fn interrupt_all(&self, app: &AppState) {
        let jobs: Vec<(String, Box<dyn JobHandle>)> = self.lock_jobs().drain().collect();
        if jobs.is_empty() {
            return;
        }
        for (_, h) in &jobs {
            h.cancel();
        }
        let mut reg = app.config.open_registry(false).ok();
        for (id, h) in jobs {
            let status = h.wait();
            tracing::info!(job = %id, "interrupted by shutdown; it runs again at the next start");
            if let Some(reg) = reg.as_mut() {
                if let Ok(Some(mut rec)) = reg.job(&id) {
                    rec.state = "interrupted".into();
                    rec.status = serde_json::to_value(&status).ok();
                    rec.updated_at = now();
                    let _ = reg.save_job(&rec);
                }
            }
        }
    }

    pub fn fill(&self, model: &str) -> Option<BufferFill> {
        self.fills
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(model)
            .cloned()
    }

    /// Whether a job this process started is still held (running or not yet collected).
    pub fn has_jobs(&self) -> bool {
        !self.lock_jobs().is_empty()
    }

    fn lock_jobs(&self) -> std::sync::MutexGuard<'_, HashMap<String, Box<dyn JobHandle>>> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The scheduler thread: a pass over every model (and the inboxes) every `poll_s`, or
/// sooner when woken; returns when stopped.
pub fn run(app: &AppState) {
    // With a shared registry database, a heartbeat renews this service's claims meanwhile.
    std::thread::scope(|s| {
        let _heartbeat = claim::Heartbeat::start(s, app);
        run_passes(app)
    })
}

fn run_passes(app: &AppState) {
    let poll = Duration::from_secs_f64(app.config.poll_s.max(0.05));
    let mut reg: Option<Registry> = None;
    loop {
        super::inbox::scan(app);
        if reg.is_none() {
            match app.config.open_registry(true) {
                Ok(r) => reg = Some(r),
                Err(e) => tracing::error!("scheduler: opening the registry: {e}"),
            }
        }
        if let Some(r) = reg.as_mut() {
            for m in &app.config.models {
                if let Err(e) = pass(app, r, m) {
                    tracing::warn!(model = %m.name, "scheduler: {e:#}");
                }
            }
        }
        super::maintenance::pass(app);
        if !app.scheduler.wait(poll) {
            return;
        }
    }
}

/// The model's state and its revision (a fresh `collecting` state if none was saved).
pub fn load(reg: &Registry, model: &str) -> anyhow::Result<(SchedulerState, Option<i64>)> {
    match reg.scheduler_state(model)? {
        Some(row) => Ok((
            serde_json::from_value(row.state)
                .with_context(|| format!("the saved scheduler state of {model}"))?,
            Some(row.revision),
        )),
        None => Ok((SchedulerState::new(model), None)),
    }
}

/// Advances one model as far as it can go without waiting.
fn pass(app: &AppState, reg: &mut Registry, m: &ModelConfig) -> anyhow::Result<()> {
    // A registry shared with other services: only the one holding the model's claim moves it.
    if !claim::hold(app, reg, m)? {
        return Ok(());
    }
    // Bounded: a round has at most a handful of transitions that need no waiting.
    for _ in 0..16 {
        let (mut st, rev) = load(reg, &m.name)?;
        let before = st.clone();
        let moved = step(app, reg, m, &mut st)?;
        if st != before {
            let value = claim::stamp(app, serde_json::to_value(&st)?);
            let saved = reg.save_scheduler_state(&m.name, &value, rev)?;
            if saved.is_none() {
                return Err(anyhow!(
                    "another service saved {}'s scheduler state first; this pass did nothing",
                    m.name
                ));
            }
            tracing::info!(model = %m.name, phase = ?st.phase, job = ?st.job, "scheduler");
        }
        if !moved {
            return Ok(());
        }
    }
    Ok(())
}

fn holder(reg: &Registry, m: &ModelConfig) -> anyhow::Result<Option<i64>> {
    match reg.version(&ModelRef {
        name: m.name.clone(),
        selector: Selector::Alias(m.alias.clone()),
    }) {
        Ok(v) => Ok(Some(v.version)),
        Err(
            collab_registry::RegistryError::UnknownAlias { .. }
            | collab_registry::RegistryError::UnknownModel(_),
        ) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// One transition (or none); true when it moved, so the caller tries the next at once.
fn step(
    app: &AppState,
    reg: &mut Registry,
    m: &ModelConfig,
    st: &mut SchedulerState,
) -> anyhow::Result<bool> {
    match st.phase {
        Phase::Collecting => collecting(app, reg, m, st),
        Phase::Training => training(app, reg, m, st),
        Phase::Evaluating => evaluating(app, reg, m, st),
        Phase::Promoted | Phase::Rejected => {
            st.collect()?;
            Ok(true)
        }
    }
}

fn collecting(
    app: &AppState,
    reg: &mut Registry,
    m: &ModelConfig,
    st: &mut SchedulerState,
) -> anyhow::Result<bool> {
    let dataset = match app.fresh_dataset_path(&m.dataset) {
        Ok(p) => p,
        // A remote prefix with no commit yet.
        Err(e) if e.kind() == "not_found" => return Ok(false),
        Err(e) => return Err(e.into()),
    };
    if !dataset.join("meta").join("info.json").exists() {
        return Ok(false); // no first commit yet (a rejected first upload leaves a quarantine)
    }
    let incumbent = holder(reg, m)?;
    // A holder promoted by hand before the scheduler's first round: its training data is
    // not new data when it was this dataset (a holder trained elsewhere has seen none of it).
    if st.since_version.is_none() && st.rounds == 0 {
        if let Some(v) = incumbent {
            let pin = reg.version(&ModelRef::version(&m.name, v))?.dataset;
            st.since_version = pin
                .filter(|p| same_dataset(Path::new(&p.dir), &dataset))
                .and_then(|p| p.version);
        }
    }
    let fill = expert_buffer(&dataset, st.since_version)?;
    app.metrics
        .buffer_expert_frames
        .with_label_values(&[&m.name])
        .set(fill.expert_frames as i64);
    app.scheduler
        .fills
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(m.name.clone(), fill.clone());
    let th = Thresholds {
        expert_frames: m.buffer.expert_frames,
        expert_episodes: m.buffer.expert_episodes,
    };
    let Some(head) = fill.head_version else {
        return Ok(false);
    };
    if !th.full(&fill) {
        return Ok(false);
    }
    st.start_training(head, &format!("{}-r{}-train", m.name, st.rounds + 1))?;
    st.incumbent = incumbent;
    Ok(true)
}

/// Whether a lineage's dataset folder is `dataset`. Both name the live link, whose target
/// moves with every version, so their parents are resolved, not the links themselves.
fn same_dataset(pinned: &Path, dataset: &Path) -> bool {
    let resolve = |p: &Path| -> Option<PathBuf> {
        let parent = p
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        Some(std::fs::canonicalize(parent).ok()?.join(p.file_name()?))
    };
    match (resolve(pinned), resolve(dataset)) {
        (Some(a), Some(b)) => a == b,
        _ => pinned == dataset,
    }
}

fn job_dir(app: &AppState, id: &str) -> PathBuf {
    app.config.jobs_dir().join(id)
}

fn collab_spec(
    app: &AppState,
    id: &str,
    kind: JobKind,
    args: Vec<String>,
    limits: (u64, u32, f64),
) -> JobSpec {
    let (program, lead) = app
        .config
        .collab
        .split_first()
        .expect("Config::load refuses an empty `collab`");
    let (timeout_s, retries, backoff_s) = limits;
    JobSpec {
        id: id.into(),
        kind,
        program: program.into(),
        args: lead.iter().cloned().chain(args).collect(),
        env: vec![("COLLAB_USER".into(), WHO.into())],
        cwd: None,
        timeout: (timeout_s > 0).then(|| Duration::from_secs(timeout_s)),
        retries,
        backoff: Duration::from_secs_f64(backoff_s.max(0.0)),
        log_dir: job_dir(app, id),
    }
}

fn artifact_path(reg: &Registry, model: &str, version: i64) -> anyhow::Result<PathBuf> {
    Ok(reg.resolve(&ModelRef::version(model, version))?.path)
}

fn train_spec(
    app: &AppState,
    reg: &Registry,
    m: &ModelConfig,
    st: &SchedulerState,
    id: &str,
) -> anyhow::Result<JobSpec> {
    let t = &m.train;
    let version = st
        .training_version
        .ok_or_else(|| anyhow!("training without a dataset version"))?;
    let mut args: Vec<String> = vec![
        "train".into(),
        "--dataset".into(),
        format!("{}@{version}", app.dataset_arg(&m.dataset)),
        "--out".into(),
        job_dir(app, id).join("run").display().to_string(),
        "--progress-json".into(),
        "--no-progress".into(),
    ];
    match st.incumbent {
        Some(v) => args.extend([
            "--init".into(),
            artifact_path(reg, &m.name, v)?.display().to_string(),
            "--steps".into(),
            t.finetune_steps.to_string(),
        ]),
        None => {
            args.extend([
                "--model".into(),
                t.policy.clone(),
                "--steps".into(),
                t.steps.to_string(),
            ]);
            args.extend(t.scratch_args.iter().cloned());
        }
    }
    for (flag, items) in [
        ("--select", &t.select),
        ("--actor-weights", &t.actor_weights),
    ] {
        if !items.is_empty() {
            args.push(flag.into());
            args.extend(items.iter().cloned());
        }
    }
    args.extend(t.args.iter().cloned());
    Ok(collab_spec(
        app,
        id,
        JobKind::Train,
        args,
        (t.timeout_s, t.retries, t.backoff_s),
    ))
}

fn eval_spec(
    app: &AppState,
    reg: &Registry,
    m: &ModelConfig,
    version: i64,
    id: &str,
) -> anyhow::Result<JobSpec> {
    let e = &m.evaluate;
    let mut args: Vec<String> = vec![
        "evaluate".into(),
        "--policy".into(),
        format!("ckpt:{}", artifact_path(reg, &m.name, version)?.display()),
        "--suite".into(),
        e.suite.clone(),
        "--seed-set".into(),
        e.seed_set.clone(),
        "--episodes-per-task".into(),
        e.episodes_per_task.to_string(),
        "--mode".into(),
        e.mode.clone(),
        "--workers".into(),
        e.workers.to_string(),
        "--out".into(),
        results_path(app, id).display().to_string(),
        "--no-progress".into(),
    ];
    if !e.tasks.is_empty() {
        args.push("--tasks".into());
        args.extend(e.tasks.iter().cloned());
    }
    args.extend(e.args.iter().cloned());
    Ok(collab_spec(
        app,
        id,
        JobKind::Evaluate,
        args,
        (e.timeout_s, e.retries, e.backoff_s),
    ))
}

fn results_path(app: &AppState, id: &str) -> PathBuf {
    job_dir(app, id).join("results.json")
}

fn now() -> String {
    collab_ingest::writer::now_rfc3339()
}

/// The job's final status, or None while it runs. Starts it when it is neither running
/// here nor finished in the job table (a restart: stopping what a dead service left first).
fn ensure_job(
    app: &AppState,
    reg: &mut Registry,
    model: &str,
    id: &str,
    make: impl FnOnce(&Registry) -> anyhow::Result<JobSpec>,
) -> anyhow::Result<Option<JobStatus>> {
    let live = app.scheduler.live_status(id);
    if let Some(status) = live {
        let mut rec = reg
            .job(id)?
            .ok_or_else(|| anyhow!("job {id} runs but has no record"))?;
        rec.state = serde_name(status.state);
        rec.status = Some(serde_json::to_value(&status)?);
        rec.updated_at = now();
        reg.save_job(&rec)?;
        if !status.state.is_final() {
            return Ok(None);
        }
        app.scheduler.lock_jobs().remove(id);
        let kind = format!("{:?}", status.kind).to_lowercase();
        let outcome = serde_name(status.state);
        app.metrics
            .job_seconds
            .with_label_values(&[&kind, &outcome])
            .observe(status.elapsed_s);
        return Ok(Some(status));
    }
    if let Some(rec) = reg.job(id)? {
        if let Some(s) = rec.status.as_ref() {
            let status: JobStatus = serde_json::from_value(s.clone())?;
            // Finished under a previous service: its outcome stands (a cancel at shutdown
            // is not an outcome: the job runs again).
            if status.state.is_final() && rec.state != "interrupted" {
                return Ok(Some(status));
            }
        }
    }
    let spec = make(reg)?;
    if app.scheduler.runner(&app.config)?.stop_stale(&spec)? {
        tracing::warn!(
            job = id,
            "stopped what a previous service left running of this job"
        );
    }
    let rec = JobRecord {
        id: id.into(),
        model: model.into(),
        kind: format!("{:?}", spec.kind).to_lowercase(),
        state: "running".into(),
        spec: serde_json::to_value(&spec)?,
        status: None,
        created_at: reg.job(id)?.map_or_else(now, |r| r.created_at),
        updated_at: now(),
    };
    reg.save_job(&rec)?;
    let handle = app.scheduler.runner(&app.config)?.start(spec)?;
    app.scheduler.lock_jobs().insert(id.into(), handle);
    Ok(None)
}

/// A unit enum's serde name (`JobState::TimedOut` -> `timed_out`, `Phase::Collecting` ->
/// `collecting`): the names the API and the job table use.
pub fn serde_name(v: impl serde::Serialize) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(String::from))
        .unwrap_or_default()
}

fn training(
    app: &AppState,
    reg: &mut Registry,
    m: &ModelConfig,
    st: &mut SchedulerState,
) -> anyhow::Result<bool> {
    let id = st
        .job
        .clone()
        .ok_or_else(|| anyhow!("training without a job"))?;
    let snapshot = st.clone();
    let Some(status) = ensure_job(app, reg, &m.name, &id, |r| {
        train_spec(app, r, m, &snapshot, &id)
    })?
    else {
        return Ok(false);
    };
    if status.state != JobState::Succeeded {
        tracing::warn!(job = %id, error = ?status.error, "training failed; the round ends rejected");
        st.job_failed()?;
        return Ok(true);
    }
    let ckpt = job_dir(app, &id).join("run").join("checkpoint");
    let candidate = register_once(reg, &m.name, &ckpt)?;
    let first = eval_target(st.incumbent, candidate);
    st.start_evaluating(candidate, &eval_job_id(m, st.rounds + 1, first))?;
    Ok(true)
}

/// The first version to evaluate: the incumbent (if the round has one), then the candidate.
fn eval_target(incumbent: Option<i64>, candidate: i64) -> i64 {
    incumbent.unwrap_or(candidate)
}

fn eval_job_id(m: &ModelConfig, round: u64, version: i64) -> String {
    format!("{}-r{round}-eval-v{version}", m.name)
}

/// Registers the checkpoint unless a version of the model already has its weights (a
/// restart after registering, before the state was saved).
fn register_once(reg: &mut Registry, model: &str, ckpt: &std::path::Path) -> anyhow::Result<i64> {
    let weights = ckpt.join("model.safetensors");
    let (_, sha) = collab_ingest::fsio::file_digest(&weights)
        .with_context(|| format!("{}", weights.display()))?;
    if let Some(v) = reg.version_with_weights(model, &sha)? {
        return Ok(v.version);
    }
    Ok(reg.register(model, ckpt, WHO)?.version)
}

/// `SUITE/SEED_SET/MODE` of the model's plan (as `Evaluation::setting` prints it).
pub fn plan_setting(m: &ModelConfig) -> String {
    let p = &m.evaluate;
    format!("{}/{}/{}", p.suite, p.seed_set, p.mode)
}

/// Whether `ev` is an evaluation on the model's plan (same suite, seeds, mode, tasks and
/// episodes per task): only then may the gate pair it, and only then is it reused.
fn on_plan(m: &ModelConfig, ev: &Evaluation) -> bool {
    let p = &m.evaluate;
    if ev.status != collab_registry::EvalStatus::Complete
        || ev.suite != p.suite
        || ev.seed_set != p.seed_set
        || ev.mode != p.mode
    {
        return false;
    }
    let mut per_task: HashMap<&str, u64> = HashMap::new();
    for e in &ev.episodes {
        *per_task.entry(e.task.as_str()).or_default() += 1;
    }
    let tasks_ok = p.tasks.is_empty()
        || (per_task.len() == p.tasks.len()
            && p.tasks.iter().all(|t| per_task.contains_key(t.as_str())));
    tasks_ok && !per_task.is_empty() && per_task.values().all(|n| *n == p.episodes_per_task)
}

fn evaluated(reg: &Registry, m: &ModelConfig, version: i64) -> anyhow::Result<bool> {
    let evs = reg.evaluations(&ModelRef::version(&m.name, version))?;
    Ok(evs.iter().any(|e| on_plan(m, e)))
}

fn evaluating(
    app: &AppState,
    reg: &mut Registry,
    m: &ModelConfig,
    st: &mut SchedulerState,
) -> anyhow::Result<bool> {
    let candidate = st
        .candidate
        .ok_or_else(|| anyhow!("evaluating without a candidate"))?;
    let now_holder = holder(reg, m)?;
    if now_holder == Some(candidate) {
        // Promoted before a crash, the state not yet saved: the decision is in the log.
        let d = reg
            .decisions(&m.name)?
            .into_iter()
            .rev()
            .find(|d| d.candidate == candidate && d.alias == m.alias)
            .map(|d| d.id);
        st.decided(true, d)?;
        return Ok(true);
    }
    // The gate compares with whoever holds the alias now (someone may have moved it).
    for v in now_holder.into_iter().chain([candidate]) {
        if evaluated(reg, m, v)? {
            continue;
        }
        let id = eval_job_id(m, st.rounds + 1, v);
        if st.job.as_deref() != Some(id.as_str()) {
            st.wait_for(&id)?;
            return Ok(true); // saved before the job starts
        }
        let Some(status) = ensure_job(app, reg, &m.name, &id, |r| eval_spec(app, r, m, v, &id))?
        else {
            return Ok(false);
        };
        if status.state != JobState::Succeeded {
            tracing::warn!(job = %id, error = ?status.error, "evaluation failed; the round ends rejected");
            st.job_failed()?;
            return Ok(true);
        }
        let path = results_path(app, &id);
        let text = std::fs::read_to_string(&path).with_context(|| format!("{}", path.display()))?;
        let ev = parse_evaluation(&text, &path.display().to_string(), WHO)?;
        reg.add_evaluation(&ModelRef::version(&m.name, v), &ev)?;
        if !evaluated(reg, m, v)? {
            return Err(anyhow!(
                "{}: the evaluation of {}@{v} is not on the configured plan (suite, seed set, mode, tasks, episodes per task)",
                path.display(),
                m.name
            ));
        }
        return Ok(true);
    }
    let rules = match &m.rules {
        Some(p) => Rules::load(&app.config.resolve(p))?,
        None => reg.default_rules()?,
    };
    let p = reg.promote(
        &ModelRef::version(&m.name, candidate),
        &m.alias,
        &rules,
        WHO,
    )?;
    tracing::info!(model = %m.name, candidate, outcome = ?p.decision.outcome, moved = p.event.is_some(), "gate");
    st.decided(p.event.is_some(), Some(p.decision.id))?;
    Ok(true)
}

/// A job as the API shows it: its record, with the live status when this process runs it.
pub fn job_json(app: &AppState, rec: &JobRecord) -> Value {
    let status = app
        .scheduler
        .live_status(&rec.id)
        .and_then(|s| serde_json::to_value(s).ok())
        .or_else(|| rec.status.clone());
    let state = status
        .as_ref()
        .and_then(|s| s["state"].as_str().map(String::from))
        .unwrap_or_else(|| rec.state.clone());
    json!({
        "id": rec.id,
        "model": rec.model,
        "kind": rec.kind,
        "state": state,
        "created_at": rec.created_at,
        "updated_at": rec.updated_at,
        "status": status,
        "args": rec.spec["args"],
    })
}

#[cfg(test)]
mod tests {
    use super::same_dataset;

    #[test]
    fn a_pin_names_this_dataset_through_any_spelling_of_its_folder_only() {
        let tmp = tempfile::tempdir().unwrap();
        let datasets = tmp.path().join("datasets");
        std::fs::create_dir_all(datasets.join("_trees/1")).unwrap();
        std::os::unix::fs::symlink(datasets.join("_trees/1"), datasets.join("mt10")).unwrap();
        let here = datasets.join("mt10");
        assert!(same_dataset(&datasets.join("../datasets/mt10"), &here));
        assert!(same_dataset(&here, &here));
        // The live link's target moves with each version; the pin still names the link.
        std::fs::create_dir_all(datasets.join("_trees/2")).unwrap();
        std::fs::remove_file(&here).unwrap();
        std::os::unix::fs::symlink(datasets.join("_trees/2"), &here).unwrap();
        assert!(same_dataset(&datasets.join("./mt10"), &here));
        // Another dataset, or the folder a holder was trained on elsewhere, is not this one.
        assert!(!same_dataset(&datasets.join("other"), &here));
        assert!(!same_dataset(&tmp.path().join("elsewhere/mt10"), &here));
    }
}
