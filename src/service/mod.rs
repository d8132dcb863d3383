//! `collabd`: the long-running service. `collabd init` writes a config and tokens;
//! `collabd serve` runs the HTTP API (`routes.rs`) until SIGTERM/SIGINT, then stops
//! accepting, lets requests in flight (an ingest) finish, and exits 0.

mod auth;
pub mod config;
mod error;
mod inbox;
mod maintenance;
mod metrics;
mod routes;
mod scheduler;
mod state;
mod status;
mod status_page;
mod upload;

use clap::{Parser, Subcommand};
use config::{Config, Scope, TokenEntry};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(Debug, Parser)]
#[command(
    name = "collabd",
    version,
    about = "The collaboration flywheel service: uploads, datasets, the model registry"
)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Write a commented collabd.toml in DIR and print fresh tokens (once: only their hashes
    /// are stored).
    Init {
        #[arg(long)]
        dir: PathBuf,
        #[arg(long, default_value = "127.0.0.1:7878")]
        listen: String,
        /// Print {"config": PATH, "tokens": {...}} instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run the service.
    Serve {
        #[arg(long)]
        config: PathBuf,
        /// Override the config's listen address (port 0: any free port; the chosen address
        /// is printed as the first line of stdout, as JSON).
        #[arg(long)]
        listen: Option<String>,
    },
}

fn init(dir: PathBuf, listen: String, json_out: bool) -> anyhow::Result<()> {
    let path = dir.join("collabd.toml");
    if path.exists() {
        anyhow::bail!(
            "{} exists: collabd init never overwrites a config",
            path.display()
        );
    }
    std::fs::create_dir_all(&dir)?;
    let mut tokens = serde_json::Map::new();
    let mut entries = Vec::new();
    for (name, scope) in [
        ("admin", Scope::Admin),
        ("ingest", Scope::Ingest),
        ("read", Scope::Read),
    ] {
        let t = config::new_token()?;
        entries.push(TokenEntry {
            name: name.into(),
            scope,
            sha256: config::sha256_hex(&t),
        });
        tokens.insert(name.into(), json!(t));
    }
    std::fs::write(&path, config::render(&listen, &entries))?;
    if json_out {
        println!("{}", json!({"config": path, "tokens": tokens}));
    } else {
        println!("wrote {}", path.display());
        for (k, v) in &tokens {
            println!("{k:>6} token: {}", v.as_str().unwrap_or(""));
        }
        println!("(shown once; the config keeps only their sha256)");
    }
    Ok(())
}

async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = term => {},
        _ = tokio::signal::ctrl_c() => {},
    }
    tracing::info!("shutting down: no new connections; requests in flight finish");
}

async fn serve(config: PathBuf, listen: Option<String>) -> anyhow::Result<()> {
    let mut cfg = Config::load(&config)?;
    if let Some(l) = listen {
        cfg.listen = l;
    }
    for d in [
        cfg.datasets_dir(),
        cfg.uploads_dir(),
        cfg.jobs_dir(),
        cfg.inbox_dir(),
    ] {
        std::fs::create_dir_all(&d).map_err(|e| anyhow::anyhow!("{}: {e}", d.display()))?;
    }
    // One service per data folder: two would both run the scheduler's jobs and each take
    // the other's in-flight uploads for a dead service's leftovers.
    let lock_path = cfg.data_dir().join("collabd.lock");
    let lock = std::fs::File::create(&lock_path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", lock_path.display()))?;
    if lock.try_lock().is_err() {
        anyhow::bail!(
            "{}: another collabd serves this data folder (it holds the lock)",
            lock_path.display()
        );
    }
    upload::remove_leftovers(&cfg.uploads_dir());
    let listener = tokio::net::TcpListener::bind(&cfg.listen)
        .await
        .map_err(|e| anyhow::anyhow!("listen on {}: {e}", cfg.listen))?;
    let addr = listener.local_addr()?;
    let state = Arc::new(state::AppState::new(cfg));
    let app = routes::router(state.clone());
    let worker = state.clone();
    let scheduler = std::thread::Builder::new()
        .name("scheduler".into())
        .spawn(move || scheduler::run(&worker))?;
    println!("{}", json!({"listening": addr.to_string()}));
    tracing::info!("collabd listening on http://{addr}");
    let served = axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await;
    // Requests have finished; the scheduler ends its pass (its state is saved after every
    // transition), then its jobs are stopped: the saved state names them, and the next
    // start runs them again (training resumes from its last training state).
    state.scheduler.stop();
    let _ = tokio::task::spawn_blocking(move || {
        let _ = scheduler.join();
        state.scheduler.interrupt_all(&state);
    })
    .await;
    served?;
    drop(lock);
    Ok(())
}

pub fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("COLLAB_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Init { dir, listen, json } => init(dir, listen, json),
        Cmd::Serve { config, listen } => tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()
            .map_err(anyhow::Error::from)
            .and_then(|rt| rt.block_on(serve(config, listen))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
