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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episodes::CollabEpisode;

    fn ep(task: &str, success: bool, expert: i64, length: i64, operator: &str) -> EpisodeRecord {
        EpisodeRecord {
            episode_index: 0,
            tasks: vec![format!("do {task}")],
            length,
            data_chunk_index: 0,
            data_file_index: 0,
            dataset_from_index: 0,
            dataset_to_index: length,
            meta_chunk_index: 0,
            meta_file_index: 0,
            videos: vec![],
            collab: Some(CollabEpisode {
                task_name: task.into(),
                source: "sim/metaworld".into(),
                operator_id: operator.into(),
                success,
                expert_steps: expert,
                ..Default::default()
            }),
            file: String::new(),
        }
    }

    #[test]
    fn every_set_field_must_match_and_unset_ones_keep_everything() {
        let all = [
            ep("reach-v3", true, 2, 10, "ana"),
            ep("push-v3", false, 5, 10, "ben"),
            ep("reach-v3", false, 0, 10, "ana"),
        ];
        let pick = |f: EpisodeFilter| f.apply(&all).len();
        assert_eq!(pick(EpisodeFilter::default()), 3);
        let task = |t: &str| EpisodeFilter {
            task: Some(t.into()),
            ..Default::default()
        };
        assert_eq!(pick(task("reach-v3")), 2);
        assert_eq!(pick(task("do push-v3")), 1, "the task string matches too");
        assert_eq!(
            pick(EpisodeFilter {
                success: Some(false),
                ..Default::default()
            }),
            2
        );
        assert_eq!(
            pick(EpisodeFilter {
                operator: Some("ana".into()),
                success: Some(false),
                ..Default::default()
            }),
            1
        );
        assert_eq!(
            pick(EpisodeFilter {
                min_expert_share: Some(0.2),
                ..Default::default()
            }),
            2
        );
        assert_eq!(
            pick(EpisodeFilter {
                max_expert_share: Some(0.0),
                ..Default::default()
            }),
            1
        );
        let mut plain = ep("x", true, 1, 4, "");
        plain.collab = None;
        assert!(!EpisodeFilter {
            source: Some("sim/metaworld".into()),
            ..Default::default()
        }
        .keeps(&plain));
        assert!(EpisodeFilter::default().keeps(&plain));
    }
}
