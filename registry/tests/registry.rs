//! The registry end to end through its library API: versions, artifacts, the gate, aliases,
//! the audit log, migrations, and the errors users meet.
//!
//! Every store-level test runs on both stores: `sqlite::NAME` on the embedded SQLite store,
//! `postgres::NAME` on a fresh database of a private PostgreSQL server the tests start
//! (`common/postgres.rs`; skipped, saying so, where PostgreSQL is not installed).

mod common;

use collab_registry::sqlite::{migrations, SCHEMA_VERSION};
use collab_registry::{
    gate, EvalStatus, ModelRef, MoveKind, Outcome, Registry, RegistryError, Rules,
};
use common::*;
use std::path::Path;

const TASKS: [&str; 3] = ["reach-v3", "push-v3", "drawer-close-v3"];

fn r(s: &str) -> ModelRef {
    s.parse().unwrap()
}

/// A registry with `n` versions of `m` (distinct weights), returns their weights' sha256.
fn with_versions(b: &Backend, dir: &Path, n: usize) -> (Registry, Vec<String>) {
    let mut reg = b.create(dir.join("reg"));
    let mut shas = Vec::new();
    for i in 0..n {
        let w = format!("weights-{i}").repeat(100).into_bytes();
        let ck = checkpoint(&dir.join(format!("ck{i}")), &w, None);
        let v = reg.register("m", &ck, "tester").unwrap();
        assert_eq!(v.version, i as i64 + 1);
        shas.push(v.weights_sha256);
    }
    (reg, shas)
}

fn evaluate(reg: &mut Registry, version: i64, sha: &str, seed_set: &str, rate: f64) {
    let per_task = 10;
    let v = results_json(&TASKS, per_task, seed_set, "policy", sha, |_, i| {
        (i as f64) < rate * per_task as f64
    });
    reg.add_evaluation(&ModelRef::version("m", version), &evaluation(&v))
        .unwrap();
}

fn lenient() -> Rules {
    Rules::parse("min_episodes = 10\nalpha = 0.05\n", "rules.toml").unwrap()
}

fn register_resolve_and_fetch_round_trip(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (reg, shas) = with_versions(b, tmp.path(), 2);
    let res = reg.resolve(&r("m@2")).unwrap();
    assert_eq!(res.version.weights_sha256, shas[1]);
    assert_eq!(
        sha256_hex(&std::fs::read(res.path.join("model.safetensors")).unwrap()),
        shas[1]
    );
    assert_eq!(reg.resolve(&r("m")).unwrap().version.version, 2, "latest");
    let out = tmp.path().join("fetched");
    reg.fetch(&r("m@1"), &out).unwrap();
    assert_eq!(
        sha256_hex(&std::fs::read(out.join("model.safetensors")).unwrap()),
        shas[0]
    );
    assert!(out.join("lineage.json").is_file());
    // The same checkpoint registered again is a new version sharing one artifact.
    let mut reg = reg;
    let again = reg
        .register("m", &tmp.path().join("ck0"), "tester")
        .unwrap();
    assert_eq!(
        again.artifact_sha256,
        reg.version(&r("m@1")).unwrap().artifact_sha256
    );
}

fn a_fine_tuned_checkpoint_names_its_parent_version(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 1);
    let ck = checkpoint(&tmp.path().join("child"), b"child weights", Some(&shas[0]));
    let v = reg.register("m", &ck, "tester").unwrap();
    assert_eq!(v.parent.as_ref().map(|k| k.version), Some(1));
    let l = reg.lineage(&r("m@2")).unwrap();
    assert_eq!(l.ancestors.len(), 1);
    assert_eq!(l.ancestors[0].version, 1);
    assert!(
        l.dataset.unwrap().unavailable.is_some(),
        "the fixture's dataset does not exist"
    );
}

fn a_damaged_artifact_is_refused_and_a_restored_one_accepted(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (reg, _) = with_versions(b, tmp.path(), 1);
    let path = reg
        .resolve(&r("m@1"))
        .unwrap()
        .path
        .join("model.safetensors");
    let original = std::fs::read(&path).unwrap();
    let mut perms = std::fs::metadata(&path).unwrap().permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perms.set_readonly(false);
    std::fs::set_permissions(&path, perms).unwrap();

    let mut flipped = original.clone();
    flipped[7] ^= 0x01;
    std::fs::write(&path, &flipped).unwrap();
    let e = reg.resolve(&r("m@1")).unwrap_err();
    assert!(matches!(e, RegistryError::ArtifactCorrupt { .. }), "{e}");
    assert!(
        e.to_string().contains("model.safetensors has sha256"),
        "{e}"
    );
    assert!(reg.fetch(&r("m@1"), &tmp.path().join("out")).is_err());
    assert!(
        !tmp.path().join("out").exists(),
        "a failed fetch leaves nothing"
    );

    std::fs::write(&path, &original[..original.len() - 1]).unwrap();
    let e = reg.resolve(&r("m@1")).unwrap_err().to_string();
    assert!(e.contains("bytes"), "{e}");

    std::fs::write(&path, &original).unwrap(); // same bytes, new mtime: re-hashed, accepted
    reg.resolve(&r("m@1")).unwrap();
    // ... and resealed: the stored seal now has the file's new mtime.
    let sha = reg.version(&r("m@1")).unwrap().artifact_sha256;
    let sealed = reg.store().artifact(&sha).unwrap().unwrap();
    let f = sealed
        .files
        .iter()
        .find(|f| f.path == "model.safetensors")
        .unwrap();
    let mtime = std::fs::metadata(&path).unwrap().modified().unwrap();
    let ns = mtime
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i128;
    assert_eq!(f.mtime_ns, ns);

    std::fs::remove_file(&path).unwrap();
    let e = reg.resolve(&r("m@1")).unwrap_err().to_string();
    assert!(e.contains("missing"), "{e}");
}

fn gate_rejects_worse_promotes_better_and_the_evidence_reproduces_it(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 3);
    evaluate(&mut reg, 1, &shas[0], "eval-v1", 0.5);
    evaluate(&mut reg, 2, &shas[1], "eval-v1", 0.0);
    evaluate(&mut reg, 3, &shas[2], "eval-v1", 0.9);
    let first = reg
        .promote(&r("m@1"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(
        first.decision.outcome,
        Outcome::Pass,
        "no holder: floors only"
    );

    let worse = reg
        .promote(&r("m@2"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(worse.decision.outcome, Outcome::Fail);
    assert!(worse.event.is_none());
    assert_eq!(reg.resolve(&r("m@production")).unwrap().version.version, 1);

    let better = reg
        .promote(&r("m@3"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(
        better.decision.outcome,
        Outcome::Pass,
        "{:?}",
        better.decision.reasons
    );
    assert_eq!(better.event.as_ref().unwrap().from, Some(1));
    assert_eq!(reg.resolve(&r("m@production")).unwrap().version.version, 3);

    for d in [&worse.decision, &better.decision] {
        let stored = reg.decision(d.id).unwrap();
        let j = gate::recheck(&stored.evidence).unwrap().expect("judged");
        assert_eq!(j.outcome, stored.outcome);
        assert_eq!(j.reasons, stored.reasons);
        let p = stored.evidence["judgement"]["p_value"].as_f64().unwrap();
        assert_eq!(j.p_value, Some(p));
    }
    // 12 paired episodes favour m@3 (b), none m@1: p = 2^-12.
    let j = gate::recheck(&better.decision.evidence).unwrap().unwrap();
    assert_eq!((j.b, j.c), (12, 0));
    assert!((j.p_value.unwrap() - 0.5f64.powi(12)).abs() < 1e-15);
}

fn gate_refuses_what_it_cannot_pair(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 4);
    evaluate(&mut reg, 1, &shas[0], "eval-v1", 0.2);
    reg.promote(&r("m@1"), "production", &lenient(), "tester")
        .unwrap();

    // Different seed sets.
    evaluate(&mut reg, 2, &shas[1], "eval-v2", 1.0);
    let d = reg
        .gate(&r("m@2"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(d.outcome, Outcome::Refused);
    assert!(
        d.reasons[0].contains("no evaluation on MT10/eval-v2/policy"),
        "{:?}",
        d.reasons
    );

    // A partial evaluation (one task short).
    let mut v = results_json(&TASKS, 10, "eval-v1", "policy", &shas[2], |_, _| true);
    v["episodes"].as_array_mut().unwrap().truncate(25);
    let ev = evaluation(&v);
    assert_eq!(ev.status, EvalStatus::Partial);
    reg.add_evaluation(&r("m@3"), &ev).unwrap();
    let p = reg
        .promote(&r("m@3"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(p.decision.outcome, Outcome::Refused);
    assert!(
        p.decision.reasons[0].contains("partial"),
        "{:?}",
        p.decision.reasons
    );
    assert!(p.event.is_none());

    // No evaluation at all; and an incumbent without one.
    let d = reg
        .gate(&r("m@4"), "production", &lenient(), "tester")
        .unwrap();
    assert_eq!(d.outcome, Outcome::Refused);
    evaluate(&mut reg, 4, &shas[3], "eval-v1", 1.0);
    reg.force(&r("m@2"), "candidate", "tester", "set up")
        .unwrap();
    let d = reg
        .gate(&r("m@4"), "candidate", &lenient(), "tester")
        .unwrap();
    assert_eq!(d.outcome, Outcome::Refused);
    assert!(
        d.reasons[0].contains("the incumbent (version 2) has no evaluation on MT10/eval-v1/policy"),
        "{:?}",
        d.reasons
    );
    assert_eq!(
        reg.resolve(&r("m@production")).unwrap().version.version,
        1,
        "nothing moved"
    );
}

fn forced_promotions_are_audited_and_rollbacks_walk_back(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, _) = with_versions(b, tmp.path(), 3);
    for v in 1..=3 {
        reg.force(
            &ModelRef::version("m", v),
            "production",
            "alice",
            &format!("step {v}"),
        )
        .unwrap();
    }
    let h = reg.history("m", Some("production")).unwrap();
    assert_eq!(h.len(), 3);
    assert!(h
        .iter()
        .all(|e| e.kind == MoveKind::Force && e.who == "alice"));
    assert_eq!(
        reg.decision(h[2].decision.unwrap()).unwrap().outcome,
        Outcome::Forced
    );

    assert_eq!(reg.rollback("m", "production", "bob", "").unwrap().to, 2);
    assert_eq!(reg.rollback("m", "production", "bob", "").unwrap().to, 1);
    let e = reg.rollback("m", "production", "bob", "").unwrap_err();
    assert!(e.to_string().contains("no holder before version 1"), "{e}");
    assert_eq!(reg.resolve(&r("m@production")).unwrap().version.version, 1);
    let seqs: Vec<i64> = reg
        .store()
        .audit_log()
        .unwrap()
        .iter()
        .map(|e| e.seq)
        .collect();
    assert_eq!(seqs, (1..=5).collect::<Vec<_>>());
    assert!(
        reg.force(&r("m@2"), "production", "x", " ").is_err(),
        "a forced move needs a reason"
    );
}

fn concurrent_promotions_make_one_move_per_decision(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 9);
    // Version k succeeds on a growing share: every later one beats every earlier one.
    for (k, sha) in shas.iter().enumerate() {
        evaluate(&mut reg, k as i64 + 1, sha, "eval-v1", k as f64 / 8.0);
    }
    drop(reg);
    let rules = Rules::parse("min_episodes = 1\nalpha = 1.0\nmin_mean_gain = 0.0\n", "r").unwrap();
    let dir = tmp.path().join("reg");
    std::thread::scope(|s| {
        for k in 1..=9i64 {
            let dir = dir.clone();
            let rules = rules.clone();
            s.spawn(move || {
                let mut reg = b.open(&dir).unwrap();
                match reg.promote(&ModelRef::version("m", k), "production", &rules, "t") {
                    Ok(_) | Err(RegistryError::GateRefused(_)) => {}
                    Err(e) => panic!("{e}"),
                }
            });
        }
    });
    let reg = b.open(&dir).unwrap();
    let log = reg.store().audit_log().unwrap();
    let seqs: Vec<i64> = log.iter().map(|e| e.seq).collect();
    assert_eq!(
        seqs,
        (1..=log.len() as i64).collect::<Vec<_>>(),
        "no gap, no duplicate"
    );
    let decisions: std::collections::BTreeSet<i64> =
        log.iter().map(|e| e.decision.unwrap()).collect();
    assert_eq!(decisions.len(), log.len(), "one move per decision");
    for e in &log {
        let d = reg.decision(e.decision.unwrap()).unwrap();
        assert_eq!(d.outcome, Outcome::Pass);
        assert_eq!(
            (d.candidate, d.incumbent),
            (e.to, e.from),
            "each move is the decision's"
        );
    }
    // Each move went from the holder the decision compared against: a chain.
    for w in log.windows(2) {
        assert_eq!(w[1].from, Some(w[0].to));
    }
    let passes = reg
        .store()
        .decisions("m")
        .unwrap()
        .iter()
        .filter(|d| d.outcome == Outcome::Pass)
        .count();
    assert_eq!(passes, log.len());
}

#[test]
fn sqlite_an_old_schema_opens_and_a_newer_one_is_refused_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("reg");
    std::fs::create_dir_all(dir.join("artifacts")).unwrap();
    let db = dir.join("registry.db");
    {
        let mut conn = rusqlite::Connection::open(&db).unwrap();
        migrations().to_version(&mut conn, 1).unwrap();
        conn.execute_batch(
            "INSERT INTO models (name, created_at, created_by) VALUES ('old', 't', 'u');
             INSERT INTO artifacts VALUES ('aa', 1, '[]', 't');
             INSERT INTO versions (model_id, version, artifact_sha256, uri, size, weights_sha256, policy,
                 training_config, metrics, lineage, created_at, created_by)
               VALUES (1, 1, 'aa', 'file:///x', 1, 'ww', 'vla-flow', '{}', '{}', '{}', 't', 'u');",
        )
        .unwrap();
    }
    let reg = Registry::open(&dir).unwrap();
    assert_eq!(reg.version(&r("old@1")).unwrap().weights_sha256, "ww");
    drop(reg);
    let conn = rusqlite::Connection::open(&db).unwrap();
    let v: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(v, SCHEMA_VERSION);
    // Schema 2's triggers keep the audit log append-only.
    conn.execute(
        "INSERT INTO alias_events (seq, model_id, alias, to_version_id, kind, who, why, at) VALUES (1, 1, 'p', 1, 'force', 'u', 'w', 't')",
        [],
    )
    .unwrap();
    let e = conn
        .execute("DELETE FROM alias_events", [])
        .unwrap_err()
        .to_string();
    assert!(e.contains("append-only"), "{e}");
    conn.pragma_update(None, "user_version", 99).unwrap();
    drop(conn);

    let before = std::fs::read(&db).unwrap();
    let e = Registry::open(&dir).err().expect("refused");
    assert!(
        matches!(e, RegistryError::SchemaTooNew { found: 99, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("newer"), "{e}");
    assert_eq!(std::fs::read(&db).unwrap(), before, "not changed");
}

fn bad_input_names_what_is_wrong(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 1);
    let msg = |e: RegistryError| e.to_string();
    assert!(msg(reg.version(&r("nope@1")).unwrap_err()).contains("unknown model \"nope\""));
    assert!(msg(reg.version(&r("m@7")).unwrap_err()).contains("no version 7 (it has 1)"));
    assert!(msg(reg.version(&r("m@staging")).unwrap_err()).contains("no alias \"staging\""));
    assert!("m@".parse::<ModelRef>().is_err());
    let none = tmp.path().join("none");
    match &b.server {
        None => assert!(Registry::open(&none).is_err()),
        Some(server) => {
            // A database without a registry: refused, and nothing is created in it.
            let empty = server.database("empty");
            let e = Registry::open_with_database(&none, Some(&empty))
                .err()
                .unwrap();
            assert!(matches!(e, RegistryError::NoRegistry(_)), "{e}");
            assert!(e.to_string().contains(&empty), "{e}");
            assert_eq!(
                server.psql(&empty, "SELECT to_regclass('registry_migrations') IS NULL"),
                "t"
            );
        }
    }
    assert!(!none.exists(), "opening does not create");

    let ck = tmp.path().join("noweights");
    checkpoint(&ck, b"w", None);
    std::fs::remove_file(ck.join("model.safetensors")).unwrap();
    assert!(msg(reg.register("m", &ck, "t").unwrap_err()).contains("no model.safetensors"));
    let ck = checkpoint(&tmp.path().join("nolineage"), b"w", None);
    std::fs::remove_file(ck.join("lineage.json")).unwrap();
    assert!(msg(reg.register("m", &ck, "t").unwrap_err()).contains("no lineage.json"));
    let ck = checkpoint(&tmp.path().join("badsha"), b"w", None);
    std::fs::write(ck.join("model.sha256"), "beef  model.safetensors\n").unwrap();
    assert!(msg(reg.register("m", &ck, "t").unwrap_err()).contains("model.sha256 says"));
    assert!(reg
        .register("bad name", &tmp.path().join("ck0"), "t")
        .is_err());

    // Results of other weights are refused.
    let v = results_json(
        &TASKS,
        2,
        "eval-v1",
        "policy",
        "not-these-weights",
        |_, _| true,
    );
    assert!(
        msg(reg.add_evaluation(&r("m@1"), &evaluation(&v)).unwrap_err())
            .contains("it evaluated weights")
    );
    let v = results_json(&TASKS, 2, "eval-v1", "policy", &shas[0], |_, _| true);
    let mut dup = v.clone();
    let first = dup["episodes"][0].clone();
    dup["episodes"].as_array_mut().unwrap().push(first);
    let e = collab_registry::parse_evaluation(&dup.to_string(), "res.json", "t")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("res.json: ") && e.contains("appears twice"),
        "{e}"
    );
    let e = collab_registry::parse_evaluation("{\"schema\": \"x\"}", "res.json", "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("collab.evaluation.v1"), "{e}");

    let e = Rules::parse("alpha = 0.05\n[gate]\nmin_gain = 1\n", "rules.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("rules.toml:2:") || e.starts_with("rules.toml:3:"),
        "{e}"
    );
    let e = reg
        .promote(&r("m@1"), "Production", &Rules::default(), "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("alias \"Production\""), "{e}");
}

fn review_fixes_hold(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 2);
    // Results that do not say which weights they evaluated are refused.
    let mut v = results_json(&TASKS, 2, "eval-v1", "policy", &shas[0], |_, _| true);
    v["config"]["checkpoint"] = serde_json::json!({});
    let e = collab_registry::parse_evaluation(&v.to_string(), "r.json", "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("config.checkpoint.model_sha256"), "{e}");
    let mut v = results_json(&TASKS, 2, "eval-v1", "policy", &shas[0], |_, _| true);
    v["episodes"][0]["steps"] = serde_json::json!(-5);
    assert!(collab_registry::parse_evaluation(&v.to_string(), "r.json", "t").is_err());

    // A linked weights file is copied as the file it points at.
    let real = tmp.path().join("real.safetensors");
    std::fs::write(&real, b"linked weights").unwrap();
    let ck = checkpoint(&tmp.path().join("linked"), b"x", None);
    std::fs::remove_file(ck.join("model.safetensors")).unwrap();
    std::fs::remove_file(ck.join("model.sha256")).unwrap();
    std::os::unix::fs::symlink(&real, ck.join("model.safetensors")).unwrap();
    let linked = reg.register("m", &ck, "t").unwrap();
    assert_eq!(linked.weights_sha256, sha256_hex(b"linked weights"));
    let got = reg
        .resolve(&ModelRef::version("m", linked.version))
        .unwrap();
    assert!(got.path.join("model.safetensors").is_file());
    std::fs::remove_file(&real).unwrap();
    let e = reg.register("m", &ck, "t").unwrap_err().to_string();
    assert!(
        e.contains("model.safetensors") && e.contains("link to nothing"),
        "{e}"
    );

    // Forcing the holder onto itself is refused; a forced decision re-checks as not judged.
    let p = reg.force(&r("m@1"), "production", "t", "first").unwrap();
    assert_eq!(gate::recheck(&p.decision.evidence).unwrap(), None);
    assert!(matches!(
        reg.force(&r("m@1"), "production", "t", "again"),
        Err(RegistryError::GateRefused(_))
    ));
    assert!(matches!(
        reg.decision(999),
        Err(RegistryError::UnknownDecision(999))
    ));

    // An incumbent whose evaluations hold no episode cannot be beaten by default.
    let empty = |sha: &str| {
        let mut v = results_json(&TASKS, 0, "eval-v1", "policy", sha, |_, _| true);
        v["status"] = serde_json::json!("complete");
        evaluation(&v)
    };
    reg.add_evaluation(&r("m@1"), &empty(&shas[0])).unwrap();
    reg.add_evaluation(&r("m@2"), &empty(&shas[1])).unwrap();
    let d = reg
        .gate(
            &r("m@2"),
            "production",
            &Rules::parse("min_episodes = 1\nalpha = 1.0\n", "r").unwrap(),
            "t",
        )
        .unwrap();
    assert_eq!(d.outcome, Outcome::Fail, "{:?}", d.reasons);
    assert!(Rules::parse("min_episodes = 0\n", "r").is_err());

    // fetch never writes into (or removes) a folder that exists.
    let dest = tmp.path().join("exists");
    std::fs::create_dir(&dest).unwrap();
    std::fs::write(dest.join("mine.txt"), b"keep").unwrap();
    assert!(reg.fetch(&r("m@1"), &dest).is_err());
    assert_eq!(std::fs::read(dest.join("mine.txt")).unwrap(), b"keep");
}

fn a_move_judged_on_stale_history_writes_nothing(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, _) = with_versions(b, tmp.path(), 3);
    reg.force(&r("m@1"), "production", "t", "a").unwrap();
    reg.force(&r("m@2"), "production", "t", "b").unwrap();
    let seen = reg
        .history("m", Some("production"))
        .unwrap()
        .last()
        .unwrap()
        .seq;
    // Meanwhile production goes 2 -> 3 -> 2 (A-B-A): the holder is the same, history is not.
    reg.force(&r("m@3"), "production", "t", "c").unwrap();
    reg.force(&r("m@2"), "production", "t", "d").unwrap();
    let mut store = b.store(&tmp.path().join("reg"));
    let mv = collab_registry::AliasMove {
        model: "m".into(),
        alias: "production".into(),
        expected_from: Some(2),
        expected_last_seq: Some(seen),
        to: 1,
        kind: MoveKind::Rollback,
        who: "t".into(),
        why: "stale".into(),
    };
    assert!(
        store.move_alias(&mv, None).unwrap().is_none(),
        "stale history: nothing written"
    );
    assert_eq!(reg.history("m", Some("production")).unwrap().len(), 4);
    // A rollback that reads history now goes back to 3, the holder before the last move.
    assert_eq!(reg.rollback("m", "production", "t", "").unwrap().to, 3);
}

fn scheduler_states_save_by_compare_and_swap_and_jobs_upsert(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, shas) = with_versions(b, tmp.path(), 2);
    assert!(reg.scheduler_state("m").unwrap().is_none());
    let s1 = serde_json::json!({"phase": "collecting"});
    assert_eq!(reg.save_scheduler_state("m", &s1, None).unwrap(), Some(1));
    // A second service that read "no state" must not overwrite the first one's.
    assert_eq!(reg.save_scheduler_state("m", &s1, None).unwrap(), None);
    let s2 = serde_json::json!({"phase": "training"});
    assert_eq!(
        reg.save_scheduler_state("m", &s2, Some(1)).unwrap(),
        Some(2)
    );
    assert_eq!(reg.save_scheduler_state("m", &s1, Some(1)).unwrap(), None);
    let row = reg.scheduler_state("m").unwrap().unwrap();
    assert_eq!((row.state, row.revision), (s2.clone(), 2));
    // A heartbeat refreshes updated_at at the same revision, and only at that revision.
    raw_sql(
        b,
        tmp.path(),
        "UPDATE scheduler_states SET updated_at = '2000-01-01T00:00:00Z'",
    );
    assert!(
        !reg.renew_scheduler_state("m", 1).unwrap(),
        "a stale revision"
    );
    assert!(
        !reg.renew_scheduler_state("other", 1).unwrap(),
        "no such row"
    );
    let row = reg.scheduler_state("m").unwrap().unwrap();
    assert_eq!(row.updated_at, "2000-01-01T00:00:00Z");
    assert!(reg.renew_scheduler_state("m", 2).unwrap());
    let row = reg.scheduler_state("m").unwrap().unwrap();
    assert_eq!((&row.state, row.revision), (&s2, 2), "not a save");
    assert!(row.updated_at.as_str() > "2020", "{}", row.updated_at);

    let mut job = collab_registry::JobRecord {
        id: "m-r1-train".into(),
        model: "m".into(),
        kind: "train".into(),
        state: "running".into(),
        spec: serde_json::json!({"args": ["train"]}),
        status: None,
        created_at: "2026-01-01T00:00:00Z".into(),
        updated_at: "2026-01-01T00:00:00Z".into(),
    };
    reg.save_job(&job).unwrap();
    job.state = "succeeded".into();
    job.status = Some(serde_json::json!({"exit_code": 0}));
    reg.save_job(&job).unwrap();
    let later = collab_registry::JobRecord {
        id: "m-r1-eval".into(),
        created_at: "2026-01-01T00:01:00Z".into(),
        ..job.clone()
    };
    reg.save_job(&later).unwrap();
    assert_eq!(reg.job("m-r1-train").unwrap().unwrap(), job);
    let ids: Vec<String> = reg
        .jobs(Some("m"), 10)
        .unwrap()
        .into_iter()
        .map(|j| j.id)
        .collect();
    assert_eq!(
        ids,
        ["m-r1-eval", "m-r1-train"],
        "newest first, updated in place"
    );
    assert_eq!(reg.jobs(None, 1).unwrap().len(), 1);
    assert!(reg.jobs(Some("other"), 10).unwrap().is_empty());

    let found = reg.version_with_weights("m", &shas[1]).unwrap().unwrap();
    assert_eq!(found.version, 2);
    assert!(reg.version_with_weights("m", "00").unwrap().is_none());
}

/// Runs SQL on the backend's database under the store (the test's registry at `tmp/reg`).
fn raw_sql(b: &Backend, tmp: &Path, sql: &str) {
    match b.database() {
        None => {
            rusqlite::Connection::open(tmp.join("reg/registry.db"))
                .unwrap()
                .execute_batch(sql)
                .unwrap();
        }
        Some(_) => {
            b.psql(sql);
        }
    }
}

fn concurrent_registrations_number_versions_one_by_one(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    drop(with_versions(b, tmp.path(), 1));
    let dir = tmp.path().join("reg");
    let cks: Vec<_> = (0..8)
        .map(|i| {
            checkpoint(
                &tmp.path().join(format!("c{i}")),
                format!("concurrent {i}").as_bytes(),
                None,
            )
        })
        .collect();
    let got: Vec<i64> = std::thread::scope(|s| {
        let handles: Vec<_> = cks
            .iter()
            .enumerate()
            .map(|(i, ck)| {
                let dir = &dir;
                s.spawn(move || {
                    let mut reg = b.open(dir).unwrap();
                    // Half of them on a model that does not exist yet.
                    let model = if i % 2 == 0 { "m" } else { "fresh" };
                    reg.register(model, ck, "t").unwrap().version
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let reg = b.open(&dir).unwrap();
    let numbers = |model: &str| -> Vec<i64> {
        reg.versions(model)
            .unwrap()
            .iter()
            .map(|v| v.version)
            .collect()
    };
    assert_eq!(numbers("m"), (1..=5).collect::<Vec<_>>());
    assert_eq!(numbers("fresh"), (1..=4).collect::<Vec<_>>());
    let mut sorted = got.clone();
    sorted.sort();
    assert_eq!(
        sorted,
        [1, 2, 2, 3, 3, 4, 4, 5],
        "each got its own number: {got:?}"
    );
}

fn concurrent_scheduler_saves_let_exactly_one_win(b: &Backend) {
    let tmp = tempfile::tempdir().unwrap();
    let (mut reg, _) = with_versions(b, tmp.path(), 1);
    let dir = tmp.path().join("reg");
    for expected in [None, Some(1)] {
        let wins: usize = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8)
                .map(|i| {
                    let dir = &dir;
                    s.spawn(move || {
                        let mut reg = b.open(dir).unwrap();
                        let state = serde_json::json!({"writer": i});
                        reg.save_scheduler_state("m", &state, expected)
                            .unwrap()
                            .is_some() as usize
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).sum()
        });
        assert_eq!(wins, 1, "expected {expected:?}: one writer wins");
    }
    let row = reg.scheduler_state("m").unwrap().unwrap();
    assert_eq!(row.revision, 2);
    assert!(reg.save_scheduler_state("m", &row.state, Some(2)).unwrap() == Some(3));
}

/// `sqlite::NAME` and `postgres::NAME` for each test function.
macro_rules! on_both_stores {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[test]
                fn $name() {
                    super::$name(&super::Backend::sqlite())
                }
            )*
        }
        mod postgres {
            $(
                #[test]
                fn $name() {
                    if let Some(b) = super::Backend::postgres(stringify!($name)) {
                        super::$name(&b)
                    }
                }
            )*
        }
    };
}

on_both_stores!(
    register_resolve_and_fetch_round_trip,
    a_fine_tuned_checkpoint_names_its_parent_version,
    a_damaged_artifact_is_refused_and_a_restored_one_accepted,
    gate_rejects_worse_promotes_better_and_the_evidence_reproduces_it,
    gate_refuses_what_it_cannot_pair,
    forced_promotions_are_audited_and_rollbacks_walk_back,
    concurrent_promotions_make_one_move_per_decision,
    bad_input_names_what_is_wrong,
    review_fixes_hold,
    a_move_judged_on_stale_history_writes_nothing,
    scheduler_states_save_by_compare_and_swap_and_jobs_upsert,
    concurrent_registrations_number_versions_one_by_one,
    concurrent_scheduler_saves_let_exactly_one_win,
);

#[test]
fn postgres_an_old_schema_opens_and_a_newer_one_is_refused_untouched() {
    let Some(b) = Backend::postgres("old_schema") else {
        return;
    };
    let url = b.database().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("reg");
    {
        let mut client = ::postgres::Client::connect(url, ::postgres::NoTls).unwrap();
        assert_eq!(
            collab_registry::postgres::migrate(&mut client, "test", 1).unwrap(),
            1
        );
        client
            .batch_execute(
                "INSERT INTO models (name, created_at, created_by) VALUES ('old', 't', 'u');
                 INSERT INTO artifacts VALUES ('aa', 1, '[]', 't');
                 INSERT INTO versions (model_id, version, artifact_sha256, uri, size, weights_sha256,
                     policy, training_config, metrics, lineage, created_at, created_by)
                   VALUES (1, 1, 'aa', 'file:///x', 1, 'ww', 'vla-flow', '{}', '{}', '{}', 't', 'u');",
            )
            .unwrap();
    }
    let reg = b.open(&dir).unwrap();
    assert_eq!(reg.version(&r("old@1")).unwrap().weights_sha256, "ww");
    drop(reg);
    assert_eq!(
        b.psql("SELECT string_agg(version || ':' || name, ',' ORDER BY version) FROM registry_migrations"),
        "1:m1_initial,2:m2_append_only,3:m3_alias_index,4:m4_scheduler"
    );
    assert_eq!(
        collab_registry::postgres::SCHEMA_VERSION,
        collab_registry::sqlite::SCHEMA_VERSION
    );
    // Schema 2's triggers keep the audit log and the decisions append-only.
    b.psql(
        "INSERT INTO alias_events (seq, model_id, alias, to_version_id, kind, who, why, at) \
         VALUES (1, 1, 'p', 1, 'force', 'u', 'w', 't')",
    );
    let server = b.server.as_ref().unwrap();
    for sql in [
        "DELETE FROM alias_events",
        "UPDATE alias_events SET who = 'x'",
        "TRUNCATE alias_events",
    ] {
        let out = std::process::Command::new(common::postgres::bindir().unwrap().join("psql"))
            .args(["-X", "-v", "ON_ERROR_STOP=1", "-d", url, "-c", sql])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{sql} was allowed");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("alias_events is append-only"), "{sql}: {err}");
    }
    assert_eq!(server.psql(url, "SELECT COUNT(*) FROM alias_events"), "1");

    // A newer schema is refused before anything is written.
    b.psql("INSERT INTO registry_migrations VALUES (99, 'from_the_future', 't')");
    let snapshot = || {
        b.psql(
            "SELECT (SELECT string_agg(version || name, ',' ORDER BY version) FROM registry_migrations) \
             || ' ' || (SELECT string_agg(tablename, ',' ORDER BY tablename) FROM pg_tables \
             WHERE schemaname = 'public') || ' ' || (SELECT COUNT(*) FROM models)",
        )
    };
    let before = snapshot();
    for create in [false, true] {
        let e = if create {
            Registry::create_with_database(&dir, Some(url)).err()
        } else {
            Registry::open_with_database(&dir, Some(url)).err()
        }
        .expect("refused");
        assert!(
            matches!(e, RegistryError::SchemaTooNew { found: 99, .. }),
            "{e}"
        );
        assert!(
            e.to_string().contains("newer") && e.to_string().contains(url),
            "{e}"
        );
    }
    assert_eq!(snapshot(), before, "not changed");
}

#[test]
fn postgres_services_starting_together_migrate_once() {
    let Some(b) = Backend::postgres("migrate_once") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    std::thread::scope(|s| {
        for i in 0..6 {
            let b = &b;
            let dir = tmp.path().join(format!("svc{i}"));
            s.spawn(move || {
                let mut reg = b.create(&dir);
                let state = serde_json::json!({"i": i});
                reg.save_scheduler_state(&format!("m{i}"), &state, None)
                    .unwrap()
                    .expect("first save");
            });
        }
    });
    assert_eq!(b.psql("SELECT COUNT(*) FROM registry_migrations"), "4");
    assert_eq!(b.psql("SELECT COUNT(*) FROM scheduler_states"), "6");
}

#[test]
fn postgres_connection_errors_name_the_server_and_never_the_password() {
    // Nothing listens on a port just freed; no server is needed for this test.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("postgres://collab:hunter2@127.0.0.1:{port}/regdb");
    let tmp = tempfile::tempdir().unwrap();
    let e = Registry::open_with_database(tmp.path(), Some(&url))
        .err()
        .expect("no server");
    let msg = e.to_string();
    assert_eq!(e.kind(), "postgres", "{msg}");
    assert!(
        msg.starts_with(&format!("postgres://collab@127.0.0.1:{port}/regdb: ")),
        "{msg}"
    );
    assert!(msg.contains("connect"), "{msg}");
    let chain = format!("{:?} {}", e, anyhow_like_chain(&e));
    assert!(
        !msg.contains("hunter2") && !chain.contains("hunter2"),
        "{chain}"
    );
    assert!(!tmp.path().join("artifacts").exists(), "nothing created");

    // Not a PostgreSQL URL; a malformed one: refused, the password still hidden.
    let e = Registry::open_with_database(tmp.path(), Some("mysql://u:hunter2@h/db"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("postgres://") && !e.contains("hunter2"), "{e}");
    let e = Registry::open_with_database(tmp.path(), Some("postgres://u:hunter2@h:notaport/db"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("u:***@h:notaport/db") && !e.contains("hunter2"),
        "{e}"
    );
}

/// Every error in the chain, joined (what `{:#}` of an anyhow error prints).
fn anyhow_like_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut next = e.source();
    while let Some(s) = next {
        out.push_str(": ");
        out.push_str(&s.to_string());
        next = s.source();
    }
    out
}
