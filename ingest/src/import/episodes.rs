//! From samples to episodes: episode spans, the control clock on each, the rule's pick per
//! stream and tick, dropped ticks, then the episodes' columns, frames and report.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use super::align::{self, Ns};
use super::image;
use super::mapping::{
    ActorSource, LoadedMapping, Mapping, Rule, Split, SuccessSource, Text, TextMetadata,
};
use super::read::{frame_of, FileData, Frame};
use super::report::{topic_report, CameraAlignment, EpisodeSteps, ImportReport, StreamReport};
use super::roles::{Kind, Role};
use crate::episode::{Actor, CameraFrames, CameraSpec, Episode, EpisodeMeta};
use crate::error::{IngestError, Location};

pub(super) struct Imported {
    pub(super) episodes: Vec<Episode>,
    pub(super) report: ImportReport,
}

pub(super) struct Importer<'a> {
    pub(super) label: &'a Path,
    pub(super) lm: &'a LoadedMapping,
    pub(super) roles: &'a [Role],
    pub(super) file: &'a mut FileData,
}

/// Per aligned role, over the whole file: staleness seen and ticks made stale.
#[derive(Default, Clone)]
pub(super) struct StreamTally {
    pub(super) staleness_s: Vec<f64>,
    pub(super) stale: u64,
}

#[derive(Default, Clone)]
pub(super) struct CameraTally {
    pub(super) offsets_s: Vec<f64>,
    pub(super) in_span: u64,
    pub(super) used: u64,
    pub(super) repeating: u64,
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) format: String,
    pub(super) encoding: String,
}

impl Importer<'_> {
    fn m(&self) -> &Mapping {
        &self.lm.mapping
    }

    pub(super) fn run(
        self,
        recording_uid: &str,
        file_blake3: &str,
    ) -> Result<Imported, IngestError> {
        let m = self.m();
        let aligned: Vec<usize> = (0..self.roles.len())
            .filter(|&i| self.roles[i].staleness.is_some())
            .collect();
        let segments = self.segments();
        let mut tallies = vec![StreamTally::default(); self.roles.len()];
        let mut cams = vec![CameraTally::default(); m.cameras.len()];
        let mut episodes = Vec::new();
        let mut steps_report = Vec::new();
        let mut dropped_by: BTreeMap<String, u64> = BTreeMap::new();
        let (mut all_ticks, mut all_kept) = (0u64, 0u64);
        let mut png_cache: HashMap<(usize, usize), (Vec<u8>, CameraSpec)> = HashMap::new();
        for (seg_index, (lo, hi)) in segments.iter().enumerate() {
            let uid = format!("e{seg_index:04}");
            // Each aligned role's samples within the episode.
            let ranges: Vec<(usize, usize)> = aligned
                .iter()
                .map(|&i| {
                    let t = &self.file.samples[i].times;
                    (t.partition_point(|x| x < lo), t.partition_point(|x| x < hi))
                })
                .collect();
            if ranges.iter().any(|(a, b)| a >= b) {
                steps_report.push(EpisodeSteps {
                    uid,
                    start_s: self.secs(*lo.max(&self.file.origin)),
                    ticks: 0,
                    steps: 0,
                    dropped: 0,
                    episodes: 0,
                });
                continue;
            }
            let t0 = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(a, _))| self.file.samples[i].times[a])
                .max()
                .expect("at least state and action");
            let last_any = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(_, b))| self.file.samples[i].times[b - 1])
                .max()
                .expect("non-empty");
            let end = aligned
                .iter()
                .zip(&ranges)
                .map(|(&i, &(_, b))| {
                    let last = self.file.samples[i].times[b - 1];
                    let lim = self.roles[i].staleness.expect("aligned");
                    if lim.is_finite() {
                        last.saturating_add((lim * 1e9) as Ns)
                    } else {
                        Ns::MAX
                    }
                })
                .min()
                .expect("non-empty")
                .min(last_any)
                .min(hi.saturating_sub(1));
            let ticks = align::ticks(t0, end, m.fps);
            let mut keep = vec![true; ticks.len()];
            let mut picks: HashMap<usize, Vec<usize>> = HashMap::new();
            for (&i, &(a, b)) in aligned.iter().zip(&ranges) {
                let times = &self.file.samples[i].times[a..b];
                let lim = self.roles[i].staleness.expect("aligned");
                let sel = align::select(times, &ticks, m.alignment.rule);
                let mut idx = Vec::with_capacity(ticks.len());
                for (k, p) in sel.into_iter().enumerate() {
                    match p {
                        Some((j, stale)) => {
                            let s = stale as f64 / 1e9;
                            tallies[i].staleness_s.push(s);
                            if s > lim {
                                tallies[i].stale += 1;
                                if keep[k] {
                                    keep[k] = false;
                                }
                                *dropped_by.entry(self.roles[i].name.clone()).or_default() += 1;
                            }
                            idx.push(a + j);
                        }
                        None => {
                            tallies[i].stale += 1;
                            keep[k] = false;
                            *dropped_by.entry(self.roles[i].name.clone()).or_default() += 1;
                            idx.push(usize::MAX);
                        }
                    }
                }
                picks.insert(i, idx);
            }
            let kept: Vec<usize> = (0..ticks.len()).filter(|&k| keep[k]).collect();
            all_ticks += ticks.len() as u64;
            all_kept += kept.len() as u64;
            steps_report.push(EpisodeSteps {
                uid: uid.clone(),
                start_s: self.secs(t0),
                ticks: ticks.len() as u64,
                steps: kept.len() as u64,
                dropped: (ticks.len() - kept.len()) as u64,
                episodes: 0,
            });
            // Runs of consecutive kept ticks: with `split_at_drops`, each its own episode, so
            // no frame's neighbours (history, action chunks) reach across a drop.
            let runs: Vec<&[usize]> = if m.episodes.split_at_drops {
                kept.chunk_by(|a, b| b - a == 1).collect()
            } else if kept.is_empty() {
                Vec::new()
            } else {
                vec![&kept[..]]
            };
            for (part, run) in runs.iter().enumerate() {
                let uid = match runs.len() {
                    1 => uid.clone(),
                    _ => format!("{uid}-{part}"),
                };
                let span = if part == 0 { (*lo, *hi) } else { (0, 0) };
                let ep = self.build(
                    recording_uid,
                    file_blake3,
                    &uid,
                    &ticks,
                    run,
                    &picks,
                    span,
                    &mut cams,
                    &mut png_cache,
                )?;
                episodes.push(ep);
            }
            if let Some(last) = steps_report.last_mut() {
                last.episodes = runs.len() as u64;
            }
        }
        if episodes.is_empty() {
            return Err(IngestError::NoSteps {
                at: Box::new(Location::file(self.label)),
                reason: format!(
                    "{} control tick(s), none with every required stream within its staleness limit ({})",
                    all_ticks,
                    if dropped_by.is_empty() {
                        "the streams never overlap".to_string()
                    } else {
                        dropped_by
                            .iter()
                            .map(|(k, v)| format!("{k}: {v} stale"))
                            .collect::<Vec<_>>()
                            .join(", ")
                    }
                ),
            });
        }
        let report = self.report(
            file_blake3,
            &tallies,
            &cams,
            steps_report,
            all_ticks,
            all_kept,
            dropped_by,
            &segments,
        );
        Ok(Imported { episodes, report })
    }

    fn secs(&self, t: Ns) -> f64 {
        (t - self.file.origin) as f64 / 1e9
    }

    /// Episode spans `[lo, hi)` in ns.
    fn segments(&self) -> Vec<(Ns, Ns)> {
        let m = self.m();
        let times_of = |kind: Kind| {
            self.roles
                .iter()
                .position(|r| r.kind == kind)
                .map(|i| &self.file.samples[i].times)
        };
        match m.episodes.split {
            Split::File => vec![(Ns::MIN, Ns::MAX)],
            Split::Marker => {
                let marks = times_of(Kind::Marker).expect("a marker role");
                let mut marks = marks.clone();
                marks.dedup();
                marks
                    .iter()
                    .enumerate()
                    .map(|(i, &t)| (t, marks.get(i + 1).copied().unwrap_or(Ns::MAX)))
                    .collect()
            }
            Split::Gap => {
                let t = times_of(Kind::State(0)).expect("state[0]");
                let gap = (m.episodes.gap_s.expect("checked") * 1e9) as Ns;
                let mut out = Vec::new();
                let mut lo = Ns::MIN;
                for w in t.windows(2) {
                    if w[1] - w[0] > gap {
                        out.push((lo, w[0] + 1));
                        lo = w[1];
                    }
                }
                out.push((lo, Ns::MAX));
                out
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        &self,
        recording_uid: &str,
        file_blake3: &str,
        uid: &str,
        ticks: &[Ns],
        kept: &[usize],
        picks: &HashMap<usize, Vec<usize>>,
        span: (Ns, Ns),
        cams: &mut [CameraTally],
        png_cache: &mut HashMap<(usize, usize), (Vec<u8>, CameraSpec)>,
    ) -> Result<Episode, IngestError> {
        let m = self.m();
        let n = kept.len();
        // Times count from the episode's first step.
        let t0 = ticks[kept[0]];
        let mut states = Vec::new();
        let mut actions = Vec::new();
        let mut state_names = Vec::new();
        let (mut state_dim, mut action_dim) = (0, 0);
        for (i, role) in self.roles.iter().enumerate() {
            let is_state = matches!(role.kind, Kind::State(_));
            if !matches!(role.kind, Kind::State(_) | Kind::Action(_)) {
                continue;
            }
            let s = &self.file.samples[i];
            if is_state {
                state_dim += s.width;
                state_names.extend(self.labels(role, s.width)?);
            } else {
                action_dim += s.width;
            }
        }
        states.reserve(n * state_dim);
        actions.reserve(n * action_dim);
        for &k in kept {
            for (i, role) in self.roles.iter().enumerate() {
                let out = match role.kind {
                    Kind::State(_) => &mut states,
                    Kind::Action(_) => &mut actions,
                    _ => continue,
                };
                let s = &self.file.samples[i];
                let j = picks[&i][k];
                out.extend(
                    s.values[j * s.width..(j + 1) * s.width]
                        .iter()
                        .map(|&v| v as f32),
                );
            }
        }
        let flag_at = |kind: Kind, k: usize| -> Option<bool> {
            let i = self.roles.iter().position(|r| r.kind == kind)?;
            let s = &self.file.samples[i];
            Some(s.values[picks[&i][k] * s.width] != 0.0)
        };
        let actor_kind = self
            .roles
            .iter()
            .find_map(|r| matches!(r.kind, Kind::Actor { .. }).then_some(r.kind));
        let actors: Vec<Actor> = kept
            .iter()
            .map(|&k| match (actor_kind, &m.actor) {
                (Some(kind @ Kind::Actor { expert_when }), _) => {
                    if flag_at(kind, k) == Some(expert_when) {
                        Actor::Expert
                    } else {
                        Actor::Policy
                    }
                }
                (_, ActorSource::Constant(c)) if c == "policy" => Actor::Policy,
                _ => Actor::Expert,
            })
            .collect();
        let rewards: Vec<f32> = kept
            .iter()
            .map(|&k| {
                self.roles
                    .iter()
                    .position(|r| r.kind == Kind::Reward)
                    .map_or(0.0, |i| self.file.samples[i].values[picks[&i][k]] as f32)
            })
            .collect();
        let success: Vec<bool> = kept
            .iter()
            .map(|&k| match &m.success {
                Some(SuccessSource::Constant(b)) => *b,
                Some(SuccessSource::Topic(_)) => flag_at(Kind::Success, k).unwrap_or(false),
                None => false,
            })
            .collect();
        let timestamps: Vec<f64> = kept.iter().map(|&k| (ticks[k] - t0) as f64 / 1e9).collect();
        let mut cameras = BTreeMap::new();
        let mut specs = Vec::new();
        for (i, role) in self.roles.iter().enumerate() {
            let Kind::Camera(c) = role.kind else { continue };
            let name = m.cameras[c].name.clone();
            let s = &self.file.samples[i];
            let tally = &mut cams[c];
            tally.in_span += {
                let (lo, hi) = span;
                (s.times.partition_point(|x| *x < hi) - s.times.partition_point(|x| *x < lo)) as u64
            };
            let mut frames = Vec::with_capacity(n);
            let mut prev = usize::MAX;
            let mut spec: Option<CameraSpec> = None;
            for &k in kept {
                let j = picks[&i][k];
                tally.offsets_s.push((s.times[j] - ticks[k]) as f64 / 1e9);
                if j == prev {
                    tally.repeating += 1;
                } else {
                    tally.used += 1;
                }
                prev = j;
                let at = || {
                    Box::new(
                        Location::file(self.label)
                            .with_channel(role.topic.clone())
                            .with_field("data"),
                    )
                };
                let bad = |reason: String| IngestError::BadMessage {
                    at: at(),
                    message: j as u64,
                    reason: format!("{}: {reason}", role.name),
                };
                let (bytes, fspec) = match png_cache.get(&(i, j)) {
                    Some(hit) => hit.clone(),
                    None => {
                        let frame = match (&s.frames[j], &s.pending) {
                            (Frame::Pending(data), Some((codec, raw))) => {
                                let msg = codec.decode(data).map_err(bad)?;
                                Cow::Owned(
                                    frame_of(&msg, *raw)
                                        .map_err(|(f, r)| bad(format!("{f}: {r}")))?,
                                )
                            }
                            (f, _) => Cow::Borrowed(f),
                        };
                        let encoded = image::encode(&frame).map_err(bad)?;
                        let sp = image::frame_spec(&name, &frame, &encoded).map_err(bad)?;
                        if tally.encoding.is_empty() {
                            tally.encoding = image::source_encoding(&frame);
                        }
                        png_cache.insert((i, j), (encoded.clone(), sp.clone()));
                        (encoded, sp)
                    }
                };
                match &spec {
                    None => {
                        tally.width = fspec.width;
                        tally.height = fspec.height;
                        tally.format = match fspec.format {
                            crate::ImageFormat::Png => "png".into(),
                            crate::ImageFormat::Jpeg => "jpeg".into(),
                        };
                        spec = Some(fspec);
                    }
                    Some(first) if *first != fspec => {
                        return Err(IngestError::BadMessage {
                            at: at(),
                            message: j as u64,
                            reason: format!(
                                "{}: frame is {}x{} {:?}, the episode's first was {}x{} {:?}",
                                role.name,
                                fspec.width,
                                fspec.height,
                                fspec.format,
                                first.width,
                                first.height,
                                first.format
                            ),
                        })
                    }
                    _ => {}
                }
                frames.push(bytes);
            }
            let spec = spec.expect("at least one step");
            specs.push(spec.clone());
            cameras.insert(name, CameraFrames { spec, frames });
        }
        let task = self.text(&m.task, Kind::Task, "task", t0)?;
        let instruction = match &m.instruction {
            Some(t) => self.text(t, Kind::Instruction, "instruction", t0)?,
            None => task.clone(),
        };
        let meta = EpisodeMeta {
            task,
            instruction,
            fps: m.fps,
            robot_type: m.robot_type.clone(),
            source: m.source.clone(),
            policy: m.meta.policy.clone(),
            expert_kind: m.meta.expert_kind.clone(),
            operator_id: m.meta.operator_id.clone(),
            schedule: m.meta.schedule.clone(),
            state_dim,
            action_dim,
            cameras: specs,
            state_names,
            extra: serde_json::json!({
                // Content only (no file name): the same bytes under another name are the same
                // recording, and its name is in the commit's import report.
                "import": {
                    "file_blake3": file_blake3,
                    "mapping": m.name,
                    "mapping_blake3": self.lm.digest,
                    "start_s": self.secs(t0),
                }
            }),
            success: success.iter().any(|s| *s),
            end_reason: "import".into(),
        };
        let mut ep = Episode {
            recording_uid: recording_uid.into(),
            uid: uid.into(),
            content_hash: [0; 32],
            meta,
            timestamps,
            states,
            actions,
            expert_latency_s: vec![0.0; n],
            actors,
            rewards,
            success,
            cameras,
        };
        ep.content_hash = content_hash(file_blake3, uid, &ep);
        Ok(ep)
    }

    fn labels(&self, role: &Role, width: usize) -> Result<Vec<String>, IngestError> {
        let labels: Vec<String> = if !role.labels.is_empty() {
            role.labels.clone()
        } else if !role.names.is_empty() {
            role.names.clone()
        } else if !role.index.is_empty() {
            role.index
                .iter()
                .map(|i| format!("{}[{i}]", role.paths[0]))
                .collect()
        } else if role.paths.len() == 1 && width > 1 {
            (0..width)
                .map(|i| format!("{}[{i}]", role.paths[0]))
                .collect()
        } else if role.paths.len() == width {
            role.paths.clone()
        } else {
            (0..width).map(|i| format!("{}.{i}", role.name)).collect()
        };
        if labels.len() != width {
            return Err(IngestError::FieldMismatch {
                at: Box::new(
                    Location::file(self.label)
                        .with_channel(role.topic.clone())
                        .with_field("labels"),
                ),
                schema: self
                    .file
                    .topics
                    .get(&role.topic)
                    .map(|t| t.schema.clone())
                    .unwrap_or_default(),
                reason: format!("{}: {} labels for {width} values", role.name, labels.len()),
            });
        }
        Ok(labels)
    }

    fn text(&self, t: &Text, kind: Kind, key: &str, t0: Ns) -> Result<String, IngestError> {
        match t {
            Text::Constant(s) => Ok(s.clone()),
            Text::Topic(_) => {
                let i = self
                    .roles
                    .iter()
                    .position(|r| r.kind == kind)
                    .expect("a text role");
                let s = &self.file.samples[i];
                let at = s.times.partition_point(|x| *x <= t0);
                Ok(s.texts[at.saturating_sub(1)].clone())
            }
            Text::Metadata(TextMetadata { metadata, key: k }) => self
                .file
                .metadata
                .get(metadata)
                .and_then(|md| md.get(k))
                .cloned()
                .ok_or_else(|| IngestError::MissingTopic {
                    at: Box::new(Location::file(self.label).with_field(key)),
                    role: key.into(),
                    reason: format!("no metadata record {metadata:?} with key {k:?}"),
                }),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn report(
        &self,
        file_blake3: &str,
        tallies: &[StreamTally],
        cams: &[CameraTally],
        episodes: Vec<EpisodeSteps>,
        ticks: u64,
        steps: u64,
        dropped_by: BTreeMap<String, u64>,
        _segments: &[(Ns, Ns)],
    ) -> ImportReport {
        let m = self.m();
        let mut roles_of: HashMap<&str, Vec<String>> = HashMap::new();
        for r in self.roles {
            roles_of.entry(&r.topic).or_default().push(r.name.clone());
        }
        let topics = self
            .file
            .topics
            .iter()
            .map(|(topic, st)| {
                topic_report(topic, st, roles_of.get(topic.as_str()), self.file.origin)
            })
            .collect();
        let streams = self
            .roles
            .iter()
            .zip(tallies)
            .filter(|(r, _)| r.staleness.is_some())
            .map(|(r, t)| {
                let mut s = t.staleness_s.clone();
                s.sort_by(f64::total_cmp);
                StreamReport {
                    role: r.name.clone(),
                    topic: r.topic.clone(),
                    max_staleness_s: r.staleness.expect("aligned"),
                    staleness_p50_s: align::percentile(&s, 0.5),
                    staleness_p95_s: align::percentile(&s, 0.95),
                    staleness_max_s: s.last().copied(),
                    stale_ticks: t.stale,
                }
            })
            .collect();
        let cameras = m
            .cameras
            .iter()
            .zip(cams)
            .map(|(c, t)| CameraAlignment {
                name: c.name.clone(),
                topic: c.topic.clone(),
                width: t.width,
                height: t.height,
                format: t.format.clone(),
                encoding: t.encoding.clone(),
                offset_mean_s: (!t.offsets_s.is_empty())
                    .then(|| t.offsets_s.iter().sum::<f64>() / t.offsets_s.len() as f64),
                offset_max_abs_s: t.offsets_s.iter().map(|o| o.abs()).max_by(f64::total_cmp),
                frames_in_span: t.in_span,
                frames_used: t.used,
                steps_repeating: t.repeating,
                frames_unused: t.in_span.saturating_sub(t.used),
            })
            .collect();
        ImportReport {
            file: self.label.display().to_string(),
            file_blake3: file_blake3.into(),
            mapping: m.name.clone(),
            mapping_blake3: self.lm.digest.clone(),
            fps: m.fps,
            rule: match m.alignment.rule {
                Rule::Previous => "previous".into(),
                Rule::Nearest => "nearest".into(),
            },
            max_staleness_s: m.alignment.max_staleness_s,
            topics,
            streams,
            cameras,
            episodes,
            ticks,
            steps,
            dropped: ticks - steps,
            dropped_by,
        }
    }
}

/// BLAKE3 over the file, the episode's uid in it and every value it holds. Not the mapping
/// itself, nor `meta.extra` (provenance: the mapping's name and digest): a mapping edited
/// without changing what it makes of the file (a comment, a rename) imports the same content.
fn content_hash(file: &str, uid: &str, ep: &Episode) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    h.update(b"collab.import.v1\0");
    h.update(file.as_bytes());
    h.update(uid.as_bytes());
    let meta = EpisodeMeta {
        extra: serde_json::Value::Null,
        ..ep.meta.clone()
    };
    h.update(serde_json::to_string(&meta).unwrap_or_default().as_bytes());
    for t in &ep.timestamps {
        h.update(&t.to_le_bytes());
    }
    for v in ep.states.iter().chain(&ep.actions).chain(&ep.rewards) {
        h.update(&v.to_le_bytes());
    }
    h.update(&ep.actors.iter().map(|a| a.code() as u8).collect::<Vec<_>>());
    h.update(&ep.success.iter().map(|s| u8::from(*s)).collect::<Vec<_>>());
    for cam in ep.cameras.values() {
        for f in &cam.frames {
            h.update(&(f.len() as u64).to_le_bytes());
            h.update(f);
        }
    }
    *h.finalize().as_bytes()
}
