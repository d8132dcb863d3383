//! `collabd` as a client meets it: a real server on loopback, real HTTP, real recordings
//! ingested into real datasets, the registry behind the deployment query.

#[path = "support/recordings.rs"]
mod recordings;

/// The private PostgreSQL server of the registry's tests (one harness for both crates).
#[path = "../registry/tests/common/postgres.rs"]
mod pg;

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
        .stderr(service_log(dir));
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

/// `collabd.log` in the service's folder (appended across restarts): what a failed
/// scheduler test shows.
fn service_log(dir: &Path) -> Stdio {
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join("collabd.log"))
        .map_or_else(|_| Stdio::null(), Stdio::from)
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
    let cli = collab_data_json(&["info", "--json"], &s.dir.join("datasets/demo"));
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
    let info = collab_data_json(&["info", "--json"], &s.dir.join("datasets/demo"));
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

/// `collab-data ARGS... DATASET`'s JSON output.
fn collab_data_json(args: &[&str], dataset: &Path) -> Value {
    let out = Command::new(COLLAB_DATA)
        .args(args)
        .arg(dataset)
        .env_remove("COLLAB_FAULT")
        .output()
        .unwrap();
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{args:?}: {e}: {}", String::from_utf8_lossy(&out.stderr)))
}

/// Polls `done` (what the service does in the background) for up to a minute.
fn wait_for(what: &str, done: impl Fn() -> bool) {
    let t0 = std::time::Instant::now();
    while !done() {
        assert!(t0.elapsed() < std::time::Duration::from_secs(60), "{what}");
        std::thread::sleep(std::time::Duration::from_millis(20));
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

/// A foreign MCAP as another tool writes one: JSON channels, no schema; `steps` commands at
/// 10 Hz and joint readings at 20 Hz.
fn json_recording(steps: u64) -> Vec<u8> {
    let mut w = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let none = std::collections::BTreeMap::new();
    let joints = w.add_channel(0, "/joints", "json", &none).unwrap();
    let cmd = w.add_channel(0, "/cmd", "json", &none).unwrap();
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, v: Value| {
        seq += 1;
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: seq,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, v.to_string().as_bytes())
            .unwrap();
    };
    for k in 0..steps * 2 {
        let t = 1_000_000_000 + k * 50_000_000;
        put(&mut w, joints, t, serde_json::json!({"q": [k, 2 * k]}));
        if k % 2 == 0 {
            put(&mut w, cmd, t, serde_json::json!({"v": k / 2}));
        }
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// A mapping of `json_recording`'s topics (state `/joints`, action `/cmd`), with `extra`
/// tables after its state.
fn arm_mapping(extra: &str) -> String {
    format!(
        "fps = 10\ntask = \"reach\"\n[[state]]\ntopic = \"/joints\"\nfield = \"q\"\n{extra}\
         [[action]]\ntopic = \"/cmd\"\nfield = \"v\"\n"
    )
}

#[test]
fn an_upload_with_a_mapping_is_imported_and_keeps_its_report() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("arm.toml"), arm_mapping("")).unwrap();
    let s = start(tmp.path(), |t| {
        format!("{t}\n[mappings]\narm = \"arm.toml\"\n")
    });
    let bytes = json_recording(8);
    let (code, v) = s.post(
        "/v1/datasets/arm/recordings?mapping=arm",
        Some("ingest"),
        &bytes,
    );
    assert_eq!(code, 200, "{v}");
    assert_eq!(
        (v["status"].as_str(), v["episodes_added"].as_u64()),
        (Some("ingested"), Some(1))
    );
    let report = &v["recording"]["import"];
    assert_eq!(
        (report["mapping"].as_str(), report["steps"].as_u64()),
        (Some("arm"), Some(8))
    );
    // Again: replayed; and the report is in the commit.
    let (_, again) = s.post(
        "/v1/datasets/arm/recordings?mapping=arm",
        Some("ingest"),
        &bytes,
    );
    assert_eq!(again["replayed"], true);
    let log = collab_data_json(&["log", "--json"], &s.dir.join("datasets/arm"));
    assert_eq!(log[0]["imports"][0]["steps"], 8, "{log}");
    // Without the mapping it is not a collab.v1 recording; an unknown mapping is a 400.
    let (code, plain) = s.post("/v1/datasets/arm/recordings", Some("ingest"), &bytes);
    assert_eq!(
        (code, plain["status"].as_str()),
        (422, Some("rejected")),
        "{plain}"
    );
    let (code, unknown) = s.post(
        "/v1/datasets/arm/recordings?mapping=nope",
        Some("ingest"),
        &bytes,
    );
    assert_eq!(
        (code, unknown["error"]["code"].as_str()),
        (400, Some("unknown_mapping")),
        "{unknown}"
    );
    assert_eq!(
        s.get("/v1/datasets/arm", Some("read")).1["total_episodes"],
        1
    );
}

#[test]
fn an_inbox_folder_named_for_a_mapping_imports_through_it() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("arm.toml"), arm_mapping("")).unwrap();
    // The same file through a mapping that wants a topic it lacks.
    let wrist = arm_mapping("[[state]]\ntopic = \"/wrist\"\nfield = \"q\"\n");
    std::fs::write(tmp.path().join("wrist.toml"), wrist).unwrap();
    let s = start(tmp.path(), |t| {
        format!(
            "{}\n[mappings]\narm = \"arm.toml\"\nwrist = \"wrist.toml\"\n",
            t.replace("poll_s = 2.0", "poll_s = 0.1")
        )
    });
    let inbox = s.dir.join("inbox/arm");
    let bytes = json_recording(8);
    for folder in ["arm", "wrist", "unmapped"] {
        std::fs::create_dir_all(inbox.join(folder)).unwrap();
        std::fs::write(tmp.path().join("x.tmp"), &bytes).unwrap();
        std::fs::rename(tmp.path().join("x.tmp"), inbox.join(folder).join("r.mcap")).unwrap();
    }
    wait_for("the mapped inbox folders were not processed", || {
        inbox.join("arm/processed/r.mcap").exists() && !inbox.join("wrist/r.mcap").exists()
    });
    let dataset = s.dir.join("datasets/arm");
    let log = collab_data_json(&["log", "--json"], &dataset);
    assert_eq!(
        (
            log[0]["imports"][0]["mapping"].as_str(),
            log[0]["imports"][0]["steps"].as_u64()
        ),
        (Some("arm"), Some(8)),
        "{log}"
    );
    let (episodes, verified) = episodes_and_verify(&dataset);
    assert_eq!((episodes, verified), (1, true));
    let listed = collab_data_json(&["quarantine", "ls", "--json"], &dataset).to_string();
    assert!(
        listed.contains("missing_topic") && listed.contains("/wrist"),
        "the file the wrist mapping does not fit is quarantined, naming the topic: {listed}"
    );
    assert!(
        inbox.join("unmapped/r.mcap").exists(),
        "a folder no mapping names is left alone"
    );
}

#[test]
fn a_mapping_name_the_inbox_cannot_use_is_refused_at_start() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::write(tmp.path().join("arm.toml"), arm_mapping("")).unwrap();
    let init = Command::new(COLLABD)
        .args(["init", "--json", "--dir"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert!(init.status.success());
    let cfg = tmp.path().join("collabd.toml");
    let base = std::fs::read_to_string(&cfg).unwrap();
    for (name, says) in [
        ("processed", "the name is taken"),
        ("a/b", "expected a name"),
    ] {
        std::fs::write(
            &cfg,
            format!("{base}\n[mappings]\n\"{name}\" = \"arm.toml\"\n"),
        )
        .unwrap();
        let out = Command::new(COLLABD)
            .args(["serve", "--listen", "127.0.0.1:0", "--config"])
            .arg(&cfg)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("[mappings]") && err.contains(says),
            "{name}: {err}"
        );
    }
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
    wait_for("the inbox was not processed", || {
        s.dir.join("inbox/demo/processed/a.mcap").exists() && !inbox.join("c.mcap").exists()
    });
    assert!(
        inbox.join("b.mcap.part").exists(),
        "partial files are ignored"
    );
    let (episodes, verified) = episodes_and_verify(&s.dir.join("datasets/demo"));
    assert_eq!((episodes, verified), (2, true));
    let listed = collab_data_json(
        &["quarantine", "ls", "--json"],
        &s.dir.join("datasets/demo"),
    )
    .to_string();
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
    // Four commits since the last compaction make the next pass compact: after each four
    // uploads, wait for it (versions 1-4 appends, 5 compact, 6-9, 10 compact = a checkpoint,
    // which the gc after it packs the log up to, 11-14, 15 compact).
    for (i, body) in uploads.iter().enumerate() {
        let (code, v) = s.post("/v1/datasets/demo/recordings", Some("ingest"), body);
        assert_eq!(code, 200, "{v}");
        if i % 4 == 3 {
            let want = (i as u64 + 1) / 4;
            wait_for(&format!("compaction {want}"), || compactions() >= want);
        }
    }
    wait_for("a packed log", segment);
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
    let log = collab_data_json(&["log", "--json"], &dataset);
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

// ---- the scheduler, on SQLite and on PostgreSQL ---------------------------------------------

/// A stand-in for `collab train` / `collab evaluate` that writes at once what collabd reads:
/// a checkpoint (weights `weights of <job>`, lineage naming the dataset version and the
/// `--init` parent) and `collab.evaluation.v1` results (a round-K candidate solves 2K of the
/// episodes, so each round's is better). Every start appends `CMD JOB OUT PID` to `calls`; a
/// job with a `hold-<job>` file in `flags` waits (bounded) for `go-<job>`.
const FAKE_COLLAB: &str = r#"#!/bin/sh
calls='@CALLS@'
flags='@FLAGS@'
cmd=$1; shift
out= init= dataset= policy= per_task=1 seed_set= mode=policy suite=MT10 tasks=
while [ $# -gt 0 ]; do
  case $1 in
    --out) out=$2; shift 2 ;;
    --init) init=$2; shift 2 ;;
    --dataset) dataset=$2; shift 2 ;;
    --policy) policy=${2#ckpt:}; shift 2 ;;
    --episodes-per-task) per_task=$2; shift 2 ;;
    --seed-set) seed_set=$2; shift 2 ;;
    --mode) mode=$2; shift 2 ;;
    --suite) suite=$2; shift 2 ;;
    --tasks) tasks=$2; shift 2 ;;
    *) shift ;;
  esac
done
id=$(basename "$(dirname "$out")")
echo "$cmd $id $out $$" >> "$calls"
if [ -e "$flags/hold-$id" ]; then
  echo '{"event": "progress", "fraction": 0.5}'
  n=0
  while [ ! -e "$flags/go-$id" ]; do
    n=$((n + 1))
    if [ "$n" -gt 1200 ]; then exit 3; fi
    sleep 0.05
  done
fi
sha() { sha256sum "$1" | cut -d' ' -f1; }
case $cmd in
train)
  ck=$out/checkpoint
  mkdir -p "$ck"
  printf 'weights of %s' "$id" > "$ck/model.safetensors"
  echo '{"policy": "fake"}' > "$ck/config.json"
  parent=null
  if [ -n "$init" ]; then
    parent="{\"path\": \"$init\", \"sha256\": \"$(sha "$init/model.safetensors")\"}"
  fi
  printf '{"format": "collab.lineage.v1", "model": "fake", "steps": 1, "dataset": {"dir": "%s", "version": %s}, "parent": %s, "config": {}, "selection": {}}\n' \
    "${dataset%@*}" "${dataset##*@}" "$parent" > "$ck/lineage.json"
  ;;
evaluate)
  round=$(sed -n 's/.*-r\([0-9]*\)-train$/\1/p' "$policy/model.safetensors")
  eps= i=0
  while [ "$i" -lt "$per_task" ]; do
    ok=false
    if [ "$i" -lt $((2 * round)) ]; then ok=true; fi
    eps="$eps${eps:+, }{\"task\": \"$tasks\", \"variant\": $i, \"seed\": $((1000 + i)), \"success\": $ok, \"steps\": 10, \"expert_steps\": 0}"
    i=$((i + 1))
  done
  printf '{"schema": "collab.evaluation.v1", "config": {"suite": "%s", "tasks": ["%s"], "seed_set": "%s", "mode": "%s", "episodes_per_task": %s, "expert": null, "checkpoint": {"path": "%s", "model_sha256": "%s"}}, "summary": {}, "episodes": [%s]}\n' \
    "$suite" "$tasks" "$seed_set" "$mode" "$per_task" "$policy" "$(sha "$policy/model.safetensors")" "$eps" > "$out"
  ;;
*) echo "fake collab: no command $cmd" >&2; exit 2 ;;
esac
"#;

/// Writes the fake `collab` into `dir` (its calls log and flag files there too).
fn fake_collab(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let script = dir.join("fake-collab.sh");
    let text = FAKE_COLLAB
        .replace("@CALLS@", dir.join("calls.log").to_str().unwrap())
        .replace("@FLAGS@", dir.to_str().unwrap());
    std::fs::write(&script, text).unwrap();
    script
}

/// One start of a fake job, as its calls log line says.
#[derive(Debug, Clone)]
struct Call {
    cmd: String,
    job: String,
    out: String,
    pid: i32,
}

fn calls(fake_dir: &Path) -> Vec<Call> {
    std::fs::read_to_string(fake_dir.join("calls.log"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(' ').collect();
            Call {
                cmd: f[0].into(),
                job: f[1].into(),
                out: f[2].into(),
                pid: f[3].parse().unwrap(),
            }
        })
        .collect()
}

fn starts(fake_dir: &Path, job: &str) -> Vec<Call> {
    calls(fake_dir)
        .into_iter()
        .filter(|c| c.job == job)
        .collect()
}

/// Where the scheduler's config differs from `collabd init`'s: the fake `collab`, fast polls,
/// one model on `dataset` (a name under `datasets/`, or an absolute path), gate rules every
/// better candidate passes, and `[registry]` (`database`, shared `dir`, `lease_s`).
struct Sched<'a> {
    fake: &'a Path,
    dataset: &'a str,
    database: Option<&'a str>,
    registry_dir: Option<&'a Path>,
    lease_s: f64,
}

impl Sched<'_> {
    fn edit(&self, dir: &Path, text: String) -> String {
        std::fs::write(
            dir.join("gate.toml"),
            "min_episodes = 4\nalpha = 1.0\nmin_mean_gain = 0.0\n",
        )
        .unwrap();
        let mut t = text
            .replace(
                "collab = [\"collab\"]",
                &format!(
                    "collab = [\"/bin/sh\", {:?}]",
                    self.fake.display().to_string()
                ),
            )
            .replace("poll_s = 2.0", "poll_s = 0.1");
        assert!(t.contains("/bin/sh") && t.contains("poll_s = 0.1"), "{t}");
        t.push_str(&format!(
            r#"
[[models]]
name = "m"
dataset = {:?}
rules = "gate.toml"
[models.buffer]
expert_frames = 2
expert_episodes = 2
[models.train]
retries = 0
backoff_s = 0.0
[models.evaluate]
tasks = ["reach-v3"]
episodes_per_task = 4
retries = 0
backoff_s = 0.0

[registry]
lease_s = {:?}
"#,
            self.dataset, self.lease_s
        ));
        if let Some(db) = self.database {
            t.push_str(&format!("database = {db:?}\n"));
        }
        if let Some(d) = self.registry_dir {
            t.push_str(&format!("dir = {:?}\n", d.display().to_string()));
        }
        t
    }
}

/// Polls `done` until it holds (every 20 ms, at most `secs`); the service logs on failure.
fn wait_until(what: &str, secs: u64, logs: &[&Path], mut done: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !done() {
        if t0.elapsed() > std::time::Duration::from_secs(secs) {
            let tails: Vec<String> = logs
                .iter()
                .map(|d| {
                    let log = std::fs::read_to_string(d.join("collabd.log")).unwrap_or_default();
                    let tail: Vec<&str> = log.lines().rev().take(30).collect();
                    format!(
                        "{}:\n{}",
                        d.display(),
                        tail.into_iter().rev().collect::<Vec<_>>().join("\n")
                    )
                })
                .collect();
            panic!("timed out waiting for {what}\n{}", tails.join("\n"));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

impl Server {
    fn scheduler_state(&self) -> Value {
        let (code, v) = self.get("/v1/scheduler/m", Some("read"));
        assert_eq!(code, 200, "{v}");
        v["state"].clone()
    }

    /// Rounds completed, once the state is back to collecting (it saves `promoted` /
    /// `rejected` first, then `collecting`).
    fn rounds(&self) -> u64 {
        let st = self.scheduler_state();
        match st["phase"].as_str() {
            Some("collecting") => st["rounds"].as_u64().unwrap_or(0),
            _ => st["rounds"].as_u64().unwrap_or(1).saturating_sub(1),
        }
    }

    fn jobs(&self) -> Vec<(String, String)> {
        let (code, v) = self.get("/v1/jobs?model=m", Some("read"));
        assert_eq!(code, 200, "{v}");
        let mut out: Vec<(String, String)> = v
            .as_array()
            .unwrap()
            .iter()
            .map(|j| {
                (
                    j["id"].as_str().unwrap().into(),
                    j["state"].as_str().unwrap().into(),
                )
            })
            .collect();
        out.sort();
        out
    }

    /// `(kind, from, to)` of every audit entry of `m`.
    fn moves(&self) -> Vec<(String, Option<i64>, i64)> {
        let (code, h) = self.get("/v1/models/m/history", Some("read"));
        assert_eq!(code, 200, "{h}");
        h.as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["kind"].as_str().unwrap().into(),
                    e["from"].as_i64(),
                    e["to"].as_i64().unwrap(),
                )
            })
            .collect()
    }

    fn versions(&self) -> Vec<Value> {
        let (code, m) = self.get("/v1/models/m", Some("read"));
        assert_eq!(code, 200, "{m}");
        m["versions"].as_array().unwrap().clone()
    }

    fn upload(&self, dataset: &str, bytes: &[u8]) {
        let (code, v) = self.post(
            &format!("/v1/datasets/{dataset}/recordings"),
            Some("ingest"),
            bytes,
        );
        assert_eq!(code, 200, "{v}");
    }
}

fn process_gone(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        // A zombie waiting for whoever adopted it is dead too.
        Ok(stat) => stat
            .rsplit(')')
            .next()
            .is_some_and(|r| r.trim_start().starts_with('Z')),
    }
}

/// Two rounds on one service: round 1 trains from scratch and promotes v1; round 2's
/// training is killed with the service (kill -9) and resumed by the next one, then v2 is
/// evaluated (v1's evaluation reused) and promoted. Each step happened once.
fn scheduler_round_and_resume(pg: Option<(&pg::PgServer, String)>) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("svc");
    let fakes = tmp.path().join("fake");
    let fake = fake_collab(&fakes);
    let db = pg.as_ref().map(|(_, url)| url.clone());
    let sched = Sched {
        fake: &fake,
        dataset: "mt",
        database: db.as_deref(),
        registry_dir: None,
        lease_s: 30.0,
    };
    let mut s = start(&dir, |t| sched.edit(&dir, t));
    let logs = [dir.as_path()];

    // Round 1: two expert frames in two episodes fill the buffer.
    s.upload("mt", &recording(tmp.path(), "round1", 2));
    wait_until("round 1", 60, &logs, || s.rounds() >= 1);
    let st = s.scheduler_state();
    // Promoted, and at once collecting again (from the version it trained on).
    assert_eq!(
        (st["phase"].as_str(), st["since_version"].as_u64()),
        (Some("collecting"), Some(1)),
        "{st}"
    );
    assert_eq!(s.moves(), [("promote".to_string(), None, 1)]);
    let d = s
        .get(&format!("/v1/decisions/{}", st["decision"]), Some("read"))
        .1;
    assert_eq!(
        (d["outcome"].as_str(), d["candidate"].as_i64()),
        (Some("pass"), Some(1)),
        "{d}"
    );
    assert_eq!(
        s.jobs(),
        [
            ("m-r1-eval-v1".into(), "succeeded".into()),
            ("m-r1-train".into(), "succeeded".into())
        ]
    );
    let r1: Vec<String> = calls(&fakes)
        .into_iter()
        .map(|c| format!("{} {}", c.cmd, c.job))
        .collect();
    assert_eq!(
        r1,
        ["train m-r1-train", "evaluate m-r1-eval-v1"],
        "each job once"
    );

    // Round 2: its training holds; the service is killed while it runs.
    std::fs::write(fakes.join("hold-m-r2-train"), b"").unwrap();
    s.upload("mt", &recording(tmp.path(), "round2", 2));
    wait_until("round 2's training to start", 60, &logs, || {
        !starts(&fakes, "m-r2-train").is_empty()
    });
    let first = starts(&fakes, "m-r2-train")[0].clone();
    s.child.kill().unwrap();
    s.child.wait().unwrap();
    assert!(
        !process_gone(first.pid),
        "the job outlives a killed service"
    );
    let s = serve(&dir, s.tokens.clone(), &[]);
    wait_until(
        "the restarted service to run the training again",
        60,
        &logs,
        || starts(&fakes, "m-r2-train").len() == 2,
    );
    assert!(
        process_gone(first.pid),
        "the dead service's run was stopped first"
    );
    std::fs::write(fakes.join("go-m-r2-train"), b"").unwrap();
    wait_until("round 2", 60, &logs, || s.rounds() >= 2);

    let st = s.scheduler_state();
    assert_eq!(
        (st["phase"].as_str(), st["since_version"].as_u64()),
        (Some("collecting"), Some(2)),
        "{st}"
    );
    let d = s
        .get(&format!("/v1/decisions/{}", st["decision"]), Some("read"))
        .1;
    assert_eq!(
        (
            d["outcome"].as_str(),
            d["candidate"].as_i64(),
            d["incumbent"].as_i64()
        ),
        (Some("pass"), Some(2), Some(1)),
        "{d}"
    );
    assert_eq!(
        s.moves(),
        [
            ("promote".to_string(), None, 1),
            ("promote".to_string(), Some(1), 2)
        ]
    );
    let versions = s.versions();
    assert_eq!(versions.len(), 2, "one version per round");
    assert_eq!(
        versions[1]["parent"]["version"], 1,
        "v2 was fine-tuned from v1"
    );
    assert_eq!(versions[1]["dataset"]["version"], 2);
    assert_ne!(versions[0]["weights_sha256"], versions[1]["weights_sha256"]);
    assert_eq!(
        s.jobs(),
        [
            ("m-r1-eval-v1".into(), "succeeded".into()),
            ("m-r1-train".into(), "succeeded".into()),
            ("m-r2-eval-v2".into(), "succeeded".into()),
            ("m-r2-train".into(), "succeeded".into()),
        ],
        "v1's evaluation was reused: no m-r2-eval-v1"
    );
    assert_eq!(starts(&fakes, "m-r2-eval-v2").len(), 1);
    for v in [1, 2] {
        let (_, evs) = s.get(&format!("/v1/models/m@{v}/evaluations"), Some("read"));
        assert_eq!(evs.as_array().unwrap().len(), 1, "m@{v} evaluated once");
    }
    let (code, prod) = s.get("/v1/models/m@production", Some("read"));
    assert_eq!((code, prod["version"].as_i64()), (200, Some(2)), "{prod}");

    // The records are where the config says: PostgreSQL's tables, or SQLite's file.
    let sqlite_file = dir.join("registry/registry.db");
    match &pg {
        Some((server, url)) => {
            assert!(
                !sqlite_file.exists(),
                "no SQLite registry beside PostgreSQL"
            );
            assert_eq!(server.psql(url, "SELECT COUNT(*) FROM versions"), "2");
            assert_eq!(
                server.psql(
                    url,
                    "SELECT string_agg(kind, ',' ORDER BY seq) FROM alias_events"
                ),
                "promote,promote"
            );
            assert_eq!(
                server.psql(url, "SELECT revision > 5 FROM scheduler_states"),
                "t"
            );
        }
        None => assert!(sqlite_file.is_file()),
    }
}

#[test]
fn the_scheduler_runs_rounds_and_resumes_after_kill_9_on_sqlite() {
    scheduler_round_and_resume(None);
}

#[test]
fn the_scheduler_runs_rounds_and_resumes_after_kill_9_on_postgres() {
    let Some(server) = pg::PgServer::shared() else {
        return;
    };
    let url = server.database("collabd_rounds");
    scheduler_round_and_resume(Some((&server, url)));
}

/// Two services, each with its own data folder, share one PostgreSQL registry (and its
/// artifact folder) and schedule the same model on one dataset. Both see the buffer fill at
/// once; exactly one runs each job, registers each checkpoint and decides each gate. Then the
/// holder dies (kill -9) mid-training: after its lease the other takes the model over and
/// finishes the round, still once per step.
#[test]
fn two_services_sharing_postgres_run_each_step_once_and_take_over_a_dead_ones_model() {
    let Some(server) = pg::PgServer::shared() else {
        return;
    };
    let url = server.database("collabd_two_services");
    let tmp = tempfile::tempdir().unwrap();
    let fakes = tmp.path().join("fake");
    let fake = fake_collab(&fakes);
    let registry = tmp.path().join("shared-registry");
    let (a_dir, b_dir) = (tmp.path().join("a"), tmp.path().join("b"));
    // The dataset is A's (uploads go to A); both schedule it by its absolute path.
    let dataset = a_dir.join("datasets/mt");
    let dataset = dataset.to_str().unwrap();
    let sched = Sched {
        fake: &fake,
        dataset,
        database: Some(&url),
        registry_dir: Some(&registry),
        lease_s: 2.0,
    };
    let a = start(&a_dir, |t| sched.edit(&a_dir, t));
    let b = start(&b_dir, |t| sched.edit(&b_dir, t));
    let logs = [a_dir.as_path(), b_dir.as_path()];

    // Round 1: both services see the full buffer on their next pass.
    a.upload("mt", &recording(tmp.path(), "round1", 2));
    wait_until("round 1 (as B sees it)", 60, &logs, || b.rounds() >= 1);
    let who_ran = |job: &str| -> Vec<PathBuf> {
        starts(&fakes, job)
            .iter()
            .map(|c| {
                let out = Path::new(&c.out);
                let jobs = out.ancestors().find(|p| p.ends_with("jobs")).unwrap();
                std::fs::canonicalize(jobs.parent().unwrap()).unwrap()
            })
            .collect()
    };
    let trained = who_ran("m-r1-train");
    assert_eq!(trained.len(), 1, "one service trained: {:?}", calls(&fakes));
    assert_eq!(
        who_ran("m-r1-eval-v1"),
        trained,
        "the same service evaluated, once"
    );
    for s in [&a, &b] {
        assert_eq!(s.versions().len(), 1, "one version for the weights");
        assert_eq!(
            s.moves(),
            [("promote".to_string(), None, 1)],
            "one alias event"
        );
    }
    assert_eq!(server.psql(&url, "SELECT COUNT(*) FROM decisions"), "1");
    assert_eq!(
        server.psql(
            &url,
            "SELECT COUNT(DISTINCT weights_sha256) || '/' || COUNT(*) FROM versions"
        ),
        "1/1"
    );
    let owner = a.scheduler_state()["claim"]["owner"]
        .as_str()
        .unwrap()
        .to_string();
    let holder_dir = trained[0].clone();
    assert!(
        owner.ends_with(&format!(":{}", holder_dir.display())),
        "{owner} vs {holder_dir:?}"
    );

    // Round 2: the holder starts training and dies; the other takes over after the lease.
    let (a_dir, b_dir) = (
        std::fs::canonicalize(&a_dir).unwrap(),
        std::fs::canonicalize(&b_dir).unwrap(),
    );
    let (mut holder, other, other_dir) = if holder_dir == a_dir {
        (a, b, b_dir.clone())
    } else {
        (b, a, a_dir.clone())
    };
    std::fs::write(fakes.join("hold-m-r2-train"), b"").unwrap();
    let uploader = if other_dir == b_dir { &holder } else { &other };
    uploader.upload("mt", &recording(tmp.path(), "round2", 2));
    wait_until("the holder to start round 2's training", 60, &logs, || {
        !starts(&fakes, "m-r2-train").is_empty()
    });
    holder.child.kill().unwrap();
    holder.child.wait().unwrap();
    // A dead machine takes its jobs with it: stop the orphaned run as well.
    assert_eq!(who_ran("m-r2-train"), std::slice::from_ref(&holder_dir));
    let orphan = starts(&fakes, "m-r2-train")[0].pid;
    let _ = Command::new("kill")
        .args(["-9", &orphan.to_string()])
        .status();
    wait_until(
        "the other service to take the model over",
        60,
        &logs,
        || starts(&fakes, "m-r2-train").len() == 2,
    );
    std::fs::write(fakes.join("go-m-r2-train"), b"").unwrap();
    wait_until("round 2 on the other service", 60, &logs, || {
        other.rounds() >= 2
    });

    let st = other.scheduler_state();
    let new_owner = st["claim"]["owner"].as_str().unwrap();
    assert!(
        new_owner.ends_with(&format!(":{}", other_dir.display())),
        "{st}"
    );
    assert_eq!(
        who_ran("m-r2-train")[1],
        other_dir,
        "the taker ran it again"
    );
    assert_eq!(
        who_ran("m-r2-eval-v2"),
        std::slice::from_ref(&other_dir),
        "evaluated once, by the taker"
    );
    assert!(who_ran("m-r2-eval-v1").is_empty(), "v1's evaluation reused");
    assert_eq!(
        other.moves(),
        [
            ("promote".to_string(), None, 1),
            ("promote".to_string(), Some(1), 2)
        ]
    );
    let versions = other.versions();
    assert_eq!(versions.len(), 2, "one version per weights");
    assert_eq!(versions[1]["parent"]["version"], 1);
    assert_eq!(server.psql(&url, "SELECT COUNT(*) FROM decisions"), "2");
    assert_eq!(
        server.psql(
            &url,
            "SELECT COUNT(DISTINCT decision_id) || '/' || COUNT(*) FROM alias_events"
        ),
        "2/2",
        "one alias event per decision"
    );
    assert_eq!(
        server.psql(
            &url,
            "SELECT COUNT(DISTINCT weights_sha256) || '/' || COUNT(*) FROM versions"
        ),
        "2/2"
    );
    // The taker resolves what the dead service registered: the artifact folder is shared.
    let (code, prod) = other.get("/v1/models/m@production", Some("read"));
    assert_eq!((code, prod["version"].as_i64()), (200, Some(2)), "{prod}");
    let (code, v1) = other.get("/v1/models/m@1", Some("read"));
    assert_eq!(code, 200, "{v1}");
}
