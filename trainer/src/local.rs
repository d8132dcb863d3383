//! `LocalRunner`: jobs as local processes, each in its own process group so a timeout or a
//! cancel kills the job and every process it started (`collab evaluate`'s workers too).
//!
//! One supervisor thread per job runs the attempts; per attempt, a waiter thread blocks in
//! `wait()` and a reader thread copies stdout to the log, parsing `--progress-json` lines
//! into the status. The supervisor waits on a condition variable (woken by the exit, a
//! cancel, or the timeout), never by polling.

use crate::error::{io_at, Result, TrainerError};
use crate::job::{JobKind, JobSpec, JobState, JobStatus};
use crate::runner::{JobHandle, JobRunner};
use serde_json::Value;
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// Runs jobs as local child processes.
#[derive(Debug, Default, Clone)]
pub struct LocalRunner;

struct Inner {
    status: JobStatus,
    cancel: bool,
    /// Set by the waiter thread when the attempt's process exits.
    exited: Option<std::process::ExitStatus>,
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
}

struct LocalHandle {
    shared: Arc<Shared>,
}

impl JobHandle for LocalHandle {
    fn status(&self) -> JobStatus {
        self.shared.lock().status.clone()
    }

    fn cancel(&self) {
        let mut g = self.shared.lock();
        g.cancel = true;
        self.shared.changed.notify_all();
    }

    fn wait(&self) -> JobStatus {
        let mut g = self.shared.lock();
        while !g.status.state.is_final() {
            g = self
                .shared
                .changed
                .wait(g)
                .unwrap_or_else(|p| p.into_inner());
        }
        g.status.clone()
    }
}

fn check_spec(spec: &JobSpec) -> Result<()> {
    let ok = !spec.id.is_empty()
        && spec
            .id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
        && !spec.id.starts_with('.');
    if !ok {
        return Err(TrainerError::BadSpec {
            job: spec.id.clone(),
            reason: "the id must be A-Z a-z 0-9 - _ . (it names the log files)".into(),
        });
    }
    Ok(())
}

fn log_paths(spec: &JobSpec, attempt: u32) -> (std::path::PathBuf, std::path::PathBuf) {
    let base = format!("{}.attempt-{attempt}", spec.id);
    (
        spec.log_dir.join(format!("{base}.stdout.log")),
        spec.log_dir.join(format!("{base}.stderr.log")),
    )
}

impl JobRunner for LocalRunner {
    fn start(&self, spec: JobSpec) -> Result<Box<dyn JobHandle>> {
        check_spec(&spec)?;
        std::fs::create_dir_all(&spec.log_dir).map_err(io_at(&spec.log_dir))?;
        // A job run again (by a restarted service) numbers its attempts on from the last
        // one's, so every attempt's logs are kept.
        let first = (1..)
            .find(|k| !log_paths(&spec, *k).0.exists())
            .expect("a free attempt number");
        let (stdout_log, stderr_log) = log_paths(&spec, first);
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                status: JobStatus {
                    id: spec.id.clone(),
                    kind: spec.kind,
                    state: JobState::Running,
                    attempt: first,
                    progress: None,
                    last_event: None,
                    fraction: None,
                    exit_code: None,
                    error: None,
                    stdout_log,
                    stderr_log,
                    elapsed_s: 0.0,
                },
                cancel: false,
                exited: None,
            }),
            changed: Condvar::new(),
        });
        // Spawn the first attempt here so a program that cannot start is an error now.
        let running = spawn_attempt(&spec, first, &shared)?;
        let s = shared.clone();
        std::thread::Builder::new()
            .name(format!("job-{}", spec.id))
            .spawn(move || supervise(spec, s, running, first))
            .map_err(|e| TrainerError::Spawn {
                job: "supervisor".into(),
                program: "thread".into(),
                source: e,
            })?;
        Ok(Box::new(LocalHandle { shared }))
    }

    fn stop_stale(&self, spec: &JobSpec) -> Result<bool> {
        kill_stale(&spec.log_dir, &spec.id)
    }
}

/// A running attempt: its process group and the reader thread.
struct Attempt {
    pgid: i32,
    reader: std::thread::JoinHandle<()>,
}

enum End {
    Exited(std::process::ExitStatus),
    TimedOut,
    Cancelled,
}

fn spawn_attempt(spec: &JobSpec, attempt: u32, shared: &Arc<Shared>) -> Result<Attempt> {
    let (out_path, err_path) = log_paths(spec, attempt);
    let err_file = File::create(&err_path).map_err(io_at(&err_path))?;
    let mut out_file = File::create(&out_path).map_err(io_at(&out_path))?;
    let mut cmd = Command::new(&spec.program);
    cmd.args(&spec.args)
        .envs(spec.env.iter().map(|(k, v)| (k, v)))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::from(err_file))
        .process_group(0);
    if let Some(cwd) = &spec.cwd {
        cmd.current_dir(cwd);
    }
    let mut child = cmd.spawn().map_err(|source| TrainerError::Spawn {
        job: spec.id.clone(),
        program: spec.program.display().to_string(),
        source,
    })?;
    let pgid = child.id() as i32;
    // Written so a restarted service can stop this group if the service died under it
    // (`kill_stale`); a pid file that fails to write only loses that clean-up.
    let _ = std::fs::write(
        pid_file(&spec.log_dir, &spec.id),
        format!("{pgid} {}\n", start_time(pgid).unwrap_or(0)),
    );
    let stdout = child.stdout.take().expect("piped");
    {
        let mut g = shared.lock();
        g.exited = None;
        g.status.attempt = attempt;
        g.status.state = JobState::Running;
        g.status.stdout_log = out_path;
        g.status.stderr_log = err_path;
    }
    let s = shared.clone();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            let _ = writeln!(out_file, "{line}");
            let Ok(v) = serde_json::from_str::<Value>(&line) else {
                continue;
            };
            if v.get("event").is_none() {
                continue;
            }
            let mut g = s.lock();
            if v["event"] == "progress" {
                let step = v.get("step").and_then(Value::as_f64);
                let steps = v.get("steps").and_then(Value::as_f64);
                if let (Some(a), Some(b)) = (step, steps) {
                    if b > 0.0 {
                        g.status.fraction = Some((a / b).clamp(0.0, 1.0));
                    }
                }
                g.status.progress = Some(v.clone());
            }
            g.status.last_event = Some(v);
            s.changed.notify_all();
        }
        let _ = out_file.flush();
    });
    let s = shared.clone();
    std::thread::spawn(move || {
        let st = child.wait();
        let mut g = s.lock();
        g.exited = Some(st.unwrap_or_else(|_| std::process::ExitStatus::from_raw(255 << 8)));
        s.changed.notify_all();
    });
    Ok(Attempt { pgid, reader })
}

fn pid_file(log_dir: &Path, id: &str) -> PathBuf {
    log_dir.join(format!("{id}.pgid"))
}

/// A process's start time (clock ticks since boot, `/proc/PID/stat` field 22): with the pid,
/// it names one process even after the pid is reused.
fn start_time(pid: i32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// Stops what is left of job `id`'s last attempt if a previous service started it and died
/// (its process group outlives the service: each job runs in its own group). Returns
/// whether a live group was found and killed; waits until its leader has exited.
pub fn kill_stale(log_dir: &Path, id: &str) -> Result<bool> {
    let path = pid_file(log_dir, id);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(io_at(&path)(e)),
    };
    let mut it = text.split_whitespace().map(str::parse::<u64>);
    let (Some(Ok(pgid)), Some(Ok(started))) = (it.next(), it.next()) else {
        let _ = std::fs::remove_file(&path);
        return Ok(false);
    };
    let pgid = pgid as i32;
    let alive = pgid > 1 && start_time(pgid) == Some(started) && !is_zombie(pgid);
    if alive {
        // Open a pidfd first so the wait below is for this very process.
        // SAFETY: plain syscalls on a pid; failures are checked.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pgid, 0) } as i32;
        kill_group(pgid);
        if fd >= 0 {
            let mut pfd = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd; readable when the process has exited.
            unsafe {
                libc::poll(&mut pfd, 1, 10_000);
                libc::close(fd);
            }
        }
    }
    let _ = std::fs::remove_file(&path);
    Ok(alive)
}

fn is_zombie(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| {
            let rest = s[s.rfind(')')? + 1..].to_string();
            rest.split_whitespace().next().map(|st| st == "Z")
        })
        .unwrap_or(false)
}

fn kill_group(pgid: i32) {
    // SAFETY: killpg only sends a signal; ESRCH (already gone) is fine.
    unsafe {
        libc::killpg(pgid, libc::SIGKILL);
    }
}

/// Waits for the attempt's exit, a cancel, or the timeout.
fn wait_attempt(spec: &JobSpec, shared: &Shared, started: Instant) -> End {
    let mut g = shared.lock();
    loop {
        if let Some(st) = g.exited {
            return End::Exited(st);
        }
        if g.cancel {
            return End::Cancelled;
        }
        match spec.timeout {
            Some(limit) => {
                let elapsed = started.elapsed();
                if elapsed >= limit {
                    return End::TimedOut;
                }
                g = shared
                    .changed
                    .wait_timeout(g, limit - elapsed)
                    .unwrap_or_else(|p| p.into_inner())
                    .0;
            }
            None => g = shared.changed.wait(g).unwrap_or_else(|p| p.into_inner()),
        }
    }
}

/// Ends an attempt: kills what is left of its process group and waits for its exit and
/// the last of its output.
fn reap(spec: &JobSpec, shared: &Shared, attempt: Attempt) -> Option<std::process::ExitStatus> {
    kill_group(attempt.pgid);
    let mut g = shared.lock();
    while g.exited.is_none() {
        g = shared.changed.wait(g).unwrap_or_else(|p| p.into_inner());
    }
    let st = g.exited;
    drop(g);
    let _ = attempt.reader.join();
    let _ = std::fs::remove_file(pid_file(&spec.log_dir, &spec.id));
    st
}

fn describe(st: &std::process::ExitStatus) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "ended".into(),
    }
}

fn supervise(spec: JobSpec, shared: Arc<Shared>, running: Attempt, first: u32) {
    let t0 = Instant::now();
    let mut backoff = spec.backoff;
    let mut current = Some(running);
    let mut attempt = first;
    loop {
        let running = match current.take() {
            Some(a) => a,
            None => match spawn_attempt(&spec, attempt, &shared) {
                Ok(a) => a,
                Err(e) => {
                    finish(&shared, t0, JobState::Failed, None, Some(e.to_string()));
                    return;
                }
            },
        };
        let started = Instant::now();
        let end = wait_attempt(&spec, &shared, started);
        let status = reap(&spec, &shared, running);
        let (state, code, error) = match end {
            End::Exited(st) if st.success() => (JobState::Succeeded, Some(0), None),
            End::Exited(st) => (JobState::Failed, st.code(), Some(describe(&st))),
            End::TimedOut => (
                JobState::TimedOut,
                status.and_then(|s| s.code()),
                Some(format!(
                    "timed out after {:.1} s",
                    started.elapsed().as_secs_f64()
                )),
            ),
            End::Cancelled => (JobState::Cancelled, None, Some("cancelled".into())),
        };
        let retry = matches!(state, JobState::Failed | JobState::TimedOut)
            && attempt - first < spec.retries;
        if !retry {
            finish(&shared, t0, state, code, error);
            return;
        }
        // Wait out the backoff; a cancel ends the job at once.
        let mut g = shared.lock();
        g.status.state = JobState::Retrying;
        g.status.exit_code = code;
        g.status.error = error;
        shared.changed.notify_all();
        let until = Instant::now() + backoff;
        while !g.cancel {
            let now = Instant::now();
            if now >= until {
                break;
            }
            g = shared
                .changed
                .wait_timeout(g, until - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        if g.cancel {
            drop(g);
            finish(
                &shared,
                t0,
                JobState::Cancelled,
                None,
                Some("cancelled".into()),
            );
            return;
        }
        drop(g);
        backoff = backoff.saturating_mul(2);
        attempt += 1;
    }
}

fn finish(shared: &Shared, t0: Instant, state: JobState, code: Option<i32>, error: Option<String>) {
    let mut g = shared.lock();
    g.status.state = state;
    g.status.exit_code = code;
    g.status.error = error;
    g.status.elapsed_s = t0.elapsed().as_secs_f64();
    shared.changed.notify_all();
}

impl LocalRunner {
    pub fn new() -> Self {
        LocalRunner
    }
}

/// A `JobSpec` with the usual defaults (no timeout, no retry, 1 s backoff).
pub fn spec(
    id: &str,
    kind: JobKind,
    program: &str,
    args: &[&str],
    log_dir: &std::path::Path,
) -> JobSpec {
    JobSpec {
        id: id.into(),
        kind,
        program: program.into(),
        args: args.iter().map(|s| s.to_string()).collect(),
        env: Vec::new(),
        cwd: None,
        timeout: None,
        retries: 0,
        backoff: Duration::from_secs(1),
        log_dir: log_dir.to_path_buf(),
    }
}
