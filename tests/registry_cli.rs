//! `collab-data registry` as users run it: separate processes promoting at once, the audit
//! log afterwards, and the errors a person sees (exit 2 and a message naming what is wrong).

use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The private PostgreSQL server of the registry's tests (one harness for both crates).
#[path = "../registry/tests/common/postgres.rs"]
mod pg;

const BIN: &str = env!("CARGO_BIN_EXE_collab-data");

fn cli(reg: &Path, args: &[&str]) -> Output {
    cli_on(reg, None, args)
}

/// `collab-data registry --registry REG [--database DB] ARGS`.
fn cli_on(reg: &Path, db: Option<&str>, args: &[&str]) -> Output {
    let mut c = Command::new(BIN);
    c.arg("registry").arg("--registry").arg(reg);
    if let Some(db) = db {
        c.args(["--database", db]);
    }
    c.args(args)
        .env("COLLAB_USER", "tester")
        .env_remove("COLLAB_REGISTRY_DATABASE")
        .output()
        .unwrap()
}

fn ok_json(reg: &Path, args: &[&str]) -> Value {
    ok_json_on(reg, None, args)
}

fn ok_json_on(reg: &Path, db: Option<&str>, args: &[&str]) -> Value {
    let mut a = args.to_vec();
    a.push("--json");
    let out = cli_on(reg, db, &a);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn checkpoint(dir: &Path, weights: &[u8]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("model.safetensors"), weights).unwrap();
    std::fs::write(dir.join("config.json"), r#"{"policy": "vla-flow"}"#).unwrap();
    std::fs::write(
        dir.join("lineage.json"),
        json!({"model": "vla-flow", "steps": 10, "selection": {}}).to_string(),
    )
    .unwrap();
    dir.to_path_buf()
}

/// Results of `weights` on 3 tasks x 8 episodes; the first `k` of each task succeed.
fn results(path: &Path, weights_sha: &str, k: usize) -> PathBuf {
    let tasks = ["reach-v3", "push-v3", "door-open-v3"];
    let mut episodes = Vec::new();
    for t in tasks {
        for i in 0..8usize {
            episodes.push(
                json!({"task": t, "variant": i, "seed": 17 + i, "success": i < k,
                                 "steps": 50, "expert_steps": 0}),
            );
        }
    }
    let v = json!({"schema": "collab.evaluation.v1",
        "config": {"suite": "MT10", "tasks": tasks, "seed_set": "eval-v1", "mode": "policy",
                   "episodes_per_task": 8, "checkpoint": {"model_sha256": weights_sha}},
        "summary": {}, "episodes": episodes});
    std::fs::write(path, v.to_string()).unwrap();
    path.to_path_buf()
}

/// A registry with `n` versions of `m`, version k evaluated with k - 1 successes per task.
fn registry_with(tmp: &Path, n: usize) -> PathBuf {
    registry_with_on(tmp, n, None)
}

fn registry_with_on(tmp: &Path, n: usize, db: Option<&str>) -> PathBuf {
    let reg = tmp.join("reg");
    for k in 1..=n {
        let ck = checkpoint(
            &tmp.join(format!("ck{k}")),
            format!("weights {k}").as_bytes(),
        );
        let v = ok_json_on(
            &reg,
            db,
            &["register", "m", "--checkpoint", ck.to_str().unwrap()],
        );
        assert_eq!(v["version"], k as i64);
        let res = results(
            &tmp.join(format!("res{k}.json")),
            v["weights_sha256"].as_str().unwrap(),
            k - 1,
        );
        let r = format!("m@{k}");
        ok_json_on(
            &reg,
            db,
            &["add-evaluation", &r, "--results", res.to_str().unwrap()],
        );
    }
    reg
}

#[test]
fn processes_promoting_at_once_leave_an_audit_log_without_gaps() {
    promoting_at_once(None);
}

#[test]
fn processes_promoting_at_once_leave_an_audit_log_without_gaps_on_postgres() {
    let Some(server) = pg::PgServer::shared() else {
        return;
    };
    promoting_at_once(Some(&server.database("cli_promote")));
}

/// Eight processes promote at once (the database, if any, from the environment).
fn promoting_at_once(db: Option<&str>) {
    let tmp = tempfile::tempdir().unwrap();
    let reg = registry_with_on(tmp.path(), 8, db);
    let rules = tmp.path().join("rules.toml");
    std::fs::write(&rules, "min_episodes = 1\nalpha = 1.0\n").unwrap();
    let children: Vec<_> = (1..=8)
        .map(|k| {
            Command::new(BIN)
                .args(["registry", "--registry"])
                .arg(&reg)
                .args([
                    "promote",
                    &format!("m@{k}"),
                    "--to",
                    "production",
                    "--rules",
                ])
                .arg(&rules)
                .env_remove("COLLAB_REGISTRY_DATABASE")
                .envs(db.map(|d| ("COLLAB_REGISTRY_DATABASE", d)))
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in children {
        let out = c.wait_with_output().unwrap();
        // 0: moved; 1: the gate said no; 2 only for "already holds" (a lost race to itself).
        let code = out.status.code().unwrap();
        assert!(
            code == 0 || code == 1 || stderr(&out).contains("already holds"),
            "{code}: {}",
            stderr(&out)
        );
    }
    let log = ok_json_on(&reg, db, &["history", "m"]);
    let log = log.as_array().unwrap();
    assert!(!log.is_empty());
    for (i, e) in log.iter().enumerate() {
        assert_eq!(e["seq"], i as i64 + 1, "no gap, no duplicate");
        if i > 0 {
            assert_eq!(
                e["from"],
                log[i - 1]["to"],
                "each move starts where the last ended"
            );
        }
        let d = ok_json_on(&reg, db, &["decision", &e["decision"].to_string()]);
        assert_eq!(d["decision"]["outcome"], "pass");
        assert_eq!(d["decision"]["candidate"], e["to"]);
        assert_eq!(d["recheck_agrees"], true);
    }
    let ids: std::collections::BTreeSet<String> =
        log.iter().map(|e| e["decision"].to_string()).collect();
    assert_eq!(ids.len(), log.len(), "one move per decision");
    let prod = ok_json_on(&reg, db, &["resolve", "m@production"]);
    assert_eq!(prod["version"], log.last().unwrap()["to"]);
    assert_eq!(reg.join("registry.db").exists(), db.is_none());
}

#[test]
fn a_person_sees_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let reg = registry_with(tmp.path(), 2);

    let o = cli(&reg, &["show", "nope"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("unknown model \"nope\""),
        "{}",
        stderr(&o)
    );
    let o = cli(&reg, &["resolve", "m@production"]);
    assert!(
        stderr(&o).contains("no alias \"production\" (it has none)"),
        "{}",
        stderr(&o)
    );
    let o = cli(&reg, &["resolve", "m@0"]);
    assert_eq!(o.status.code(), Some(2));

    let rules = tmp.path().join("bad.toml");
    std::fs::write(&rules, "# gate\nalpha = 0.05\nmin_gain = 0.1\n").unwrap();
    let o = cli(
        &reg,
        &[
            "gate",
            "m@2",
            "--against",
            "m@production",
            "--rules",
            rules.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("bad.toml:3: unknown field `min_gain`"),
        "{}",
        stderr(&o)
    );

    let o = cli(&reg, &["promote", "m@2", "--to", "production", "--force"]);
    assert_eq!(o.status.code(), Some(2), "--force needs --reason");
    let o = cli(
        &reg,
        &[
            "promote",
            "m@2",
            "--to",
            "production",
            "--force",
            "--reason",
            "first",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let h = ok_json(&reg, &["history", "m", "--alias", "production"]);
    assert_eq!(h[0]["kind"], "force");
    assert_eq!(h[0]["who"], "tester");
    assert_eq!(h[0]["why"], "first");

    // The gate refuses m@1 (worse: 0 vs 1 success per task) with exit 1.
    let o = cli(&reg, &["promote", "m@1", "--to", "production"]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(String::from_utf8_lossy(&o.stdout).contains("FAIL"));

    let empty = tmp.path().join("none");
    let o = cli(&empty, &["ls"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no registry at"), "{}", stderr(&o));
    assert!(!empty.exists(), "reading never creates a registry");
}

#[test]
fn the_registry_commands_take_a_postgres_database_by_flag_or_environment() {
    let Some(server) = pg::PgServer::shared() else {
        return;
    };
    let url = server.database("cli_flag");
    let tmp = tempfile::tempdir().unwrap();
    let reg = tmp.path().join("reg");
    // Reading commands create nothing: an empty database is no registry.
    let o = cli_on(&reg, Some(&url), &["ls"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no registry at") && stderr(&o).contains(&url),
        "{}",
        stderr(&o)
    );
    assert!(!reg.exists());
    let ck = checkpoint(&tmp.path().join("ck"), b"pg weights");
    let v = ok_json_on(
        &reg,
        Some(&url),
        &["register", "m", "--checkpoint", ck.to_str().unwrap()],
    );
    assert_eq!(v["version"], 1);
    // The same registry through $COLLAB_REGISTRY_DATABASE.
    let out = Command::new(BIN)
        .args(["registry", "--registry"])
        .arg(&reg)
        .args(["resolve", "m@1", "--json"])
        .env("COLLAB_REGISTRY_DATABASE", &url)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["sha256"], v["weights_sha256"]);
    assert!(
        Path::new(r["path"].as_str().unwrap()).starts_with(reg.join("artifacts")),
        "{r}"
    );
    assert!(
        !reg.join("registry.db").exists(),
        "the records are in PostgreSQL"
    );
    assert_eq!(server.psql(&url, "SELECT name FROM models"), "m");
    // Without the database the folder holds no registry.
    assert_eq!(cli(&reg, &["ls"]).status.code(), Some(2));

    // An unreachable server: exit 2, the message names it, never the password.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let bad = format!("postgres://collab:hunter2@127.0.0.1:{port}/reg");
    let o = cli_on(&reg, Some(&bad), &["ls"]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(
        e.contains(&format!("postgres://collab@127.0.0.1:{port}/reg")) && !e.contains("hunter2"),
        "{e}"
    );
    // --help shows where the URL may come from, not the URL in the environment.
    let out = Command::new(BIN)
        .args(["registry", "--help"])
        .env("COLLAB_REGISTRY_DATABASE", &bad)
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("COLLAB_REGISTRY_DATABASE"), "{help}");
    assert!(!help.contains("hunter2"), "{help}");
}
