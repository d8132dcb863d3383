//! The roles a mapping gives topics: each use of one topic (a state stream, a camera, the
//! actor flag, ...) with what it reads and how it is aligned.

use super::decode::Want;
use super::mapping::{ActorSource, Mapping, Split, Stamp, SuccessSource, Text};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    State(usize),
    Action(usize),
    Camera(usize),
    Actor { expert_when: bool },
    Reward,
    Success,
    Marker,
    Task,
    Instruction,
}

/// One use of one topic.
#[derive(Debug, Clone)]
pub(super) struct Role {
    pub(super) name: String,
    pub(super) kind: Kind,
    pub(super) topic: String,
    pub(super) schema: Option<String>,
    pub(super) stamp: Stamp,
    /// Aligned to the clock (a tick needs a fresh sample), with this limit in seconds.
    pub(super) staleness: Option<f64>,
    pub(super) paths: Vec<String>,
    /// Pick elements of the one array field by position, or by name in `names_field`.
    pub(super) index: Vec<usize>,
    pub(super) names: Vec<String>,
    pub(super) names_field: String,
    pub(super) labels: Vec<String>,
}

impl Role {
    fn new(name: String, kind: Kind, topic: &str) -> Role {
        Role {
            name,
            kind,
            topic: topic.into(),
            schema: None,
            stamp: Stamp::LogTime,
            staleness: None,
            paths: Vec::new(),
            index: Vec::new(),
            names: Vec::new(),
            names_field: "name".into(),
            labels: Vec::new(),
        }
    }

    pub(super) fn all(m: &Mapping) -> Vec<Role> {
        let limit = |s: Option<f64>| Some(s.unwrap_or(m.alignment.max_staleness_s));
        let mut out = Vec::new();
        for (group, streams) in [("state", &m.state), ("action", &m.action)] {
            for (i, s) in streams.iter().enumerate() {
                let kind = if group == "state" {
                    Kind::State(i)
                } else {
                    Kind::Action(i)
                };
                out.push(Role {
                    schema: s.schema.clone(),
                    stamp: s.stamp,
                    staleness: limit(s.max_staleness_s),
                    paths: s.paths().iter().map(|p| p.to_string()).collect(),
                    index: s.index.clone(),
                    names: s.names.clone(),
                    names_field: s.names_field.clone(),
                    labels: s.labels.clone(),
                    ..Role::new(format!("{group}[{i}]"), kind, &s.topic)
                });
            }
        }
        for (i, c) in m.cameras.iter().enumerate() {
            out.push(Role {
                schema: c.schema.clone(),
                stamp: c.stamp,
                staleness: limit(c.max_staleness_s),
                ..Role::new(format!("camera.{}", c.name), Kind::Camera(i), &c.topic)
            });
        }
        if let ActorSource::Topic(a) = &m.actor {
            out.push(Role {
                schema: a.schema.clone(),
                stamp: a.stamp,
                staleness: limit(a.max_staleness_s),
                paths: vec![a.field.clone()],
                ..Role::new(
                    "actor".into(),
                    Kind::Actor {
                        expert_when: a.expert_when,
                    },
                    &a.topic,
                )
            });
        }
        let success = match &m.success {
            Some(SuccessSource::Topic(s)) => Some(s),
            _ => None,
        };
        for (name, kind, scalar) in [
            ("reward", Kind::Reward, m.reward.as_ref()),
            ("success", Kind::Success, success),
        ] {
            if let Some(r) = scalar {
                out.push(Role {
                    schema: r.schema.clone(),
                    stamp: r.stamp,
                    staleness: limit(r.max_staleness_s),
                    paths: vec![r.field.clone()],
                    ..Role::new(name.into(), kind, &r.topic)
                });
            }
        }
        if let (Split::Marker, Some(t)) = (m.episodes.split, &m.episodes.marker_topic) {
            out.push(Role::new("episodes.marker_topic".into(), Kind::Marker, t));
        }
        for (name, kind, text) in [
            ("task", Kind::Task, Some(&m.task)),
            ("instruction", Kind::Instruction, m.instruction.as_ref()),
        ] {
            if let Some(Text::Topic(t)) = text {
                out.push(Role {
                    paths: vec![t.field.clone()],
                    ..Role::new(name.into(), kind, &t.topic)
                });
            }
        }
        out
    }

    pub(super) fn want(&self) -> Want {
        match self.kind {
            Kind::State(_) | Kind::Action(_) | Kind::Reward => Want::Numbers,
            Kind::Actor { .. } | Kind::Success => Want::Flag,
            Kind::Task | Kind::Instruction => Want::Text,
            Kind::Camera(_) | Kind::Marker => Want::Numbers,
        }
    }
}
