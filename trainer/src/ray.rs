//! `RayRunner`: each job a Ray task on a cluster, under `LocalRunner`'s supervision.
//!
//! A job's command line is not started here but handed to a small Python driver,
//! `python -m collab.ray.job --address ADDR --num-cpus K [--env KEY=VALUE ...] -- COMMAND...`
//! (`python/collab/ray/job.py`), which `LocalRunner` runs as it runs any job: in its own
//! process group, with the spec's timeout, retries with backoff, per-attempt logs and
//! `--progress-json` parsing. The driver joins the cluster, runs COMMAND as one Ray task on the
//! node Ray picks, writes the task's stdout and stderr lines to its own (so progress reaches
//! the status as from a local job), names the node on its stderr (`collab.ray.job: running on
//! Ray node ...`) and exits with COMMAND's status. A cancel or a timeout kills the driver's
//! group; Ray then ends the dead driver's task, whose guard kills COMMAND's process group on
//! the node. `stop_stale` stops what a dead service left of the driver the same way.
//!
//! Ray's Job Submission API was not used: it needs the dashboard's job server (`ray[default]`,
//! and a head started with it), and would duplicate the supervision `LocalRunner` already
//! has (timeouts, retries, logs, restarts after a service crash).

use crate::error::Result;
use crate::job::JobSpec;
use crate::local::LocalRunner;
use crate::runner::{JobHandle, JobRunner};
use std::path::Path;

/// Runs jobs as Ray tasks through the `collab.ray.job` driver.
#[derive(Debug, Clone)]
pub struct RayRunner {
    address: String,
    python: Vec<String>,
    local: LocalRunner,
}

impl RayRunner {
    /// `address`: the cluster's GCS `HOST:PORT`; `python`: how to start the interpreter the
    /// driver runs in (program and leading arguments, e.g. `[".venv/bin/python"]`; see
    /// [`RayRunner::python_for`]).
    pub fn new(address: impl Into<String>, python: Vec<String>) -> Self {
        let python = if python.is_empty() {
            vec!["python3".into()]
        } else {
            python
        };
        RayRunner {
            address: address.into(),
            python,
            local: LocalRunner::new(),
        }
    }

    pub fn address(&self) -> &str {
        &self.address
    }

    pub fn python(&self) -> &[String] {
        &self.python
    }

    /// The interpreter invocation for the driver, from the command line that runs `collab`
    /// (collabd's `collab` setting):
    /// - it starts with a Python interpreter (`[".venv/bin/python", "-m", "collab"]`, or
    ///   `["uv", "run", "python", "-m", "collab"]`): everything up to the interpreter;
    /// - it is a script whose `#!` line names a Python interpreter (`["collab"]`, the console
    ///   script of an environment, found on `PATH`): that line's interpreter;
    /// - otherwise `python3` (which must import `collab` and `ray`).
    pub fn python_for(collab: &[String]) -> Vec<String> {
        if let Some(i) = collab.iter().position(|a| is_python(a)) {
            return collab[..=i].to_vec();
        }
        if let Some(first) = collab.first() {
            if let Some(interp) = find_program(first).and_then(|p| shebang_python(&p)) {
                return interp;
            }
        }
        vec!["python3".into()]
    }

    /// CPUs the job's task holds: an evaluation's `--workers N`, else 1.
    pub fn cpus_for(spec: &JobSpec) -> u32 {
        spec.args
            .windows(2)
            .rev()
            .find(|w| w[0] == "--workers")
            .and_then(|w| w[1].parse::<u32>().ok())
            .filter(|n| *n >= 1)
            .unwrap_or(1)
    }

    /// The spec `LocalRunner` runs: the driver, with the job's command line after `--`.
    /// Same id, kind, log folder, limits, environment (also handed to the task with
    /// `--env`: the node's environment is otherwise the one its `ray start` had) and working
    /// directory (the task runs there when the node has it).
    pub fn driver_spec(&self, spec: &JobSpec) -> JobSpec {
        let mut args: Vec<String> = self.python[1..].to_vec();
        args.extend([
            "-m".into(),
            "collab.ray.job".into(),
            "--address".into(),
            self.address.clone(),
            "--num-cpus".into(),
            Self::cpus_for(spec).to_string(),
        ]);
        for (k, v) in &spec.env {
            args.push("--env".into());
            args.push(format!("{k}={v}"));
        }
        args.push("--".into());
        args.push(spec.program.to_string_lossy().into_owned());
        args.extend(spec.args.iter().cloned());
        JobSpec {
            program: self.python[0].clone().into(),
            args,
            ..spec.clone()
        }
    }
}

impl JobRunner for RayRunner {
    fn start(&self, spec: JobSpec) -> Result<Box<dyn JobHandle>> {
        self.local.start(self.driver_spec(&spec))
    }

    fn stop_stale(&self, spec: &JobSpec) -> Result<bool> {
        // The driver's group (found by its pid file, as for a local job); Ray ends its task.
        self.local.stop_stale(&self.driver_spec(spec))
    }
}

/// `python`, `python3`, `python3.12` (a path to one too).
fn is_python(arg: &str) -> bool {
    let name = Path::new(arg)
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    name.strip_prefix("python")
        .is_some_and(|v| v.chars().all(|c| c.is_ascii_digit() || c == '.'))
}

/// `program` as `Command` would find it: a path as given, else the first match on `PATH`.
fn find_program(program: &str) -> Option<std::path::PathBuf> {
    if program.contains('/') {
        let p = Path::new(program);
        return p.is_file().then(|| p.to_path_buf());
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|d| d.join(program))
        .find(|p| p.is_file())
}

/// The interpreter a script's `#!` line names, when it is Python (`#!/venv/bin/python`,
/// `#!/usr/bin/env python3`).
fn shebang_python(script: &Path) -> Option<Vec<String>> {
    use std::io::Read;
    let mut head = [0u8; 512];
    let n = std::fs::File::open(script).ok()?.read(&mut head).ok()?;
    let text = std::str::from_utf8(&head[..n]).ok()?;
    let line = text.strip_prefix("#!")?.lines().next()?;
    let words: Vec<String> = line.split_whitespace().map(String::from).collect();
    let i = words.iter().position(|w| is_python(w))?;
    Some(words[..=i].to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::job::JobKind;
    use crate::local::spec;

    fn s(items: &[&str]) -> Vec<String> {
        items.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn the_driver_is_the_interpreter_of_the_collab_command() {
        assert_eq!(
            RayRunner::python_for(&s(&[".venv/bin/python", "-m", "collab"])),
            s(&[".venv/bin/python"])
        );
        assert_eq!(
            RayRunner::python_for(&s(&["uv", "run", "python3.12", "-m", "collab"])),
            s(&["uv", "run", "python3.12"])
        );
        assert_eq!(
            RayRunner::python_for(&s(&["/nonexistent/collab"])),
            s(&["python3"])
        );
        assert_eq!(RayRunner::python_for(&[]), s(&["python3"]));
        assert!(!is_python("pythonic") && !is_python("collab") && is_python("/x/python3"));

        let tmp = tempfile::tempdir().unwrap();
        let script = tmp.path().join("collab");
        std::fs::write(&script, "#!/opt/env/bin/python3.11\nimport sys\n").unwrap();
        let p = script.display().to_string();
        assert_eq!(
            RayRunner::python_for(&s(&[&p, "evaluate"])),
            s(&["/opt/env/bin/python3.11"])
        );
        std::fs::write(&script, "#!/usr/bin/env python3\n").unwrap();
        assert_eq!(
            RayRunner::python_for(&s(&[&p])),
            s(&["/usr/bin/env", "python3"])
        );
        std::fs::write(&script, "#!/bin/sh\nexec true\n").unwrap();
        assert_eq!(RayRunner::python_for(&s(&[&p])), s(&["python3"]));
    }

    #[test]
    fn the_driver_spec_wraps_the_job_command() {
        let tmp = tempfile::tempdir().unwrap();
        let mut job = spec(
            "m-r1-eval-v1",
            JobKind::Evaluate,
            "/venv/bin/python",
            &[
                "-m",
                "collab",
                "evaluate",
                "--workers",
                "2",
                "--out",
                "r.json",
            ],
            tmp.path(),
        );
        job.env = vec![("COLLAB_USER".into(), "collabd scheduler".into())];
        job.retries = 2;
        let r = RayRunner::new("127.0.0.1:6379", s(&["/venv/bin/python", "-X", "utf8"]));
        let d = r.driver_spec(&job);
        assert_eq!(d.program, Path::new("/venv/bin/python"));
        assert_eq!(
            d.args,
            s(&[
                "-X",
                "utf8",
                "-m",
                "collab.ray.job",
                "--address",
                "127.0.0.1:6379",
                "--num-cpus",
                "2",
                "--env",
                "COLLAB_USER=collabd scheduler",
                "--",
                "/venv/bin/python",
                "-m",
                "collab",
                "evaluate",
                "--workers",
                "2",
                "--out",
                "r.json",
            ])
        );
        // Everything the supervision needs is the job's own.
        assert_eq!(
            (&d.id, d.kind, &d.log_dir, d.retries, &d.env),
            (&job.id, job.kind, &job.log_dir, 2, &job.env)
        );
        let train = spec("t", JobKind::Train, "collab", &["train"], tmp.path());
        assert_eq!(RayRunner::cpus_for(&train), 1);
        assert_eq!(RayRunner::new("h:1", vec![]).python(), ["python3"]);
    }
}
