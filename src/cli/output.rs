//! How commands print: a human table by default, JSON with `--json`.
//!
//! Everything a command writes to stdout goes through [`outln!`] (or [`print_json`]), never
//! `println!`: when the reader of stdout goes away early (`collab-data episodes DS | head -1`),
//! `println!` panics on the broken pipe. Here the first broken-pipe write stops all further
//! output silently and the command runs to its end, so its exit status is the one it would
//! have had (0, or 1 for `validate` finding violations): a closed stdout never changes the
//! status and prints nothing. Any other write error (a full disk behind a redirect) is
//! returned, so the command fails with it.

use comfy_table::{presets::UTF8_BORDERS_ONLY, ContentArrangement, Table};
use serde::Serialize;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set once a write to stdout found the pipe closed.
static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Writes to stdout; a closed pipe ends all output quietly (see the module doc).
pub fn write_stdout(args: std::fmt::Arguments<'_>) -> anyhow::Result<()> {
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return Ok(());
    }
    let mut out = std::io::stdout().lock();
    match out.write_fmt(args) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
            STDOUT_CLOSED.store(true, Ordering::Relaxed);
            Ok(())
        }
        Err(e) => Err(anyhow::anyhow!("writing to stdout: {e}")),
    }
}

/// `println!` for commands: `outln!("{x}")?` (an `anyhow::Result<()>`), quiet on a closed pipe.
macro_rules! outln {
    () => {
        $crate::cli::output::write_stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::cli::output::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}
pub(crate) use outln;

/// A table with the project's look: light borders, wraps to the terminal.
pub fn table<I, S>(header: I) -> Table
where
    I: IntoIterator<Item = S>,
    S: Into<comfy_table::Cell>,
{
    let mut t = Table::new();
    t.load_style(UTF8_BORDERS_ONLY)
        .set_content_arrangement(ContentArrangement::Dynamic)
        .set_header(header);
    t
}

pub fn print_json<T: Serialize + ?Sized>(value: &T) -> anyhow::Result<()> {
    outln!("{}", serde_json::to_string_pretty(value)?)
}

/// Compact rendering of a float vector for tables: the first `keep` values then an ellipsis.
pub fn fmt_vec(v: &[f32], keep: usize) -> String {
    let shown: Vec<String> = v.iter().take(keep).map(|x| format!("{x:.3}")).collect();
    if v.len() > keep {
        format!("[{}, … ({} values)]", shown.join(", "), v.len())
    } else {
        format!("[{}]", shown.join(", "))
    }
}

pub fn fmt_share(part: usize, whole: usize) -> String {
    if whole == 0 {
        "-".into()
    } else {
        format!("{:.1}%", 100.0 * part as f64 / whole as f64)
    }
}
