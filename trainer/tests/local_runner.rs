//! `LocalRunner` with real processes: progress parsed from JSON lines, logs kept per
//! attempt, failures, timeouts and cancels that kill the whole process group, retries.

use collab_trainer::local::spec;
use collab_trainer::{JobKind, JobRunner, JobState, LocalRunner, TrainerError};
use std::time::{Duration, Instant};

fn sh(id: &str, script: &str, logs: &std::path::Path) -> collab_trainer::JobSpec {
    spec(id, JobKind::Other, "sh", &["-c", script], logs)
}

#[test]
fn progress_lines_become_status_and_the_log_keeps_everything() {
    let tmp = tempfile::tempdir().unwrap();
    let s = sh(
        "ok",
        r#"echo '{"event":"start","step":0,"steps":10}'; echo not json; echo '{"event":"progress","step":5,"steps":10,"loss":0.25}'; echo oops >&2; echo '{"event":"done","checkpoint":"c"}'"#,
        tmp.path(),
    );
    let st = LocalRunner.start(s).unwrap().wait();
    assert_eq!(st.state, JobState::Succeeded, "{:?}", st.error);
    assert_eq!(st.exit_code, Some(0));
    assert_eq!(st.fraction, Some(0.5));
    assert_eq!(st.progress.as_ref().unwrap()["loss"], 0.25);
    assert_eq!(st.last_event.as_ref().unwrap()["event"], "done");
    let out = std::fs::read_to_string(&st.stdout_log).unwrap();
    assert_eq!(out.lines().count(), 4);
    assert!(out.contains("not json"));
    assert_eq!(std::fs::read_to_string(&st.stderr_log).unwrap(), "oops\n");
    assert!(st.stdout_log.ends_with("ok.attempt-1.stdout.log"));
}

#[test]
fn a_failing_job_says_how_it_ended() {
    let tmp = tempfile::tempdir().unwrap();
    let st = LocalRunner
        .start(sh("fail", "exit 3", tmp.path()))
        .unwrap()
        .wait();
    assert_eq!((st.state, st.exit_code), (JobState::Failed, Some(3)));
    assert_eq!(st.error.as_deref(), Some("exited with status 3"));
}

#[test]
fn a_timeout_kills_the_process_group() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = sh(
        "slow",
        "sleep 60 & echo $! > child.pid; sleep 60",
        tmp.path(),
    );
    s.cwd = Some(tmp.path().to_path_buf());
    s.timeout = Some(Duration::from_millis(500));
    let t0 = Instant::now();
    let st = LocalRunner.start(s).unwrap().wait();
    assert_eq!(st.state, JobState::TimedOut);
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "killed, not waited out"
    );
    // The background grandchild is gone too.
    let pid: i32 = std::fs::read_to_string(tmp.path().join("child.pid"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    // Dead: gone, or a zombie waiting for a parent (here init) to reap it. The kill was
    // sent before `wait` returned; the kernel may still be tearing the process down, so
    // watch its state (bounded) rather than read it once.
    let dead = |stat: &str| {
        let state = stat
            .rsplit(')')
            .next()
            .and_then(|s| s.split_whitespace().next());
        matches!(state, None | Some("Z") | Some("X"))
    };
    let t = Instant::now();
    let mut stat = String::new();
    while t.elapsed() < Duration::from_secs(10) {
        stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        if dead(&stat) {
            return;
        }
        std::thread::yield_now();
    }
    panic!("grandchild {pid} survived the timeout: {stat}");
}

#[test]
fn cancel_stops_a_running_job_and_no_retry_follows() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = sh(
        "cancel-me",
        "echo '{\"event\":\"start\"}'; sleep 60",
        tmp.path(),
    );
    s.retries = 3;
    let h = LocalRunner.start(s).unwrap();
    assert_eq!(h.status().state, JobState::Running);
    h.cancel();
    let st = h.wait();
    assert_eq!((st.state, st.attempt), (JobState::Cancelled, 1));
}

#[test]
fn a_failed_attempt_is_retried_after_the_backoff() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = sh(
        "flaky",
        "if [ -f marker ]; then echo second; exit 0; else touch marker; echo first; exit 1; fi",
        tmp.path(),
    );
    s.cwd = Some(tmp.path().to_path_buf());
    s.retries = 2;
    s.backoff = Duration::from_millis(20);
    let st = LocalRunner.start(s).unwrap().wait();
    assert_eq!((st.state, st.attempt), (JobState::Succeeded, 2));
    let first = tmp.path().join("flaky.attempt-1.stdout.log");
    assert_eq!(std::fs::read_to_string(first).unwrap(), "first\n");
    assert_eq!(std::fs::read_to_string(&st.stdout_log).unwrap(), "second\n");

    let mut s = sh("always", "exit 1", tmp.path());
    s.retries = 2;
    s.backoff = Duration::from_millis(1);
    let st = LocalRunner.start(s).unwrap().wait();
    assert_eq!((st.state, st.attempt), (JobState::Failed, 3));
}

#[test]
fn bad_specs_are_refused_before_anything_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let e = LocalRunner
        .start(spec(
            "x",
            JobKind::Train,
            "/nonexistent/collab",
            &[],
            tmp.path(),
        ))
        .err()
        .unwrap();
    assert!(matches!(e, TrainerError::Spawn { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/collab"), "{e}");
    let e = LocalRunner
        .start(spec("../x", JobKind::Train, "sh", &[], tmp.path()))
        .err()
        .unwrap();
    assert!(matches!(e, TrainerError::BadSpec { .. }), "{e}");
}

#[test]
fn a_dead_services_job_is_stopped_and_run_again_with_its_logs_kept() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = sh(
        "stale",
        "echo started; sleep 60 & echo $! > child.pid; sleep 60",
        tmp.path(),
    );
    s.cwd = Some(tmp.path().to_path_buf());
    // The "old service": its job runs; then a new service finds it through the pid file.
    let old = LocalRunner.start(s.clone()).unwrap();
    let pid_file = tmp.path().join("stale.pgid");
    let t0 = Instant::now();
    while !(pid_file.exists() && tmp.path().join("child.pid").exists()) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the job never started"
        );
        std::thread::yield_now();
    }
    let child: i32 = std::fs::read_to_string(tmp.path().join("child.pid"))
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(
        LocalRunner.stop_stale(&s).unwrap(),
        "a live group was found"
    );
    let st = old.wait();
    assert_eq!(st.state, JobState::Failed);
    assert_eq!(st.error.as_deref(), Some("killed by signal 9"));
    // The whole group went, the background child too (a zombie at most, until reaped; the
    // signal reaches it asynchronously, so allow it a moment).
    let gone = || {
        std::fs::read_to_string(format!("/proc/{child}/stat"))
            .map(|t| t.rsplit(") ").next().is_some_and(|r| r.starts_with('Z')))
            .unwrap_or(true)
    };
    let t0 = Instant::now();
    while !gone() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the group's other process was killed"
        );
        std::thread::yield_now();
    }
    assert!(!LocalRunner.stop_stale(&s).unwrap(), "nothing left to stop");

    s.args = vec!["-c".into(), "echo again".into()];
    let st = LocalRunner.start(s).unwrap().wait();
    assert_eq!((st.state, st.attempt), (JobState::Succeeded, 2));
    assert!(st.stdout_log.ends_with("stale.attempt-2.stdout.log"));
    let first = std::fs::read_to_string(tmp.path().join("stale.attempt-1.stdout.log")).unwrap();
    assert_eq!(first, "started\n", "the first run's log is kept");
}

#[test]
fn a_pid_file_of_a_reused_pid_is_not_killed() {
    let tmp = tempfile::tempdir().unwrap();
    // Our own pid with a start time that is not ours: a pid reused since the file was written.
    std::fs::write(
        tmp.path().join("reused.pgid"),
        format!("{} 1\n", std::process::id()),
    )
    .unwrap();
    let s = sh("reused", "true", tmp.path());
    assert!(!LocalRunner.stop_stale(&s).unwrap());
    assert!(!tmp.path().join("reused.pgid").exists());
}
