//! `collab-data registry`: the model registry from the command line. One function per
//! subcommand; the tables are in `print.rs`; every command takes `--json`.

pub(crate) mod print;
pub(crate) use print::resolved_json;

use super::output::{outln, print_json};
use collab_registry::gate::{self, Rules};
use collab_registry::{current_user, parse_evaluation, ModelRef, Outcome, Registry, Selector};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The registry directory (registry.db + artifacts/).
    #[arg(
        long,
        global = true,
        env = "COLLAB_REGISTRY",
        default_value = "registry"
    )]
    pub registry: PathBuf,
    /// The registry's PostgreSQL database (`postgres://user[:password]@host[:port]/db`): its
    /// records live there and its artifacts in the registry directory. Default: SQLite in
    /// the registry directory.
    #[arg(
        long,
        global = true,
        env = "COLLAB_REGISTRY_DATABASE",
        hide_env_values = true,
        value_name = "URL"
    )]
    pub database: Option<String>,
    /// Keep the registry's artifacts on S3 too (`s3://bucket/prefix`; settings from the
    /// AWS_* environment): `register` uploads each new one, and `resolve`/`fetch` download
    /// (and verify) one the registry directory lacks. Default: the registry directory only.
    #[arg(
        long,
        global = true,
        env = "COLLAB_REGISTRY_ARTIFACTS",
        value_name = "URL"
    )]
    pub artifacts: Option<String>,
    /// Print JSON instead of a table.
    #[arg(long, global = true)]
    pub json: bool,
    /// Who is acting, for the audit log (default: $COLLAB_USER, else $USER).
    #[arg(long, global = true)]
    pub user: Option<String>,
    #[command(subcommand)]
    pub command: Cmd,
}

#[derive(Debug, clap::Subcommand)]
pub enum Cmd {
    /// Every model: versions, aliases.
    Ls,
    /// A model (its versions), or one version in full.
    Show {
        #[arg(value_name = "NAME[@VERSION|@ALIAS]")]
        target: String,
    },
    /// Copy a checkpoint folder in as the model's next version; prints the version.
    Register {
        name: String,
        /// A `collab train` checkpoint folder (model.safetensors, config.json, lineage.json).
        #[arg(long)]
        checkpoint: PathBuf,
    },
    /// The version an alias or number means, after checking its artifact.
    Resolve {
        #[arg(value_name = "NAME@ALIAS|NAME@VERSION")]
        target: ModelRefArg,
    },
    /// Copy a version's checkpoint out to a new folder, hashing every byte.
    Fetch {
        target: ModelRefArg,
        /// The folder to create.
        #[arg(long)]
        to: PathBuf,
    },
    /// A version's evaluations.
    Evaluations { target: ModelRefArg },
    /// Record a `collab evaluate --out` results file against a version.
    AddEvaluation {
        target: ModelRefArg,
        #[arg(long)]
        results: PathBuf,
    },
    /// Decide whether a version may take an alias from its holder (stores the decision,
    /// moves nothing). Exit 0 on pass, 1 on fail or refusal.
    Gate {
        target: ModelRefArg,
        /// NAME@ALIAS: the alias whose holder is the incumbent.
        #[arg(long)]
        against: ModelRefArg,
        /// The rules (TOML); default: the registry's gate.toml, else the built-in rules.
        #[arg(long)]
        rules: Option<PathBuf>,
    },
    /// Move an alias to a version if the gate passes (exit 1 if it does not).
    Promote {
        target: ModelRefArg,
        /// The alias to move (production, candidate, ...).
        #[arg(long)]
        to: String,
        #[arg(long)]
        rules: Option<PathBuf>,
        /// Skip the gate (needs --reason; audited as forced).
        #[arg(long, requires = "reason")]
        force: bool,
        #[arg(long)]
        reason: Option<String>,
    },
    /// Move an alias back to its previous holder (audited).
    Rollback {
        name: String,
        #[arg(long)]
        alias: String,
        #[arg(long)]
        reason: Option<String>,
    },
    /// The audit log of a model's alias moves.
    History {
        name: String,
        #[arg(long)]
        alias: Option<String>,
    },
    /// A stored gate decision, re-checked from its evidence.
    Decision { id: i64 },
    /// Where a version came from: parents, dataset version, episodes, sources, operators.
    Lineage { target: ModelRefArg },
}

/// clap wrapper so a bad reference is a usage error naming the forms.
#[derive(Debug, Clone)]
pub struct ModelRefArg(pub ModelRef);

impl std::str::FromStr for ModelRefArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        s.parse::<ModelRef>()
            .map(ModelRefArg)
            .map_err(|e| e.to_string())
    }
}

fn rules_for(reg: &Registry, path: &Option<PathBuf>) -> anyhow::Result<Rules> {
    Ok(match path {
        Some(p) => Rules::load(p)?,
        None => reg.default_rules()?,
    })
}

fn alias_of(r: &ModelRef, flag: &str) -> anyhow::Result<String> {
    match &r.selector {
        Selector::Alias(a) => Ok(a.clone()),
        _ => anyhow::bail!(
            "{flag} {r}: expected NAME@ALIAS (the alias whose holder is the incumbent)"
        ),
    }
}

/// Opens (`create`: creating it if needed) the registry, with its remote artifacts if given.
fn open(
    dir: &std::path::Path,
    db: Option<&str>,
    artifacts: Option<&str>,
    create: bool,
) -> anyhow::Result<Registry> {
    let reg = if create {
        Registry::create_with_database(dir, db)?
    } else {
        Registry::open_with_database(dir, db)?
    };
    Ok(match artifacts {
        None => reg,
        Some(url) => reg.with_remote_artifacts(remote_artifacts(url)?),
    })
}

/// The S3 remote of `--artifacts URL` (settings from the AWS_* environment).
fn remote_artifacts(url: &str) -> anyhow::Result<collab_curate::remote::Remote> {
    use collab_curate::remote::{Remote, RemoteSettings, RemoteUrl};
    let parsed: RemoteUrl = url
        .parse()
        .map_err(|e| anyhow::anyhow!("--artifacts {url}: {e}"))?;
    Ok(Remote::s3(&parsed, &RemoteSettings::from_env())?)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match run_command(args) {
        // The gate could not decide (or the alias already holds it): a "no", exit 1.
        Err(e)
            if matches!(
                e.downcast_ref::<collab_registry::RegistryError>(),
                Some(collab_registry::RegistryError::GateRefused(_))
            ) =>
        {
            eprintln!("refused: {e}");
            Ok(ExitCode::from(1))
        }
        other => other,
    }
}

fn run_command(args: Args) -> anyhow::Result<ExitCode> {
    let user = args.user.clone().unwrap_or_else(current_user);
    let json = args.json;
    let dir = &args.registry;
    let db = args.database.as_deref();
    let arts = args.artifacts.as_deref();
    match args.command {
        Cmd::Ls => {
            let models = open(dir, db, arts, false)?.models()?;
            if json {
                print_json(&models)?;
            } else {
                outln!("{}", print::models(&models))?;
            }
        }
        Cmd::Show { target } => {
            let reg = open(dir, db, arts, false)?;
            let r: ModelRef = target.parse()?;
            if target.contains('@') {
                let v = reg.version(&r)?;
                let evals = reg.evaluations(&r)?;
                if json {
                    print_json(
                        &json!({"version": v, "evaluations": print::eval_summaries(&evals)}),
                    )?;
                } else {
                    outln!("{}", print::version_detail(&v, &evals))?;
                }
            } else {
                let model = reg.model(&r.name)?;
                let versions = reg.versions(&r.name)?;
                if json {
                    print_json(&json!({"model": model, "versions": versions}))?;
                } else {
                    outln!("{}", print::versions(&model, &versions))?;
                }
            }
        }
        Cmd::Register { name, checkpoint } => {
            let mut reg = open(dir, db, arts, true)?;
            let v = reg.register(&name, &checkpoint, &user)?;
            if json {
                print_json(&v)?;
            } else {
                outln!("{}@{}", v.model, v.version)?;
                eprintln!(
                    "registered {}@{} (weights sha256 {}, {}, artifact {})",
                    v.model,
                    v.version,
                    v.weights_sha256,
                    v.dataset
                        .as_ref()
                        .map_or("no dataset".into(), |d| d.display()),
                    v.uri
                );
            }
        }
        Cmd::Resolve { target } => {
            let res = open(dir, db, arts, false)?.resolve(&target.0)?;
            if json {
                print_json(&print::resolved_json(&res))?;
            } else {
                outln!("{}", print::resolved(&res))?;
            }
        }
        Cmd::Fetch { target, to } => {
            let res = open(dir, db, arts, false)?.fetch(&target.0, &to)?;
            if json {
                print_json(&print::resolved_json(&res))?;
            } else {
                outln!("{}", to.display())?;
            }
        }
        Cmd::Evaluations { target } => {
            let evals = open(dir, db, arts, false)?.evaluations(&target.0)?;
            if json {
                print_json(&evals)?;
            } else {
                outln!("{}", print::evaluations(&evals))?;
            }
        }
        Cmd::AddEvaluation { target, results } => {
            let mut reg = open(dir, db, arts, false)?;
            let text = std::fs::read_to_string(&results)
                .map_err(|e| anyhow::anyhow!("{}: {e}", results.display()))?;
            let ev = parse_evaluation(&text, &results.display().to_string(), &user)?;
            let stored = reg.add_evaluation(&target.0, &ev)?;
            if json {
                print_json(&print::eval_summaries(std::slice::from_ref(&stored)))?;
            } else {
                outln!(
                    "recorded evaluation {} of {}@{} ({}, {} episodes, {})",
                    stored.id,
                    stored.model,
                    stored.version,
                    stored.setting(),
                    stored.episodes.len(),
                    stored.status.as_str()
                )?;
            }
        }
        Cmd::Gate {
            target,
            against,
            rules,
        } => {
            let mut reg = open(dir, db, arts, false)?;
            if against.0.name != target.0.name {
                anyhow::bail!(
                    "--against {}: the incumbent must be an alias of model {:?}",
                    against.0,
                    target.0.name
                );
            }
            let alias = alias_of(&against.0, "--against")?;
            let rules = rules_for(&reg, &rules)?;
            let d = reg.gate(&target.0, &alias, &rules, &user)?;
            if json {
                print_json(&d)?;
            } else {
                outln!("{}", print::decision(&d))?;
            }
            return Ok(exit_for(d.outcome));
        }
        Cmd::Promote {
            target,
            to,
            rules,
            force,
            reason,
        } => {
            let mut reg = open(dir, db, arts, false)?;
            let p = if force {
                reg.force(&target.0, &to, &user, reason.as_deref().unwrap_or(""))?
            } else {
                let rules = rules_for(&reg, &rules)?;
                reg.promote(&target.0, &to, &rules, &user)?
            };
            if json {
                print_json(&p)?;
            } else {
                outln!("{}", print::decision(&p.decision))?;
                match &p.event {
                    Some(e) => outln!("{}", print::event_line(e))?,
                    None => outln!("{} stays where it was", to)?,
                }
            }
            return Ok(exit_for(p.decision.outcome));
        }
        Cmd::Rollback {
            name,
            alias,
            reason,
        } => {
            let mut reg = open(dir, db, arts, false)?;
            let e = reg.rollback(&name, &alias, &user, reason.as_deref().unwrap_or(""))?;
            if json {
                print_json(&e)?;
            } else {
                outln!("{}", print::event_line(&e))?;
            }
        }
        Cmd::History { name, alias } => {
            let events = open(dir, db, arts, false)?.history(&name, alias.as_deref())?;
            if json {
                print_json(&events)?;
            } else {
                outln!("{}", print::history(&events))?;
            }
        }
        Cmd::Decision { id } => {
            let d = open(dir, db, arts, false)?.decision(id)?;
            let recheck =
                gate::recheck(&d.evidence).map_err(|e| anyhow::anyhow!("decision {id}: {e}"))?;
            let agrees = recheck.as_ref().map(|j| j.outcome == d.outcome);
            if json {
                print_json(&json!({"decision": d, "recheck": recheck, "recheck_agrees": agrees}))?;
            } else {
                outln!("{}", print::decision(&d))?;
                match agrees {
                    Some(true) => outln!(
                        "re-checked from the stored evidence: {}",
                        d.outcome.as_str()
                    )?,
                    Some(false) => outln!(
                        "re-checked from the stored evidence: {} (stored: {})",
                        recheck.map_or("?", |j| j.outcome.as_str()),
                        d.outcome.as_str()
                    )?,
                    None => outln!(
                        "nothing to re-check: the gate did not judge ({})",
                        d.outcome.as_str()
                    )?,
                }
            }
            if agrees == Some(false) {
                return Ok(ExitCode::from(1));
            }
        }
        Cmd::Lineage { target } => {
            let l = open(dir, db, arts, false)?.lineage(&target.0)?;
            if json {
                print_json(&l)?;
            } else {
                outln!("{}", print::lineage(&l))?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Exit 0 when the alias may move (or moved), 1 when the gate failed or refused.
fn exit_for(outcome: Outcome) -> ExitCode {
    if outcome.moves() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
