//! Choosing episodes: the filter `collab-data episodes` offers, the trainer's dataset mix and
//! the service's buffer accounting use.

use serde::{Deserialize, Serialize};

use crate::episodes::EpisodeRecord;

/// Keeps episodes matching every field that is set (an unset field keeps everything). Fields
/// that need our `collab/*` columns keep nothing on datasets without them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeFilter {
    /// The task name (`collab/task_name`) or one of the episode's task strings.
    pub task: Option<String>,
    /// The source, e.g. `sim/metaworld`.
    pub source: Option<String>,
    pub success: Option<bool>,
    /// The operator who acted as expert.
    pub operator: Option<String>,
    /// Bounds on the expert's share of frames (0..=1).
    pub min_expert_share: Option<f64>,
    pub max_expert_share: Option<f64>,
}

/// The expert's share of an episode's frames (None without `collab/*` columns).
pub fn expert_share(ep: &EpisodeRecord) -> Option<f64> {
    let c = ep.collab.as_ref()?;
    (ep.length > 0).then(|| c.expert_steps as f64 / ep.length as f64)
}

impl EpisodeFilter {
    pub fn keeps(&self, ep: &EpisodeRecord) -> bool {
        let c = ep.collab.as_ref();
        let share = expert_share(ep);
        self.task
            .as_ref()
            .is_none_or(|t| ep.tasks.contains(t) || c.is_some_and(|c| &c.task_name == t))
            && self
                .source
                .as_ref()
                .is_none_or(|s| c.is_some_and(|c| &c.source == s))
            && self
                .success
                .is_none_or(|s| c.is_some_and(|c| c.success == s))
            && self
                .operator
                .as_ref()
                .is_none_or(|o| c.is_some_and(|c| &c.operator_id == o))
            && self
                .min_expert_share
                .is_none_or(|m| share.is_some_and(|x| x >= m))
            && self
                .max_expert_share
                .is_none_or(|m| share.is_some_and(|x| x <= m))
    }

    /// The episodes of `all` this filter keeps, in order.
    pub fn apply<'a>(&self, all: &'a [EpisodeRecord]) -> Vec<&'a EpisodeRecord> {
        all.iter().filter(|e| self.keeps(e)).collect()
    }
}
