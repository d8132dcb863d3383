//! The per-model scheduler state machine:
//! `collecting -> training -> evaluating -> promoted | rejected -> collecting`.
//!
//! `SchedulerState` is a plain value the service persists (in the registry's database) after
//! every transition, so a restart resumes where it stopped: a state in `training` or
//! `evaluating` names the job it was waiting for, which the service re-attaches to or
//! re-runs. Transitions check where they start from; anything else is an error, never a
//! silent skip (so no version is promoted twice or skipped).

use crate::buffer::BufferFill;
use crate::error::{Result, TrainerError};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    /// Waiting for the buffer to fill.
    Collecting,
    /// A fine-tune job runs.
    Training,
    /// The candidate's evaluation runs.
    Evaluating,
    /// The gate passed; the alias moved.
    Promoted,
    /// The gate failed or refused; the alias stayed.
    Rejected,
}

/// When the buffer counts as full: both thresholds must be met.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Thresholds {
    pub expert_frames: u64,
    pub expert_episodes: u64,
}

impl Thresholds {
    pub fn full(&self, fill: &BufferFill) -> bool {
        fill.expert_frames >= self.expert_frames && fill.expert_episodes >= self.expert_episodes
    }
}

/// One model's scheduler.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SchedulerState {
    pub model: String,
    pub phase: Phase,
    /// The buffer counts from this dataset version (the last trigger's).
    pub since_version: Option<u64>,
    /// The dataset version the current round trains on.
    pub training_version: Option<u64>,
    /// The job the phase waits for.
    pub job: Option<String>,
    /// The registered candidate version of this round.
    pub candidate: Option<i64>,
    /// Completed rounds.
    pub rounds: u64,
    /// The alias holder when the round started (the fine-tune's `--init`, the gate's
    /// incumbent); None in a bootstrap round (trained from scratch).
    #[serde(default)]
    pub incumbent: Option<i64>,
    /// The gate decision that ended the last round.
    #[serde(default)]
    pub decision: Option<i64>,
}

impl SchedulerState {
    pub fn new(model: &str) -> Self {
        SchedulerState {
            model: model.into(),
            phase: Phase::Collecting,
            since_version: None,
            training_version: None,
            job: None,
            candidate: None,
            rounds: 0,
            incumbent: None,
            decision: None,
        }
    }

    fn expect(&self, from: &[Phase], to: Phase) -> Result<()> {
        if from.contains(&self.phase) {
            Ok(())
        } else {
            Err(TrainerError::Transition {
                model: self.model.clone(),
                reason: format!("cannot go from {:?} to {to:?}", self.phase),
            })
        }
    }

    /// `collecting -> training`: the buffer up to `head_version` is taken (and cleared).
    pub fn start_training(&mut self, head_version: u64, job: &str) -> Result<()> {
        self.expect(&[Phase::Collecting], Phase::Training)?;
        self.phase = Phase::Training;
        self.decision = None;
        self.training_version = Some(head_version);
        self.since_version = Some(head_version);
        self.job = Some(job.into());
        self.candidate = None;
        Ok(())
    }

    /// `training -> evaluating`: the fine-tuned checkpoint was registered as `candidate`.
    pub fn start_evaluating(&mut self, candidate: i64, job: &str) -> Result<()> {
        self.expect(&[Phase::Training], Phase::Evaluating)?;
        self.phase = Phase::Evaluating;
        self.candidate = Some(candidate);
        self.job = Some(job.into());
        Ok(())
    }

    /// `evaluating -> promoted | rejected`.
    pub fn decided(&mut self, promoted: bool, decision: Option<i64>) -> Result<()> {
        let to = if promoted {
            Phase::Promoted
        } else {
            Phase::Rejected
        };
        self.expect(&[Phase::Evaluating], to)?;
        self.phase = to;
        self.job = None;
        self.decision = decision;
        self.rounds += 1;
        Ok(())
    }

    /// While evaluating: the job now waited for (the incumbent's, then the candidate's).
    pub fn wait_for(&mut self, job: &str) -> Result<()> {
        self.expect(&[Phase::Evaluating], Phase::Evaluating)?;
        self.job = Some(job.into());
        Ok(())
    }

    /// A failed job ends the round as rejected (the buffer stays taken; the next round
    /// trains on what arrives after it, plus everything before).
    pub fn job_failed(&mut self) -> Result<()> {
        self.expect(&[Phase::Training, Phase::Evaluating], Phase::Rejected)?;
        self.phase = Phase::Rejected;
        self.job = None;
        self.rounds += 1;
        Ok(())
    }

    /// `promoted | rejected -> collecting`.
    pub fn collect(&mut self) -> Result<()> {
        self.expect(&[Phase::Promoted, Phase::Rejected], Phase::Collecting)?;
        self.phase = Phase::Collecting;
        self.training_version = None;
        self.candidate = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(frames: u64, episodes: u64) -> BufferFill {
        BufferFill {
            since_version: None,
            head_version: Some(3),
            new_episodes: episodes,
            expert_episodes: episodes,
            expert_frames: frames,
        }
    }

    #[test]
    fn a_round_goes_around_and_refuses_skips() {
        let th = Thresholds {
            expert_frames: 100,
            expert_episodes: 2,
        };
        assert!(!th.full(&fill(99, 5)) && !th.full(&fill(500, 1)) && th.full(&fill(100, 2)));
        let mut s = SchedulerState::new("m");
        assert!(
            s.start_evaluating(2, "j").is_err(),
            "no evaluation before training"
        );
        s.start_training(3, "train-1").unwrap();
        assert_eq!(s.since_version, Some(3));
        assert!(
            s.start_training(4, "again").is_err(),
            "one job per model at a time"
        );
        s.start_evaluating(2, "eval-1").unwrap();
        assert!(s.collect().is_err(), "undecided");
        s.decided(true, Some(1)).unwrap();
        assert!(s.decided(false, None).is_err(), "decided once");
        s.collect().unwrap();
        assert_eq!(
            (s.phase, s.rounds, s.candidate),
            (Phase::Collecting, 1, None)
        );
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(serde_json::from_str::<SchedulerState>(&json).unwrap(), s);
    }
}
