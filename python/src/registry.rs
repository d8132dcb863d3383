//! `collab._core.Registry`: the model registry (collab-registry) for Python. Thin like the
//! rest of the core: it parses references, serializes the crate's records to plain dicts and
//! lists (through serde_json) and maps `RegistryError` to the exceptions below.

use crate::{dataset_err, json_to_py, opt_py, CollabError, ERROR_ATTRS};
use collab_registry::{ModelRef, RegistryError as Error, Rules};
use pyo3::create_exception;
use pyo3::prelude::*;
use pyo3::types::PyType;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

create_exception!(
    collab._core,
    RegistryError,
    CollabError,
    "A model registry call failed. Attributes (None where they do not apply): `kind` (a \
     stable machine-readable name), `path` (the file or folder at fault; also `file`), \
     `line` (of a rules file), `model`, `version`, `alias`, `sha256`."
);
create_exception!(
    collab._core,
    NotFoundError,
    RegistryError,
    "The registry has no such thing: no registry in the folder, or an unknown model, version \
     or alias."
);
create_exception!(
    collab._core,
    NoRegistryError,
    NotFoundError,
    "The folder holds no registry (kind `no_registry`; open it with create=True)."
);
create_exception!(
    collab._core,
    UnknownModelError,
    NotFoundError,
    "No model of that name (kind `unknown_model`)."
);
create_exception!(
    collab._core,
    UnknownVersionError,
    NotFoundError,
    "The model has no such version (kind `unknown_version`)."
);
create_exception!(
    collab._core,
    UnknownAliasError,
    NotFoundError,
    "The model has no such alias (kind `unknown_alias`)."
);
create_exception!(
    collab._core,
    BadRefError,
    RegistryError,
    "A malformed model reference, model name or alias (kind `bad_ref` or `bad_name`)."
);
create_exception!(
    collab._core,
    BadCheckpointError,
    RegistryError,
    "The folder is not a `collab train` checkpoint (kind `bad_checkpoint`; `path`)."
);
create_exception!(
    collab._core,
    ArtifactCorruptError,
    RegistryError,
    "The registry's copy of a checkpoint no longer matches what was registered (kind \
     `artifact_corrupt`; `path`, `sha256`)."
);
create_exception!(
    collab._core,
    BadEvaluationError,
    RegistryError,
    "Results that cannot be recorded: not a collab.evaluation.v1 file, or results of other \
     weights than the version's (kind `bad_evaluation`; `path`)."
);
create_exception!(
    collab._core,
    BadRulesError,
    RegistryError,
    "A gate rules file that does not parse or holds a bad value (kind `bad_rules`; `path`, \
     `line`)."
);
create_exception!(
    collab._core,
    GateRefusedError,
    RegistryError,
    "The gate would not decide or move the alias (kind `gate_refused`): the candidate holds \
     it already, a forced promotion has no reason, or the alias kept moving."
);
create_exception!(
    collab._core,
    RollbackError,
    RegistryError,
    "The alias cannot be rolled back (kind `rollback`; `model`)."
);

/// The attributes a RegistryError has beyond CollabError's.
const REGISTRY_ATTRS: [&str; 6] = ["path", "line", "model", "version", "alias", "sha256"];

type TypeFn = for<'py> fn(Python<'py>) -> Bound<'py, PyType>;

/// Every exception class of this module, by the name `collab._core` exports it under.
pub(crate) const CLASSES: [(&str, TypeFn); 13] = [
    ("RegistryError", |py| py.get_type::<RegistryError>()),
    ("NotFoundError", |py| py.get_type::<NotFoundError>()),
    ("NoRegistryError", |py| py.get_type::<NoRegistryError>()),
    ("UnknownModelError", |py| py.get_type::<UnknownModelError>()),
    ("UnknownVersionError", |py| {
        py.get_type::<UnknownVersionError>()
    }),
    ("UnknownAliasError", |py| py.get_type::<UnknownAliasError>()),
    ("BadRefError", |py| py.get_type::<BadRefError>()),
    ("BadCheckpointError", |py| {
        py.get_type::<BadCheckpointError>()
    }),
    ("ArtifactCorruptError", |py| {
        py.get_type::<ArtifactCorruptError>()
    }),
    ("BadEvaluationError", |py| {
        py.get_type::<BadEvaluationError>()
    }),
    ("BadRulesError", |py| py.get_type::<BadRulesError>()),
    ("GateRefusedError", |py| py.get_type::<GateRefusedError>()),
    ("RollbackError", |py| py.get_type::<RollbackError>()),
];

/// What one error says where: its kind, class and the attributes that apply.
#[derive(Default)]
struct Fields {
    path: Option<String>,
    line: Option<usize>,
    model: Option<String>,
    version: Option<i64>,
    alias: Option<String>,
    sha256: Option<String>,
}

fn path_str(p: &Path) -> Option<String> {
    Some(p.display().to_string())
}

/// `RegistryError` -> the Python exception of its kind, with its attributes set.
pub(crate) fn registry_err(py: Python<'_>, e: Error) -> PyErr {
    let e = match e {
        Error::Dataset(inner) => return dataset_err(py, inner),
        other => other,
    };
    let mut f = Fields::default();
    let (kind, ty): (&str, Bound<'_, PyType>) = match &e {
        Error::NoRegistry(p) => {
            f.path = path_str(p);
            ("no_registry", py.get_type::<NoRegistryError>())
        }
        Error::SchemaTooNew { path, .. } => {
            f.path = path_str(path);
            ("schema_too_new", py.get_type::<RegistryError>())
        }
        Error::Migration { path, .. } => {
            f.path = path_str(path);
            ("migration", py.get_type::<RegistryError>())
        }
        Error::UnknownModel(m) => {
            f.model = Some(m.clone());
            ("unknown_model", py.get_type::<UnknownModelError>())
        }
        Error::UnknownVersion { model, version, .. } => {
            f.model = Some(model.clone());
            f.version = Some(*version);
            ("unknown_version", py.get_type::<UnknownVersionError>())
        }
        Error::UnknownAlias { model, alias, .. } => {
            f.model = Some(model.clone());
            f.alias = Some(alias.clone());
            ("unknown_alias", py.get_type::<UnknownAliasError>())
        }
        Error::BadRef(_) => ("bad_ref", py.get_type::<BadRefError>()),
        Error::BadName { .. } => ("bad_name", py.get_type::<BadRefError>()),
        Error::BadCheckpoint { path, .. } => {
            f.path = path_str(path);
            ("bad_checkpoint", py.get_type::<BadCheckpointError>())
        }
        Error::ArtifactCorrupt { path, sha256, .. } => {
            f.path = path_str(path);
            f.sha256 = Some(sha256.clone());
            ("artifact_corrupt", py.get_type::<ArtifactCorruptError>())
        }
        Error::RemoteArtifact { object, sha256, .. } => {
            f.path = Some(object.clone());
            f.sha256 = Some(sha256.clone());
            ("remote_artifact", py.get_type::<ArtifactCorruptError>())
        }
        Error::BadEvaluation { path, .. } => {
            f.path = Some(path.clone());
            ("bad_evaluation", py.get_type::<BadEvaluationError>())
        }
        Error::BadRules { path, line, .. } => {
            f.path = Some(path.clone());
            f.line = Some(*line);
            ("bad_rules", py.get_type::<BadRulesError>())
        }
        Error::Rollback { model, .. } => {
            f.model = Some(model.clone());
            ("rollback", py.get_type::<RollbackError>())
        }
        Error::GateRefused(_) => ("gate_refused", py.get_type::<GateRefusedError>()),
        Error::UnknownDecision(_) => ("unknown_decision", py.get_type::<NotFoundError>()),
        Error::Io { path, .. } => {
            f.path = path_str(path);
            ("io", py.get_type::<RegistryError>())
        }
        Error::Sqlite { path, .. } => {
            f.path = path_str(path);
            ("sqlite", py.get_type::<RegistryError>())
        }
        Error::Postgres { target, .. } => {
            f.path = Some(target.clone());
            ("postgres", py.get_type::<RegistryError>())
        }
        Error::Json { .. } => ("json", py.get_type::<RegistryError>()),
        Error::Dataset(_) => unreachable!("mapped to DatasetError above"),
    };
    let build = || -> PyResult<PyErr> {
        let value = ty.call1((e.to_string(),))?;
        for attr in ERROR_ATTRS {
            value.setattr(attr, py.None())?;
        }
        value.setattr("kind", kind)?;
        value.setattr("file", opt_py(py, f.path.clone()))?;
        value.setattr("path", opt_py(py, f.path))?;
        value.setattr("line", opt_py(py, f.line))?;
        value.setattr("model", opt_py(py, f.model))?;
        value.setattr("version", opt_py(py, f.version))?;
        value.setattr("alias", opt_py(py, f.alias))?;
        value.setattr("sha256", opt_py(py, f.sha256))?;
        Ok(PyErr::from_value(value))
    };
    build().unwrap_or_else(|e| e)
}

/// Adds the exception classes to the module (their extra attributes None on the classes).
pub(crate) fn add_exceptions(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let base = py.get_type::<RegistryError>();
    for attr in REGISTRY_ATTRS {
        base.setattr(attr, py.None())?;
    }
    for (name, ty) in CLASSES {
        m.add(name, ty(py))?;
    }
    m.add_function(pyo3::wrap_pyfunction!(check_model_name, m)?)?;
    m.add_function(pyo3::wrap_pyfunction!(parse_model_ref, m)?)?;
    Ok(())
}

/// A record as a plain Python object (dicts, lists, str, int, float, bool, None).
fn to_py<T: Serialize>(py: Python<'_>, value: &T) -> PyResult<Py<PyAny>> {
    let v = serde_json::to_value(value).map_err(|e| {
        registry_err(
            py,
            Error::Json {
                context: "serializing a registry record".into(),
                source: e,
            },
        )
    })?;
    json_to_py(py, &v)
}

/// A resolved version: the version's fields and `path`.
fn resolved_to_py(py: Python<'_>, r: &collab_registry::Resolved) -> PyResult<Py<PyAny>> {
    let mut v = serde_json::to_value(&r.version).map_err(|e| {
        registry_err(
            py,
            Error::Json {
                context: "serializing a version".into(),
                source: e,
            },
        )
    })?;
    if let serde_json::Value::Object(m) = &mut v {
        m.insert("path".into(), r.path.display().to_string().into());
    }
    json_to_py(py, &v)
}

fn who_of(user: Option<String>) -> String {
    user.unwrap_or_else(collab_registry::current_user)
}

/// Checks a model name (1-128 of `A-Z a-z 0-9 . _ -`, starting with a letter or digit);
/// raises BadRefError (kind `bad_name`) naming the rule.
#[pyfunction]
pub(crate) fn check_model_name(py: Python<'_>, name: &str) -> PyResult<()> {
    collab_registry::model_ref::check_model_name(name).map_err(|e| registry_err(py, e))
}

/// A model reference parsed: `{"name", "version": int | None, "alias": str | None}` (both
/// None: the newest version). Raises BadRefError.
#[pyfunction]
pub(crate) fn parse_model_ref(py: Python<'_>, r#ref: &str) -> PyResult<Py<PyAny>> {
    let r = parse_ref(py, r#ref)?;
    let (version, alias) = match &r.selector {
        collab_registry::Selector::Latest => (None, None),
        collab_registry::Selector::Version(v) => (Some(*v), None),
        collab_registry::Selector::Alias(a) => (None, Some(a.clone())),
    };
    json_to_py(
        py,
        &serde_json::json!({"name": r.name, "version": version, "alias": alias}),
    )
}

/// A model registry folder (`registry.db` + `artifacts/`). Every method returns plain dicts
/// and lists (the records of collab-registry, as its JSON output has them) and raises
/// RegistryError or one of its subclasses. `user` defaults to $COLLAB_USER, else $USER.
#[pyclass(frozen, module = "collab._core")]
pub(crate) struct Registry {
    inner: Mutex<collab_registry::Registry>,
    dir: PathBuf,
}

impl Registry {
    /// Runs `f` on the registry without the GIL; maps its error.
    fn with<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut collab_registry::Registry) -> collab_registry::Result<T> + Send,
    ) -> PyResult<T> {
        let out = py.detach(|| {
            let mut reg = self.inner.lock().unwrap_or_else(|p| p.into_inner());
            f(&mut reg)
        });
        out.map_err(|e| registry_err(py, e))
    }
}

fn parse_ref(py: Python<'_>, r: &str) -> PyResult<ModelRef> {
    r.parse().map_err(|e| registry_err(py, e))
}

fn rules(py: Python<'_>, reg: &Registry, rules_path: Option<PathBuf>) -> PyResult<Rules> {
    match rules_path {
        Some(p) => Rules::load(&p).map_err(|e| registry_err(py, e)),
        None => reg.with(py, |r| r.default_rules()),
    }
}

#[pymethods]
impl Registry {
    /// Opens the registry in `dir` (NoRegistryError if there is none), or with create=True
    /// creates it if needed.
    #[new]
    #[pyo3(signature = (dir, create=false))]
    fn new(py: Python<'_>, dir: PathBuf, create: bool) -> PyResult<Self> {
        let reg = py
            .detach(|| {
                if create {
                    collab_registry::Registry::create(&dir)
                } else {
                    collab_registry::Registry::open(&dir)
                }
            })
            .map_err(|e| registry_err(py, e))?;
        Ok(Registry {
            dir: reg.dir().to_path_buf(),
            inner: Mutex::new(reg),
        })
    }

    /// The registry folder (absolute).
    #[getter]
    fn dir(&self) -> String {
        self.dir.display().to_string()
    }

    /// Every model: name, created_at, created_by, versions (count), aliases {alias: version}.
    fn models(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let v = self.with(py, |r| r.models())?;
        to_py(py, &v)
    }

    fn model(&self, py: Python<'_>, name: String) -> PyResult<Py<PyAny>> {
        let v = self.with(py, |r| r.model(&name))?;
        to_py(py, &v)
    }

    /// The model's versions, oldest first.
    fn versions(&self, py: Python<'_>, name: String) -> PyResult<Py<PyAny>> {
        let v = self.with(py, |r| r.versions(&name))?;
        to_py(py, &v)
    }

    /// The version a reference means (`NAME`, `NAME@3`, `NAME@production`, `NAME@latest`),
    /// without checking its artifact (see resolve).
    fn version(&self, py: Python<'_>, r#ref: &str) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let v = self.with(py, |reg| reg.version(&r))?;
        to_py(py, &v)
    }

    /// Copies the checkpoint folder in and records it as the model's next version.
    #[pyo3(signature = (name, checkpoint_dir, user=None))]
    fn register(
        &self,
        py: Python<'_>,
        name: String,
        checkpoint_dir: PathBuf,
        user: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let who = who_of(user);
        let v = self.with(py, |r| r.register(&name, &checkpoint_dir, &who))?;
        to_py(py, &v)
    }

    /// The version's fields and `path`, the registry's (read-only) copy of the checkpoint,
    /// after checking that copy (ArtifactCorruptError if it changed).
    fn resolve(&self, py: Python<'_>, r#ref: &str) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let v = self.with(py, |reg| reg.resolve(&r))?;
        resolved_to_py(py, &v)
    }

    /// Copies the version's checkpoint to the new folder `dest` (every byte hashed); the
    /// version's fields and `path` (= dest).
    fn fetch(&self, py: Python<'_>, r#ref: &str, dest: PathBuf) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let v = self.with(py, |reg| reg.fetch(&r, &dest))?;
        resolved_to_py(py, &v)
    }

    /// Records the `collab evaluate` results file (collab.evaluation.v1) against the
    /// version; BadEvaluationError if it evaluated other weights.
    #[pyo3(signature = (r#ref, results_path, user=None))]
    fn add_evaluation(
        &self,
        py: Python<'_>,
        r#ref: &str,
        results_path: PathBuf,
        user: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let who = who_of(user);
        let v = self.with(py, |reg| {
            let text = std::fs::read_to_string(&results_path).map_err(|source| Error::Io {
                path: results_path.clone(),
                source,
            })?;
            let eval = collab_registry::parse_evaluation(
                &text,
                &results_path.display().to_string(),
                &who,
            )?;
            reg.add_evaluation(&r, &eval)
        })?;
        to_py(py, &v)
    }

    /// The version's evaluations, oldest first, each with its per-episode outcomes.
    fn evaluations(&self, py: Python<'_>, r#ref: &str) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let v = self.with(py, |reg| reg.evaluations(&r))?;
        to_py(py, &v)
    }

    /// Runs the gate for `candidate` taking `alias` from its holder and stores the decision;
    /// moves nothing. Rules: the file `rules_path`, else the registry's gate.toml, else the
    /// built-in defaults.
    #[pyo3(signature = (candidate, alias, rules_path=None, user=None))]
    fn gate(
        &self,
        py: Python<'_>,
        candidate: &str,
        alias: String,
        rules_path: Option<PathBuf>,
        user: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, candidate)?;
        let rules = rules(py, self, rules_path)?;
        let who = who_of(user);
        let v = self.with(py, |reg| reg.gate(&r, &alias, &rules, &who))?;
        to_py(py, &v)
    }

    /// Runs the gate and moves `alias` to `candidate` if it passes: {"decision", "event"}
    /// (event None when the alias stayed). force=True skips the gate (audited; needs a
    /// reason).
    #[pyo3(signature = (candidate, alias, rules_path=None, force=false, reason=None, user=None))]
    #[allow(clippy::too_many_arguments)]
    fn promote(
        &self,
        py: Python<'_>,
        candidate: &str,
        alias: String,
        rules_path: Option<PathBuf>,
        force: bool,
        reason: Option<String>,
        user: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, candidate)?;
        let who = who_of(user);
        let v = if force {
            let reason = reason.unwrap_or_default();
            self.with(py, |reg| reg.force(&r, &alias, &who, &reason))?
        } else {
            let rules = rules(py, self, rules_path)?;
            self.with(py, |reg| reg.promote(&r, &alias, &rules, &who))?
        };
        to_py(py, &v)
    }

    /// Moves `alias` back to its previous holder; the audit entry.
    #[pyo3(signature = (name, alias, reason=None, user=None))]
    fn rollback(
        &self,
        py: Python<'_>,
        name: String,
        alias: String,
        reason: Option<String>,
        user: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let who = who_of(user);
        let why = reason.unwrap_or_default();
        let v = self.with(py, |reg| reg.rollback(&name, &alias, &who, &why))?;
        to_py(py, &v)
    }

    /// The audit log of the model's alias moves (of one alias), oldest first.
    #[pyo3(signature = (name, alias=None))]
    fn history(&self, py: Python<'_>, name: String, alias: Option<String>) -> PyResult<Py<PyAny>> {
        let v = self.with(py, |reg| reg.history(&name, alias.as_deref()))?;
        to_py(py, &v)
    }

    /// A stored gate decision with its evidence.
    fn decision(&self, py: Python<'_>, id: i64) -> PyResult<Py<PyAny>> {
        let v = self.with(py, |reg| reg.decision(id))?;
        to_py(py, &v)
    }

    /// The version, its ancestors and the dataset episodes it was trained on.
    fn lineage(&self, py: Python<'_>, r#ref: &str) -> PyResult<Py<PyAny>> {
        let r = parse_ref(py, r#ref)?;
        let v = self.with(py, |reg| reg.lineage(&r))?;
        to_py(py, &v)
    }

    fn __repr__(&self) -> String {
        format!("Registry({:?})", self.dir.display().to_string())
    }
}
