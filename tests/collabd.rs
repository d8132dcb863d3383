//! `collabd` as a client meets it: a real server on loopback, real HTTP, real recordings
//! ingested into real datasets, the registry behind the deployment query.

#[path = "support/recordings.rs"]
mod recordings;

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

const COLLABD: &str = env!("CARGO_BIN_EXE_collabd");
const COLLAB_DATA: &str = env!("CARGO_BIN_EXE_collab-data");

struct Server {
    child: Child,
    base: String,
    tokens: Value,
    dir: PathBuf,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `collabd init` in `dir` (with `edit` applied to the config), then `serve` on a free port.
fn start(dir: &Path, edit: impl Fn(String) -> String) -> Server {
    let out = Command::new(COLLABD)
        .args(["init", "--json", "--dir"])
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let init: Value = serde_json::from_slice(&out.stdout).unwrap();
    let cfg = dir.join("collabd.toml");
    assert_eq!(init["config"].as_str().unwrap(), cfg.to_str().unwrap());
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(
        !text.contains(init["tokens"]["admin"].as_str().unwrap()),
        "tokens are stored hashed"
    );
    std::fs::write(&cfg, edit(text)).unwrap();
    serve(dir, init["tokens"].clone(), &[])
}

/// `collabd serve` of the config in `dir` on a free port, with extra environment.
fn serve(dir: &Path, tokens: Value, env: &[(&str, &str)]) -> Server {
    let mut cmd = Command::new(COLLABD);
    cmd.args(["serve", "--listen", "127.0.0.1:0", "--config"])
        .arg(dir.join("collabd.toml"))
        .env_remove("COLLAB_FAULT")
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let v: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"));
    Server {
        child,
        base: format!("http://{}", v["listening"].as_str().unwrap()),
        tokens,
        dir: dir.to_path_buf(),
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into()
}

impl Server {
    fn token(&self, scope: &str) -> String {
        format!("Bearer {}", self.tokens[scope].as_str().unwrap())
    }

    fn get(&self, path: &str, scope: Option<&str>) -> (u16, Value) {
        let mut req = agent().get(format!("{}{path}", self.base));
        if let Some(s) = scope {
            req = req.header("Authorization", self.token(s));
        }
        let mut resp = req.call().unwrap();
        let status = resp.status().as_u16();
        let text = resp.body_mut().read_to_string().unwrap();
        (
            status,
            serde_json::from_str(&text).unwrap_or(Value::String(text)),
        )
    }

    fn post(&self, path: &str, scope: Option<&str>, body: &[u8]) -> (u16, Value) {
        let mut req = agent().post(format!("{}{path}", self.base));
        if body.first() == Some(&b'{') {
            req = req.header("Content-Type", "application/json");
        }
        if let Some(s) = scope {
            req = req.header("Authorization", self.token(s));
        }
        let mut resp = req.send(body).unwrap();
        let status = resp.status().as_u16();
        let text = resp.body_mut().read_to_string().unwrap();
        (
            status,
            serde_json::from_str(&text).unwrap_or(Value::String(text)),
        )
    }
}

fn recording(dir: &Path, uid: &str, episodes: usize) -> Vec<u8> {
    let p = dir.join(format!("{uid}.mcap"));
    let spec = recordings::Spec {
        episodes,
        steps: 4,
        ..Default::default()
    };
    recordings::write(&p, uid, &spec);
    std::fs::read(p).unwrap()
}

#[test]
fn every_route_needs_a_token_of_its_scope() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t);
    assert_eq!(s.get("/healthz", None).0, 200);
    let reads = [
        "/readyz",
        "/metrics",
        "/v1/datasets",
        "/v1/datasets/d",
        "/v1/datasets/d/versions",
        "/v1/models",
        "/v1/models/m",
        "/v1/models/m@production",
        "/v1/models/m/evaluations",
        "/v1/models/m/history",
        "/v1/decisions/1",
        "/v1/datasets/d/buffer",
        "/v1/scheduler",
        "/v1/scheduler/m",
        "/v1/jobs",
        "/v1/jobs/j",
        "/v1/jobs/j/logs",
    ];
    for path in reads {
        let (code, body) = s.get(path, None);
        assert_eq!(code, 401, "{path}");
        assert_eq!(body["error"]["code"], "unauthorized", "{path}");
        assert_eq!(s.get(path, Some("ingest")).0, 403, "{path}");
    }
    let posts = [
        ("/v1/datasets/d/recordings", "read"),
        ("/v1/models/m@1/promote", "ingest"),
        ("/v1/models/m/rollback", "read"),
        ("/v1/jobs/j/cancel", "ingest"),
    ];
    for (path, wrong) in posts {
        assert_eq!(s.post(path, None, b"").0, 401, "{path}");
        let (code, body) = s.post(path, Some(wrong), b"");
        assert_eq!(code, 403, "{path}");
        assert_eq!(body["error"]["code"], "forbidden");
    }
    let bad = agent()
        .get(format!("{}/v1/models", s.base))
        .header("Authorization", "Bearer not-a-token")
        .call()
        .unwrap();
    assert_eq!(bad.status().as_u16(), 401);
    assert_eq!(
        s.get("/readyz", Some("read")),
        (200, serde_json::json!({"ready": true}))
    );
    assert_eq!(s.get("/v1/models", Some("admin")).0, 200, "admin may read");
}

#[test]
fn an_upload_lands_once_and_a_resend_is_answered_with_the_first_result() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t);
    let bytes = recording(tmp.path(), "up1", 2);
    let (code, first) = s.post("/v1/datasets/demo/recordings", Some("ingest"), &bytes);
    assert_eq!(code, 200, "{first}");
    assert_eq!(
        (first["status"].as_str(), first["version"].as_u64()),
        (Some("ingested"), Some(1))
    );
    assert_eq!(first["episodes_added"], 2);
    let (code, again) = s.post("/v1/datasets/demo/recordings", Some("ingest"), &bytes);
    assert_eq!(code, 200);
    assert_eq!(again["replayed"], true);
    assert_eq!(
        (again["version"].clone(), again["sha256"].clone()),
        (first["version"].clone(), first["sha256"].clone())
    );
    let (_, info) = s.get("/v1/datasets/demo", Some("read"));
    assert_eq!(
        (info["total_episodes"].as_u64(), info["version"].as_u64()),
        (Some(2), Some(1))
    );
    let (_, versions) = s.get("/v1/datasets/demo/versions", Some("read"));
    assert_eq!(
        versions.as_array().unwrap().len(),
        2,
        "version 0 (create) and 1"
    );
    // What the CLI sees is what the service wrote.
    let out = Command::new(COLLAB_DATA)
        .args(["info", "--json"])
        .arg(s.dir.join("datasets/demo"))
        .output()
        .unwrap();
    let cli: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(cli["total_frames"], info["total_frames"]);
    let metrics = s.get("/metrics", Some("read")).1;
    assert!(
        metrics
            .as_str()
            .unwrap()
            .contains("collab_ingested_episodes_total 2"),
        "{metrics}"
    );

    // A damaged recording is rejected with where it is wrong, and quarantined.
    let mut bad = recording(tmp.path(), "up2", 1);
    bad[1] ^= 0xff; // the MCAP magic
    let (code, rej) = s.post("/v1/datasets/demo/recordings", Some("ingest"), &bad);
    assert_eq!(code, 422, "{rej}");
    assert_eq!(rej["status"], "rejected");
    assert!(
        rej["recording"]["error"]
            .as_str()
            .unwrap()
            .contains(".mcap"),
        "{rej}"
    );
    assert_eq!(
        s.get("/v1/datasets/demo", Some("read")).1["total_episodes"],
        2
    );
}

#[test]
fn an_oversized_upload_is_refused_without_touching_the_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| {
        t.replace("max_upload_bytes = 1073741824", "max_upload_bytes = 1000")
    });
    let bytes = recording(tmp.path(), "big", 3);
    assert!(bytes.len() > 1000);
    let (code, body) = s.post("/v1/datasets/demo/recordings", Some("ingest"), &bytes);
    assert_eq!(code, 413, "{body}");
    assert_eq!(body["error"]["code"], "too_large");
    assert!(!s.dir.join("datasets/demo").exists() && !s.dir.join("datasets/demo.collab").exists());
    let left: Vec<_> = std::fs::read_dir(s.dir.join("uploads/demo"))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().unwrap().is_file())
        .collect();
    assert!(left.is_empty(), "no partial upload left behind");
}

#[test]
fn concurrent_clients_each_land_exactly_once() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t);
    let (clients, each) = (8usize, 20usize);
    let bodies: Vec<Vec<Vec<u8>>> = (0..clients)
        .map(|c| {
            (0..each)
                .map(|k| recording(tmp.path(), &format!("c{c}-r{k}"), 1))
                .collect()
        })
        .collect();
    std::thread::scope(|sc| {
        for mine in &bodies {
            let s = &s;
            sc.spawn(move || {
                for b in mine {
                    let (code, v) = s.post("/v1/datasets/busy/recordings", Some("ingest"), b);
                    assert_eq!(code, 200, "{v}");
                    assert_eq!(v["episodes_added"], 1);
                }
            });
        }
    });
    let (_, info) = s.get("/v1/datasets/busy", Some("read"));
    assert_eq!(
        info["total_episodes"].as_u64(),
        Some((clients * each) as u64)
    );
    let out = Command::new(COLLAB_DATA)
        .args(["episodes", "--json"])
        .arg(s.dir.join("datasets/busy"))
        .output()
        .unwrap();
    let eps: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    let uids: std::collections::BTreeSet<String> = eps
        .iter()
        .map(|e| e["episode_uid"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(uids.len(), clients * each, "each upload once");
}

#[test]
fn deployments_ask_for_the_production_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t);
    let ck = tmp.path().join("ck");
    std::fs::create_dir_all(&ck).unwrap();
    std::fs::write(ck.join("model.safetensors"), b"weights").unwrap();
    std::fs::write(ck.join("config.json"), r#"{"policy": "vla-flow"}"#).unwrap();
    std::fs::write(
        ck.join("lineage.json"),
        r#"{"model": "vla-flow", "selection": {}}"#,
    )
    .unwrap();
    let out = Command::new(COLLAB_DATA)
        .args(["registry", "--registry"])
        .arg(s.dir.join("registry"))
        .args(["register", "m", "--json", "--checkpoint"])
        .arg(&ck)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (code, body) = s.get("/v1/models/m@production", Some("read"));
    assert_eq!(code, 404, "{body}");
    assert!(body["error"]["message"]
        .as_str()
        .unwrap()
        .contains("no alias \"production\""));
    let (code, p) = s.post(
        "/v1/models/m@1/promote",
        Some("admin"),
        br#"{"alias": "production", "force": true, "reason": "bootstrap"}"#,
    );
    assert_eq!(code, 200, "{p}");
    assert_eq!(p["event"]["kind"], "force");
    let (code, r) = s.get("/v1/models/m@production", Some("read"));
    assert_eq!(code, 200, "{r}");
    assert_eq!(
        (r["version"].as_i64(), r["policy"].as_str()),
        (Some(1), Some("vla-flow"))
    );
    assert_eq!(r["sha256"].as_str().unwrap().len(), 64);
    assert!(r["uri"].as_str().unwrap().starts_with("file://"));
    let (_, h) = s.get("/v1/models/m/history", Some("read"));
    assert_eq!(h[0]["why"], "bootstrap");
    assert_eq!(
        h[0]["who"], "token admin",
        "the audit log names the token, not the body"
    );
    let (code, _) = s.post(
        "/v1/models/m/rollback",
        Some("admin"),
        br#"{"alias": "production"}"#,
    );
    assert_eq!(code, 409, "no previous holder");
}

/// A body that sends its first half, then waits for a go-ahead before the rest.
struct Gated {
    data: Vec<u8>,
    pos: usize,
    gate: Option<std::sync::mpsc::Receiver<()>>,
}

impl std::io::Read for Gated {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let half = self.data.len() / 2;
        if self.pos >= half {
            if let Some(g) = self.gate.take() {
                let _ = g.recv();
            }
        }
        let end = if self.gate.is_some() {
            half
        } else {
            self.data.len()
        };
        let n = buf.len().min(end - self.pos);
        buf[..n].copy_from_slice(&self.data[self.pos..self.pos + n]);
        self.pos += n;
        Ok(n)
    }
}

#[test]
fn sigterm_mid_upload_finishes_the_upload_then_exits_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = start(tmp.path(), |t| t);
    let bytes = recording(tmp.path(), "term", 3);
    let (go, gate) = std::sync::mpsc::channel();
    let url = format!("{}/v1/datasets/demo/recordings", s.base);
    let token = s.token("ingest");
    let body = Gated {
        data: bytes.clone(),
        pos: 0,
        gate: Some(gate),
    };
    let upload = std::thread::spawn(move || {
        let mut resp = agent()
            .post(url)
            .header("Authorization", token)
            .header("Content-Length", bytes.len().to_string())
            .send(ureq::SendBody::from_owned_reader(body))
            .unwrap();
        (
            resp.status().as_u16(),
            resp.body_mut().read_json::<Value>().unwrap(),
        )
    });
    // Wait (bounded) until the server is receiving the body, then ask it to stop.
    wait_receiving(&s.dir.join("uploads/demo"));
    let pid = s.child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    go.send(()).unwrap();
    let (code, v) = upload.join().unwrap();
    assert_eq!(code, 200, "the upload in flight finished: {v}");
    assert_eq!(v["episodes_added"], 3);
    let status = s.child.wait().unwrap();
    assert!(status.success(), "exit 0 after SIGTERM, got {status}");
    let out = Command::new(COLLAB_DATA)
        .args(["info", "--json"])
        .arg(s.dir.join("datasets/demo"))
        .output()
        .unwrap();
    let info: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["total_episodes"], 3);
}

/// Waits (bounded) until the server is receiving an upload's body into `uploads`.
fn wait_receiving(uploads: &Path) {
    let t0 = std::time::Instant::now();
    let receiving = || {
        std::fs::read_dir(uploads)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| {
                e.file_name().to_string_lossy().starts_with(".incoming")
                    && e.metadata().map(|m| m.len() > 0).unwrap_or(false)
            })
    };
    while !receiving() {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(30),
            "the upload never started"
        );
        std::thread::yield_now();
    }
}

/// The dataset's episode count and `collab-data verify`'s verdict.
fn episodes_and_verify(dataset: &Path) -> (u64, bool) {
    let out = Command::new(COLLAB_DATA)
        .args(["info", "--json"])
        .arg(dataset)
        .env_remove("COLLAB_FAULT")
        .output()
        .unwrap();
    let info: Value = serde_json::from_slice(&out.stdout).unwrap();
    let verify = Command::new(COLLAB_DATA)
        .arg("verify")
        .arg(dataset)
        .env_remove("COLLAB_FAULT")
        .output()
        .unwrap();
    (
        info["total_episodes"].as_u64().unwrap(),
        verify.status.success(),
    )
}

#[test]
fn kill_9_mid_body_or_mid_commit_then_resend_lands_every_episode_once() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = start(tmp.path(), |t| t);
    let tokens = s.tokens.clone();
    let first = recording(tmp.path(), "k1", 3);
    assert_eq!(
        s.post("/v1/datasets/demo/recordings", Some("ingest"), &first)
            .0,
        200
    );

    // 1. Killed while the body streams in: nothing of it reaches the dataset, and the next
    //    service removes the half-received file.
    let second = recording(tmp.path(), "k2", 2);
    let (_go, gate) = std::sync::mpsc::channel::<()>();
    let url = format!("{}/v1/datasets/demo/recordings", s.base);
    let token = s.token("ingest");
    let body = Gated {
        data: second.clone(),
        pos: 0,
        gate: Some(gate),
    };
    let len = second.len().to_string();
    let client = std::thread::spawn(move || {
        agent()
            .post(url)
            .header("Authorization", token)
            .header("Content-Length", len)
            .send(ureq::SendBody::from_owned_reader(body))
            .is_err()
    });
    let uploads = s.dir.join("uploads/demo");
    wait_receiving(&uploads);
    s.child.kill().unwrap(); // SIGKILL
    s.child.wait().unwrap();
    drop(_go);
    assert!(
        client.join().unwrap(),
        "the client sees the connection drop"
    );
    assert_eq!(episodes_and_verify(&s.dir.join("datasets/demo")), (3, true));

    // 2. Killed inside the commit of an upload (the process aborts right after the log entry
    //    is written, before the live tree switches: what kill -9 there leaves).
    let mut s = serve(
        tmp.path(),
        tokens.clone(),
        &[("COLLAB_FAULT", "after-commit")],
    );
    let leftovers: Vec<_> = std::fs::read_dir(&uploads)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".incoming"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "the dead service's half upload is removed"
    );
    let url = format!("{}/v1/datasets/demo/recordings", s.base);
    let died = agent()
        .post(&url)
        .header("Authorization", s.token("ingest"))
        .send(&second[..]);
    assert!(died.is_err(), "the server died mid-commit: {died:?}");
    let st = s.child.wait().unwrap();
    assert!(!st.success(), "aborted at the kill point: {st}");

    // 3. A fresh service; the client re-sends both recordings.
    let s = serve(tmp.path(), tokens, &[]);
    for (bytes, want_total) in [(&second, 5), (&first, 5)] {
        let (code, v) = s.post("/v1/datasets/demo/recordings", Some("ingest"), bytes);
        assert_eq!(code, 200, "{v}");
        assert_eq!(
            v["episodes_added"].as_u64().unwrap() + v["episodes_skipped"].as_u64().unwrap(),
            if bytes.len() == second.len() { 2 } else { 3 },
            "{v}"
        );
        assert_eq!(
            episodes_and_verify(&s.dir.join("datasets/demo")),
            (want_total, true)
        );
    }
}

#[test]
fn a_second_service_on_the_same_data_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let _s = start(tmp.path(), |t| t);
    let out = Command::new(COLLABD)
        .args(["serve", "--listen", "127.0.0.1:0", "--config"])
        .arg(tmp.path().join("collabd.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("collabd.lock") && err.contains("another collabd"),
        "{err}"
    );
}

#[test]
fn the_status_page_takes_a_read_token_once_and_then_its_cookie() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t);
    let no_redirects = || -> ureq::Agent {
        ureq::Agent::config_builder()
            .http_status_as_error(false)
            .max_redirects(0)
            .build()
            .into()
    };
    assert_eq!(s.get("/", None).0, 401);
    let read = s.tokens["read"].as_str().unwrap();
    let resp = no_redirects()
        .get(format!("{}/?token={read}", s.base))
        .call()
        .unwrap();
    assert_eq!(resp.status().as_u16(), 303);
    assert_eq!(resp.headers()["location"], "/");
    let cookie = resp.headers()["set-cookie"].to_str().unwrap().to_string();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains(read),
        "{cookie}"
    );
    let pair = cookie.split(';').next().unwrap().to_string();
    let mut page = no_redirects()
        .get(format!("{}/", s.base))
        .header("Cookie", &pair)
        .call()
        .unwrap();
    assert_eq!(page.status().as_u16(), 200);
    assert!(page.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/html"));
    let html = page.body_mut().read_to_string().unwrap();
    assert!(
        html.starts_with("<!DOCTYPE html>") || html.starts_with("<!doctype html>"),
        "{}",
        &html[..80]
    );
    // The cookie opens the page only, never the API; a wrong token in it is refused.
    let api = no_redirects()
        .get(format!("{}/v1/models", s.base))
        .header("Cookie", &pair)
        .call()
        .unwrap();
    assert_eq!(api.status().as_u16(), 401);
    let bad = no_redirects()
        .get(format!("{}/?token=nope", s.base))
        .call()
        .unwrap();
    assert_eq!(bad.status().as_u16(), 401);
    assert_eq!(s.get("/", Some("read")).0, 200, "a bearer header works too");
}

#[test]
fn the_inbox_ingests_dropped_recordings_and_quarantines_bad_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| t.replace("poll_s = 2.0", "poll_s = 0.1"));
    let inbox = s.dir.join("inbox/demo");
    std::fs::create_dir_all(&inbox).unwrap();
    let good = recording(tmp.path(), "inbox-good", 2);
    // Written whole elsewhere, then renamed in (what the docs ask of writers); a `.part`
    // file being written is left alone.
    std::fs::write(tmp.path().join("a.tmp"), &good).unwrap();
    std::fs::write(inbox.join("b.mcap.part"), &good[..good.len() / 2]).unwrap();
    std::fs::rename(tmp.path().join("a.tmp"), inbox.join("a.mcap")).unwrap();
    std::fs::write(inbox.join("c.mcap"), b"not an mcap file").unwrap();
    let t0 = std::time::Instant::now();
    let done =
        || s.dir.join("inbox/demo/processed/a.mcap").exists() && !inbox.join("c.mcap").exists();
    while !done() {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(60),
            "the inbox was not processed"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(
        inbox.join("b.mcap.part").exists(),
        "partial files are ignored"
    );
    let (episodes, verified) = episodes_and_verify(&s.dir.join("datasets/demo"));
    assert_eq!((episodes, verified), (2, true));
    let q = Command::new(COLLAB_DATA)
        .args(["quarantine", "ls", "--json"])
        .arg(s.dir.join("datasets/demo"))
        .output()
        .unwrap();
    let listed = String::from_utf8_lossy(&q.stdout);
    assert!(
        listed.contains("c.mcap"),
        "the bad file is in the quarantine: {listed}"
    );
    let (_, m) = s.get("/metrics", Some("read"));
    let text = m.as_str().unwrap();
    assert!(text.contains("collab_ingested_episodes_total 2"), "{text}");
}

#[test]
fn the_maintenance_pass_compacts_and_packs_what_uploads_leave_and_every_episode_stays() {
    let tmp = tempfile::tempdir().unwrap();
    let s = start(tmp.path(), |t| {
        t.replace("poll_s = 2.0", "poll_s = 0.05")
            .replace("compact_every = 100", "compact_every = 4")
            .replace("gc_grace_s = 3600", "gc_grace_s = 0")
    });
    let uploads: Vec<Vec<u8>> = (0..14)
        .map(|i| recording(tmp.path(), &format!("m{i}"), 1))
        .collect();
    let dataset = s.dir.join("datasets/demo");
    let log_dir = s.dir.join("datasets/demo.collab/_collab/log");
    let compactions = || {
        let (_, m) = s.get("/metrics", Some("read"));
        m.as_str()
            .unwrap()
            .lines()
            .find(|l| l.starts_with("collab_compactions_total{dataset=\"demo\"}"))
            .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
            .unwrap_or(0)
    };
    let segment = || {
        std::fs::read_dir(&log_dir).unwrap().flatten().any(|e| {
            e.file_name()
                .to_string_lossy()
                .ends_with(".segment.jsonl.zst")
        })
    };
    let wait_for = |what: &str, done: &dyn Fn() -> bool| {
        let t0 = std::time::Instant::now();
        while !done() {
            assert!(t0.elapsed() < std::time::Duration::from_secs(60), "{what}");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    };
    // Four commits since the last compaction make the next pass compact: after each four
    // uploads, wait for it (versions 1-4 appends, 5 compact, 6-9, 10 compact = a checkpoint,
    // which the gc after it packs the log up to, 11-14, 15 compact).
    for (i, body) in uploads.iter().enumerate() {
        let (code, v) = s.post("/v1/datasets/demo/recordings", Some("ingest"), body);
        assert_eq!(code, 200, "{v}");
        if i % 4 == 3 {
            let want = (i as u64 + 1) / 4;
            wait_for(&format!("compaction {want}"), &|| compactions() >= want);
        }
    }
    wait_for("a packed log", &segment);
    // A re-send after the compactions is still answered with its first result.
    let (code, again) = s.post("/v1/datasets/demo/recordings", Some("ingest"), &uploads[0]);
    assert_eq!(
        (code, again["replayed"].as_bool()),
        (200, Some(true)),
        "{again}"
    );
    let (episodes, verified) = episodes_and_verify(&dataset);
    assert_eq!((episodes, verified), (14, true));
    // The live folder holds merged files, not one per upload; the log reads through the
    // segment (`collab-data log` names every version, compactions among them).
    let data_files = walk_parquet(&dataset.join("data"));
    assert!(data_files < 8, "{data_files} data files after compaction");
    let out = Command::new(COLLAB_DATA)
        .args(["log", "--json"])
        .arg(&dataset)
        .output()
        .unwrap();
    let log: Value = serde_json::from_slice(&out.stdout).unwrap();
    let ops: Vec<&str> = log
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["operation"].as_str().unwrap())
        .collect();
    assert_eq!(
        ops.iter().filter(|o| **o == "append").count(),
        14,
        "{ops:?}"
    );
    assert!(
        ops.iter().filter(|o| **o == "compact").count() >= 3,
        "{ops:?}"
    );
}

fn walk_parquet(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() {
                        walk_parquet(&p)
                    } else {
                        usize::from(p.extension().is_some_and(|x| x == "parquet"))
                    }
                })
                .sum()
        })
        .unwrap_or(0)
}
