//! The gate's rule set, a TOML file (every key optional; see `docs/registry.md`):
//!
//! ```toml
//! mode = "policy"        # which evaluations to compare: policy, collab:4, ...
//! suite = "MT10"         # default: the candidate's newest evaluation in `mode`
//! seed_set = "eval-v1"
//! min_episodes = 50      # paired episodes (with no incumbent: the candidate's)
//! min_mean_gain = 0.0    # candidate - incumbent success rate over the paired episodes
//! max_task_drop = 0.2    # no task's success rate may fall by more than this
//! min_success = 0.5      # absolute floor on the candidate's success rate
//! alpha = 0.05           # exact one-sided McNemar p-value must be <= alpha (default 0.05;
//!                        # 1.0: no significance required)
//! ```

use crate::error::{RegistryError, Result};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rules {
    #[serde(default = "default_mode")]
    pub mode: String,
    #[serde(default)]
    pub suite: Option<String>,
    #[serde(default)]
    pub seed_set: Option<String>,
    #[serde(default = "default_min_episodes")]
    pub min_episodes: u64,
    #[serde(default)]
    pub min_mean_gain: f64,
    #[serde(default = "default_max_task_drop")]
    pub max_task_drop: f64,
    #[serde(default)]
    pub min_success: f64,
    #[serde(default = "default_alpha")]
    pub alpha: Option<f64>,
}

fn default_mode() -> String {
    "policy".into()
}
fn default_min_episodes() -> u64 {
    10
}
fn default_max_task_drop() -> f64 {
    1.0
}
fn default_alpha() -> Option<f64> {
    Some(0.05)
}

impl Default for Rules {
    /// Used when `promote` is given no rules file and the registry has no `gate.toml`:
    /// at least 10 paired episodes, no loss on average, significant by McNemar at 0.05.
    fn default() -> Self {
        Rules {
            mode: default_mode(),
            suite: None,
            seed_set: None,
            min_episodes: default_min_episodes(),
            min_mean_gain: 0.0,
            max_task_drop: default_max_task_drop(),
            min_success: 0.0,
            alpha: default_alpha(),
        }
    }
}

/// The 1-based line of byte `offset` in `text`.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// The line where `key = ...` is set (1 if it is not found).
fn line_of_key(text: &str, key: &str) -> usize {
    text.lines()
        .position(|l| {
            let l = l.trim_start();
            l.strip_prefix(key)
                .is_some_and(|rest| rest.trim_start().starts_with('='))
        })
        .map_or(1, |i| i + 1)
}

impl Rules {
    /// Parses a rules file's text; `path` names it in errors, which give the line and key.
    pub fn parse(text: &str, path: &str) -> Result<Rules> {
        let rules: Rules = toml::from_str(text).map_err(|e| RegistryError::BadRules {
            path: path.into(),
            line: e.span().map_or(1, |s| line_of(text, s.start)),
            reason: e.message().trim().to_string(),
        })?;
        let fail = |key: &str, reason: String| RegistryError::BadRules {
            path: path.into(),
            line: line_of_key(text, key),
            reason: format!("{key}: {reason}"),
        };
        for (key, v) in [
            ("max_task_drop", rules.max_task_drop),
            ("min_success", rules.min_success),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(fail(key, format!("{v} is not a fraction in [0, 1]")));
            }
        }
        if rules.min_episodes == 0 {
            return Err(fail("min_episodes", "must be at least 1".into()));
        }
        if !(-1.0..=1.0).contains(&rules.min_mean_gain) {
            return Err(fail(
                "min_mean_gain",
                format!("{} is not in [-1, 1]", rules.min_mean_gain),
            ));
        }
        if let Some(a) = rules.alpha {
            if !(a > 0.0 && a <= 1.0) {
                return Err(fail("alpha", format!("{a} is not in (0, 1]")));
            }
        }
        if rules.mode.trim().is_empty() {
            return Err(fail("mode", "is empty (policy, collab:4, ...)".into()));
        }
        Ok(rules)
    }

    /// Reads and parses a rules file.
    pub fn load(path: &std::path::Path) -> Result<Rules> {
        let text = std::fs::read_to_string(path).map_err(crate::error::io_at(path))?;
        Rules::parse(&text, &path.display().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        let r = Rules::parse("", "r.toml").unwrap();
        assert_eq!(r, Rules::default());
        let r = Rules::parse(
            "alpha = 0.1\nmin_success = 0.5\nmode = \"collab:4\"\n",
            "r.toml",
        )
        .unwrap();
        assert_eq!(
            (r.alpha, r.min_success, r.mode.as_str()),
            (Some(0.1), 0.5, "collab:4")
        );
    }

    #[test]
    fn errors_name_the_line_and_key() {
        let e = Rules::parse("alpha = 0.05\nmin_gain = 0.1\n", "r.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("r.toml:2:") && e.contains("min_gain"), "{e}");
        let e = Rules::parse("# c\n\nmax_task_drop = 2\n", "r.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("r.toml:3:") && e.contains("max_task_drop"),
            "{e}"
        );
        let e = Rules::parse("min_episodes = \"ten\"\n", "r.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("r.toml:1:"), "{e}");
        let e = Rules::parse("alpha = \n", "r.toml")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("r.toml:1:"), "{e}");
    }
}
