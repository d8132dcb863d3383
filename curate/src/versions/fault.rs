//! Named kill points in the commit protocol, for crash tests.
//!
//! Compiled in only with the `fault-injection` feature (the crash tests enable it); without
//! it every point is an empty inline function and nothing reads the environment.
//!
//! - `COLLAB_FAULT=after-commit` makes the process abort (no destructors, no cleanup: what a
//!   SIGKILL leaves) when it reaches that point. Several points may be listed, comma
//!   separated; `point=sleep:MS` sleeps there instead (to widen a race window);
//!   `point=wait:PATH` creates `PATH.reached` there and blocks until `PATH` exists (at most
//!   two minutes), so a test orders two processes exactly (force a lost race) without sleeps.
//! - In-process tests call [`inject`]: the point then returns
//!   [`CurateError::InjectedFault`] on this thread, and the caller stops without cleaning up,
//!   as if it had died there.

#[cfg(feature = "fault-injection")]
use std::cell::RefCell;
#[cfg(feature = "fault-injection")]
use std::sync::OnceLock;
#[cfg(feature = "fault-injection")]
use std::time::Duration;

#[cfg(feature = "fault-injection")]
use crate::error::CurateError;
use crate::error::Result;

/// Every point, in protocol order.
pub const POINTS: [&str; 8] = [
    // phase 1: after the first staged data file is written
    "stage",
    // all files staged, the commit not yet attempted
    "before-commit",
    // the commit is durable, no file moved into place
    "after-commit",
    // the first committed file is in place, the others are not
    "mid-publish",
    // every file in place, meta/ not refreshed
    "after-publish",
    // tasks.parquet and stats.json refreshed, info.json not
    "mid-meta",
    // info.json refreshed, the meta/collab.json version marker not
    "after-meta",
    // meta/ done, the due checkpoint not written
    "before-checkpoint",
];

/// The points only an append to a remote dataset (`crate::remote`) passes, besides [`POINTS`].
pub const REMOTE_POINTS: [&str; 2] = [
    // staged files uploaded to the remote staging, the remote commit not tried (between
    // `before-commit` and `after-commit`)
    "remote-staged",
    // published in the mirror, the first file uploaded to its place on the remote, the others
    // not (after `before-checkpoint`)
    "remote-mid-publish",
];

#[cfg(feature = "fault-injection")]
enum Action {
    Abort,
    Sleep(Duration),
    Wait(std::path::PathBuf),
}

#[cfg(feature = "fault-injection")]
fn from_env() -> &'static Vec<(String, Action)> {
    static PLAN: OnceLock<Vec<(String, Action)>> = OnceLock::new();
    PLAN.get_or_init(|| {
        let Ok(v) = std::env::var("COLLAB_FAULT") else {
            return Vec::new();
        };
        v.split(',')
            .filter(|s| !s.trim().is_empty())
            .map(|item| {
                let item = item.trim();
                if let Some((p, ms)) = item.split_once("=sleep:") {
                    return (
                        p.to_string(),
                        Action::Sleep(Duration::from_millis(ms.parse().unwrap_or(0))),
                    );
                }
                match item.split_once("=wait:") {
                    Some((p, path)) => (p.to_string(), Action::Wait(path.into())),
                    None => (item.to_string(), Action::Abort),
                }
            })
            .collect()
    })
}

#[cfg(feature = "fault-injection")]
thread_local! {
    static INJECTED: RefCell<Option<String>> = const { RefCell::new(None) };
}

/// Makes `point` fail on this thread (None: no fault). For in-process crash simulation.
#[cfg(feature = "fault-injection")]
pub fn inject(point: Option<&str>) {
    INJECTED.with(|f| *f.borrow_mut() = point.map(str::to_string));
}

/// A kill point (without the feature: nothing).
#[cfg(not(feature = "fault-injection"))]
#[inline(always)]
pub(crate) fn point(name: &'static str) -> Result<()> {
    debug_assert!(
        POINTS.contains(&name) || REMOTE_POINTS.contains(&name),
        "unknown fault point {name}"
    );
    Ok(())
}

/// A kill point.
#[cfg(feature = "fault-injection")]
pub(crate) fn point(name: &'static str) -> Result<()> {
    debug_assert!(
        POINTS.contains(&name) || REMOTE_POINTS.contains(&name),
        "unknown fault point {name}"
    );
    if INJECTED.with(|f| f.borrow().as_deref() == Some(name)) {
        return Err(CurateError::InjectedFault { point: name });
    }
    for (p, action) in from_env() {
        if p == name {
            match action {
                Action::Abort => {
                    eprintln!("COLLAB_FAULT: aborting at `{name}`");
                    std::process::abort();
                }
                Action::Sleep(d) => std::thread::sleep(*d),
                Action::Wait(release) => {
                    let reached = release.with_extension("reached");
                    let _ = std::fs::write(&reached, name);
                    let deadline = std::time::Instant::now() + Duration::from_secs(120);
                    while !release.exists() && std::time::Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(10));
                    }
                }
            }
        }
    }
    Ok(())
}
