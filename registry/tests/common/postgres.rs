//! A private PostgreSQL server for tests: `initdb` into a fresh temporary folder, `pg_ctl
//! start` on a free loopback port (127.0.0.1 only, its socket in that folder, trust auth),
//! one fresh database per test, `pg_ctl stop -m immediate` when the last user drops it.
//!
//! Shared by the registry's tests (`registry/tests/common/`) and the root crate's
//! (`tests/collabd.rs` includes this file with `#[path]`): std only, so either can use it.
//!
//! The server refuses to run as root; as root (CI) its commands run as the `postgres` user
//! (`runuser -u postgres --`, else `su postgres`), in a folder that user owns. Without
//! `initdb` (`/usr/lib/postgresql/*/bin`, `pg_config --bindir`, or `PATH`; or
//! `COLLAB_PG_BINDIR`) a test that needs it prints a "skipped" line and returns — unless `CI`
//! or `COLLAB_REQUIRE_POSTGRES` is set, where a missing server fails the test: CI installs
//! PostgreSQL (scripts/setup.sh) and must run these suites, never skip them.
#![allow(dead_code)]

use std::net::TcpListener;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Weak};

/// The superuser the server is initialised with (trust auth: no password).
pub const USER: &str = "collab";

pub struct PgServer {
    /// The temporary folder: `data/` (the cluster), `log`, the socket.
    root: PathBuf,
    bin: PathBuf,
    pub port: u16,
    /// Run the server's commands as the `postgres` user (we are root).
    as_postgres: bool,
    next_db: AtomicUsize,
}

static SHARED: Mutex<Weak<PgServer>> = Mutex::new(Weak::new());

fn required() -> bool {
    ["CI", "COLLAB_REQUIRE_POSTGRES"]
        .iter()
        .any(|k| std::env::var(k).is_ok_and(|v| !v.is_empty() && v != "0" && v != "false"))
}

/// The folder holding `initdb` and `pg_ctl`, if PostgreSQL is installed.
pub fn bindir() -> Option<PathBuf> {
    let has = |d: &Path| d.join("initdb").is_file() && d.join("pg_ctl").is_file();
    if let Some(d) = std::env::var_os("COLLAB_PG_BINDIR").map(PathBuf::from) {
        return has(&d).then_some(d);
    }
    let mut debian: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let v = e.file_name().to_str()?.parse::<u32>().ok()?;
            Some((v, e.path().join("bin")))
        })
        .filter(|(_, d)| has(d))
        .collect();
    debian.sort();
    if let Some((_, d)) = debian.pop() {
        return Some(d);
    }
    if let Ok(out) = Command::new("pg_config").arg("--bindir").output() {
        let d = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
        if out.status.success() && has(&d) {
            return Some(d);
        }
    }
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .unwrap_or_default()
        .into_iter()
        .find(|d| has(d))
}

fn am_root() -> bool {
    std::fs::metadata("/proc/self").is_ok_and(|m| m.uid() == 0)
}

fn id_of(flag: &str) -> u32 {
    let out = Command::new("id")
        .args([flag, "postgres"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "running as root, the tests need the `postgres` user to run the server: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap()
}

fn check(what: &str, out: Output) -> Output {
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

impl PgServer {
    /// The server the tests running now share (started by the first of them), or None (after
    /// printing why) when PostgreSQL is not installed and no CI requires it.
    pub fn shared() -> Option<Arc<PgServer>> {
        let mut slot = SHARED.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(s) = slot.upgrade() {
            return Some(s);
        }
        let Some(bin) = bindir() else {
            assert!(
                !required(),
                "PostgreSQL's initdb not found, and CI (or COLLAB_REQUIRE_POSTGRES) says the \
                 PostgreSQL suites must run: apt-get install postgresql (scripts/setup.sh does)"
            );
            eprintln!("skipped: PostgreSQL's initdb not found (apt-get install postgresql)");
            return None;
        };
        let s = Arc::new(PgServer::start(bin));
        *slot = Arc::downgrade(&s);
        Some(s)
    }

    fn start(bin: PathBuf) -> PgServer {
        let as_postgres = am_root();
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let root = std::env::temp_dir().join(format!("collab-pg-{}-{nanos:x}", std::process::id()));
        std::fs::create_dir(&root).unwrap();
        if as_postgres {
            std::os::unix::fs::chown(&root, Some(id_of("-u")), Some(id_of("-g"))).unwrap();
        }
        let mut server = PgServer {
            root,
            bin,
            port: 0,
            as_postgres,
            next_db: AtomicUsize::new(0),
        };
        let data = server.root.join("data");
        check(
            "initdb",
            server
                .command("initdb")
                .arg("-D")
                .arg(&data)
                .args([
                    "-U",
                    USER,
                    "-A",
                    "trust",
                    "-E",
                    "UTF8",
                    "--locale=C",
                    "--no-sync",
                ])
                .output()
                .unwrap(),
        );
        // A port that was free a moment ago may be taken by the time the server binds it:
        // try a few.
        let mut last = None;
        for _ in 0..5 {
            let port = free_port();
            let opts = format!(
                "-c listen_addresses=127.0.0.1 -p {port} -k {} -c fsync=off \
                 -c synchronous_commit=off -c full_page_writes=off -c max_connections=200",
                server.root.display()
            );
            let out = server
                .command("pg_ctl")
                .arg("-D")
                .arg(&data)
                .arg("-l")
                .arg(server.root.join("log"))
                .args(["-w", "-t", "60", "-o", &opts, "start"])
                .output()
                .unwrap();
            if out.status.success() {
                server.port = port;
                return server;
            }
            last = Some(out);
        }
        let log = std::fs::read_to_string(server.root.join("log")).unwrap_or_default();
        check("pg_ctl start", last.unwrap());
        panic!("pg_ctl start failed:\n{log}");
    }

    /// One of the server's programs, as the user that may run it (in the server's folder:
    /// that user may not be able to enter the caller's).
    fn command(&self, program: &str) -> Command {
        let mut c = self.command_as(program);
        c.current_dir(&self.root);
        c
    }

    fn command_as(&self, program: &str) -> Command {
        let exe = self.bin.join(program);
        if !self.as_postgres {
            return Command::new(exe);
        }
        if Path::new("/usr/sbin/runuser").exists() || Path::new("/sbin/runuser").exists() {
            let mut c = Command::new("runuser");
            c.args(["-u", "postgres", "--"]).arg(exe);
            c
        } else {
            // `su` takes one command line: the server's arguments here have no quotes.
            let mut c = Command::new("su");
            c.args(["postgres", "-s", "/bin/sh", "-c"]);
            c.arg(format!("exec {} \"$@\"", exe.display())).arg("pg");
            c
        }
    }

    /// `postgres://collab@127.0.0.1:PORT/DB`.
    pub fn url(&self, db: &str) -> String {
        format!("postgres://{USER}@127.0.0.1:{}/{db}", self.port)
    }

    /// A fresh, empty database (named after `hint`), as a URL.
    pub fn database(&self, hint: &str) -> String {
        let n = self.next_db.fetch_add(1, Ordering::Relaxed);
        let clean: String = hint
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() {
                    c.to_ascii_lowercase()
                } else {
                    '_'
                }
            })
            .take(40)
            .collect();
        let name = format!("t{n}_{clean}");
        check(
            "createdb",
            Command::new(self.bin.join("createdb"))
                .args(["-h", "127.0.0.1", "-p", &self.port.to_string(), "-U", USER])
                .arg(&name)
                .output()
                .unwrap(),
        );
        self.url(&name)
    }

    /// Runs SQL through `psql` on database `db` (for tests that look under the store);
    /// returns its unaligned, tuples-only output.
    pub fn psql(&self, db_url: &str, sql: &str) -> String {
        let out = check(
            "psql",
            Command::new(self.bin.join("psql"))
                .args([
                    "-X",
                    "-q",
                    "-A",
                    "-t",
                    "-v",
                    "ON_ERROR_STOP=1",
                    "-d",
                    db_url,
                    "-c",
                    sql,
                ])
                .output()
                .unwrap(),
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    }
}

impl Drop for PgServer {
    fn drop(&mut self) {
        if self.port != 0 {
            let _ = self
                .command("pg_ctl")
                .arg("-D")
                .arg(self.root.join("data"))
                .args(["-m", "immediate", "-w", "stop"])
                .output();
        }
        let _ = std::fs::remove_dir_all(&self.root);
    }
}
