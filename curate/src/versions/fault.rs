//! Named kill points in the commit protocol, for crash tests.
//!
//! Compiled in only with the `fault-injection` feature (the crash tests enable it); without
//! it every point is an empty inline function and nothing reads the environment.
//!
//! - `COLLAB_FAULT=after-commit` makes the process abort (no destructors, no cleanup: what a
//!   SIGKILL leaves) when it reaches that point. Several points may be listed, comma
//!   separated; `point=sleep:MS` sleeps there instead (to widen a race window).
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

#[cfg(feature = "fault-injection")]
enum Action {
    Abort,
    Sleep(Duration),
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
                match item.split_once("=sleep:") {
                    Some((p, ms)) => (
                        p.to_string(),
                        Action::Sleep(Duration::from_millis(ms.parse().unwrap_or(0))),
                    ),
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
    debug_assert!(POINTS.contains(&name), "unknown fault point {name}");
    Ok(())
}

/// A kill point.
#[cfg(feature = "fault-injection")]
pub(crate) fn point(name: &'static str) -> Result<()> {
    debug_assert!(POINTS.contains(&name), "unknown fault point {name}");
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
            }
        }
    }
    Ok(())
}
