//! `RayRunner` on a real one-node Ray cluster (loopback, 2 CPUs, private temp dir): the job
//! runs as a Ray task through the `collab.ray.job` driver, its progress lines reach the
//! status, its exit status is the job's, a cancel kills what the task started. Skipped (with
//! the reason) where the Python environment has no `ray`.
//!
//! The interpreter: `$COLLAB_PYTHON`, else the workspace's `.venv/bin/python`.

use collab_trainer::local::spec;
use collab_trainer::{JobKind, JobRunner, JobSpec, JobState, RayRunner};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn python() -> PathBuf {
    std::env::var_os("COLLAB_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"))
}

/// Why Ray tests cannot run here, if they cannot.
fn no_ray() -> Option<String> {
    let py = python();
    match Command::new(&py)
        .args(["-c", "import ray, collab.ray.job"])
        .output()
    {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "{} cannot import ray / collab.ray: {}",
            py.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("no Python at {}: {e}", py.display())),
    }
}

/// A one-node cluster, stopped (only it) when dropped: the helper stops it when its stdin
/// closes, also if this test process dies.
struct Cluster {
    child: Child,
    address: String,
}

impl Cluster {
    fn start() -> Cluster {
        let code = "import sys\n\
                    from collab.ray.cluster import LocalCluster\n\
                    c = LocalCluster(num_cpus=2).start()\n\
                    print(c.address, flush=True)\n\
                    try:\n    sys.stdin.read()\nfinally:\n    c.stop()\n";
        let mut child = Command::new(python())
            .args(["-c", code])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the cluster helper");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let address = line.trim().to_string();
        assert!(
            address.starts_with("127.0.0.1:"),
            "the cluster did not start: {line:?}"
        );
        Cluster { child, address }
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        drop(self.child.stdin.take());
        let _ = self.child.wait();
    }
}

fn runner(address: &str) -> RayRunner {
    RayRunner::new(address, vec![python().display().to_string()])
}

fn sh(id: &str, script: &str, logs: &Path) -> JobSpec {
    let mut s = spec(id, JobKind::Other, "sh", &["-c", script], logs);
    s.cwd = Some(logs.to_path_buf());
    s
}

fn dead(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|t| {
            let st = t.rsplit(") ").next().unwrap_or("");
            st.starts_with('Z') || st.starts_with('X')
        })
        .unwrap_or(true)
}

#[test]
fn a_driver_without_a_cluster_fails_the_job_with_the_reason() {
    if let Some(why) = no_ray() {
        eprintln!("skipped: {why}");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    // Port 1 on loopback: nobody listens there.
    let st = runner("127.0.0.1:1")
        .start(sh("nowhere", "true", tmp.path()))
        .unwrap()
        .wait();
    assert_eq!((st.state, st.exit_code), (JobState::Failed, Some(3)));
    let err = std::fs::read_to_string(&st.stderr_log).unwrap();
    assert!(
        err.contains("no Ray cluster answers at 127.0.0.1:1"),
        "{err}"
    );
}

#[test]
fn jobs_run_as_ray_tasks_with_progress_status_and_cancel() {
    if let Some(why) = no_ray() {
        eprintln!("skipped: {why}");
        return;
    }
    let cluster = Cluster::start();
    let r = runner(&cluster.address);
    let tmp = tempfile::tempdir().unwrap();

    // Progress lines, the exit status, and the task's environment.
    let mut s = sh(
        "progress",
        r#"echo '{"event":"progress","step":1,"steps":4}'; echo "user=$COLLAB_USER"; echo oops >&2; exit 3"#,
        tmp.path(),
    );
    s.env = vec![("COLLAB_USER".into(), "tester".into())];
    let st = r.start(s).unwrap().wait();
    assert_eq!(
        (st.state, st.exit_code),
        (JobState::Failed, Some(3)),
        "{:?}",
        st.error
    );
    assert_eq!(st.fraction, Some(0.25));
    let out = std::fs::read_to_string(&st.stdout_log).unwrap();
    assert!(out.contains("user=tester"), "{out}");
    let err = std::fs::read_to_string(&st.stderr_log).unwrap();
    assert!(
        err.contains("collab.ray.job: running on Ray node ") && err.contains("oops"),
        "{err}"
    );

    let st = r.start(sh("ok", "true", tmp.path())).unwrap().wait();
    assert_eq!((st.state, st.exit_code), (JobState::Succeeded, Some(0)));

    // A cancel kills the driver's group; Ray ends its task and the guard the command's group
    // on the node (the background grandchild too).
    let h = r
        .start(sh(
            "cancel-me",
            "sleep 120 & echo $! > child.pid; echo '{\"event\":\"start\"}'; sleep 120",
            tmp.path(),
        ))
        .unwrap();
    let pid_file = tmp.path().join("child.pid");
    let t0 = Instant::now();
    while h.status().last_event.is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the task never started: {:?}",
            h.status()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let child: i32 = std::fs::read_to_string(&pid_file)
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert!(!dead(child));
    h.cancel();
    let st = h.wait();
    assert_eq!(st.state, JobState::Cancelled);
    let t0 = Instant::now();
    while !dead(child) {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the task's grandchild {child} outlived the cancel"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
