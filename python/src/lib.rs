//! `collab._core`: the native half of the `collab` Python package (pyo3). Thin: it converts
//! arguments and results, maps each crate's error enum to a Python exception, and calls the
//! Rust crates, which hold the logic. The model registry's class and exceptions are in
//! `registry.rs`.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyType};
use pyo3::IntoPyObjectExt;
use std::path::{Path, PathBuf};

mod registry;

// The module path makes `type(e).__module__ == "collab._core"` (and pickling find the class).
create_exception!(
    collab._core,
    CollabError,
    PyException,
    "Base class of the errors raised by collab's native core. Attributes: `kind` (a stable \
     machine-readable name), `file`, `channel`, `episode`, `step`, `field`; None where they \
     do not apply."
);
create_exception!(
    collab._core,
    IngestError,
    CollabError,
    "A recording was rejected; `file`, `channel`, `episode` and `step` say where."
);
create_exception!(
    collab._core,
    DatasetError,
    CollabError,
    "A dataset could not be read or written; `file`, `episode` and `field` say where."
);
create_exception!(
    collab._core,
    NoSuchVersionError,
    DatasetError,
    "The dataset's log has no such version (kind `no_such_version`)."
);
create_exception!(
    collab._core,
    LostRaceError,
    DatasetError,
    "Other writers committed first (kind `version_conflict`, or `too_many_retries` after \
     rebasing gave up): retrying the append is safe."
);
create_exception!(
    collab._core,
    EpisodeConflictError,
    DatasetError,
    "An episode with the identity of a committed one but other content (kind `episode_conflict`)."
);

/// The attributes every CollabError has (class attributes are None, an instance sets its own).
const ERROR_ATTRS: [&str; 6] = ["kind", "file", "channel", "episode", "step", "field"];

type TypeFn = for<'py> fn(Python<'py>) -> Bound<'py, PyType>;

/// Dataset error kinds that callers must tell apart, and their subclasses of DatasetError;
/// every other kind raises DatasetError itself. Exposed as `DATASET_ERROR_CLASSES`.
const DATASET_SUBCLASSES: [(&str, TypeFn); 4] = [
    ("no_such_version", |py| py.get_type::<NoSuchVersionError>()),
    ("version_conflict", |py| py.get_type::<LostRaceError>()),
    ("too_many_retries", |py| py.get_type::<LostRaceError>()),
    ("episode_conflict", |py| {
        py.get_type::<EpisodeConflictError>()
    }),
];

/// An instance of `ty` with message `msg` and the given attributes set, as a PyErr.
fn located_err(ty: Bound<'_, PyType>, msg: String, attrs: [(&str, Option<Py<PyAny>>); 6]) -> PyErr {
    let py = ty.py();
    let build = || -> PyResult<PyErr> {
        let value = ty.call1((msg,))?;
        for (name, v) in attrs {
            value.setattr(name, v.unwrap_or_else(|| py.None()))?;
        }
        Ok(PyErr::from_value(value))
    };
    build().unwrap_or_else(|e| e)
}

fn opt_py<'py, T: IntoPyObject<'py>>(py: Python<'py>, v: Option<T>) -> Option<Py<PyAny>> {
    v.and_then(|v| v.into_py_any(py).ok())
}

fn ingest_err(py: Python<'_>, e: collab_ingest::IngestError) -> PyErr {
    let loc = e.location();
    let attrs = [
        ("kind", opt_py(py, Some(e.kind()))),
        ("file", opt_py(py, Some(loc.file.display().to_string()))),
        ("channel", opt_py(py, loc.channel.as_deref())),
        ("episode", opt_py(py, loc.episode.as_deref())),
        ("step", opt_py(py, loc.step)),
        ("field", None),
    ];
    located_err(py.get_type::<IngestError>(), e.to_string(), attrs)
}

fn dataset_err(py: Python<'_>, e: collab_curate::CurateError) -> PyErr {
    let kind = e.kind();
    let ty = DATASET_SUBCLASSES
        .iter()
        .find(|(k, _)| *k == kind)
        .map_or_else(|| py.get_type::<DatasetError>(), |(_, ty)| ty(py));
    let attrs = [
        ("kind", opt_py(py, Some(kind))),
        ("file", opt_py(py, e.file())),
        ("channel", None),
        ("episode", opt_py(py, e.episode_uid())),
        ("step", None),
        ("field", opt_py(py, e.field())),
    ];
    located_err(ty, e.to_string(), attrs)
}

fn json_to_py(py: Python<'_>, value: &serde_json::Value) -> PyResult<Py<PyAny>> {
    let json = py.import("json")?;
    Ok(json.call_method1("loads", (value.to_string(),))?.unbind())
}

/// Reads and validates a collab.v1 recording; returns a summary of its episodes.
/// Raises IngestError (with `kind`, `file`, `channel`, `episode`, `step`) for a rejected one.
#[pyfunction]
fn read_recording(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
    let rec = py
        .detach(|| collab_ingest::read_recording(&path))
        .map_err(|e| ingest_err(py, e))?;
    let episodes: Vec<serde_json::Value> = rec
        .episodes
        .iter()
        .map(|e| {
            serde_json::json!({
                "uid": e.uid,
                "task": e.meta.task,
                "instruction": e.meta.instruction,
                "schedule": e.meta.schedule,
                "policy": e.meta.policy,
                "expert_kind": e.meta.expert_kind,
                "fps": e.meta.fps,
                "state_dim": e.meta.state_dim,
                "action_dim": e.meta.action_dim,
                "cameras": e.meta.cameras.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
                "steps": e.len(),
                "expert_steps": e.expert_steps(),
                "success": e.meta.success,
                "end_reason": e.meta.end_reason,
                "content_hash": e.content_hash_hex(),
            })
        })
        .collect();
    let truncated = rec
        .truncated
        .as_ref()
        .map(|t| t.to_error(&rec.path).to_string());
    let truncation = rec.truncated.as_ref().map(|t| {
        serde_json::json!({
            "episode_uid": t.episode_uid,
            "steps_read": t.steps_read,
            "file_len": t.file_len,
            "data_complete": t.data_complete,
            "reason": t.reason,
        })
    });
    let summary = serde_json::json!({
        "path": rec.path,
        "recording_uid": rec.recording_uid,
        "metadata": rec.metadata,
        "episodes": episodes,
        "truncated": truncated,
        "truncation": truncation,
    });
    json_to_py(py, &summary)
}

/// The dataset a Python caller names: a `DatasetRef` (`DIR`, `DIR@N`, `DIR@HEAD~k`, parsed
/// as every `collab-data` command parses it), or `DIR` with `version=N`. An `s3://` one is
/// its local mirror, pulled (GIL released), with the environment's `AWS_*` and
/// `COLLAB_CACHE` settings, as `collab-data` reads them.
fn dataset_ref(
    py: Python<'_>,
    dataset: &Path,
    version: Option<u64>,
) -> PyResult<collab_curate::DatasetRef> {
    let r = parse_dataset_ref(py, dataset, version)?;
    py.detach(|| {
        collab_curate::remote::local_ref(
            &r,
            &collab_curate::remote::RemoteSettings::from_env(),
            &collab_curate::StoreOptions::default(),
            collab_curate::remote::Need::Version,
        )
    })
    .map(|(local, _)| local)
    .map_err(|e| dataset_err(py, e))
}

fn parse_dataset_ref(
    py: Python<'_>,
    dataset: &Path,
    version: Option<u64>,
) -> PyResult<collab_curate::DatasetRef> {
    let r: collab_curate::DatasetRef = dataset
        .to_string_lossy()
        .parse()
        .map_err(|e| dataset_err(py, e))?;
    match version {
        None => Ok(r),
        Some(v) if !r.is_pinned() => Ok(collab_curate::DatasetRef::new(
            r.path(),
            collab_curate::VersionSpec::Number(v),
        )),
        Some(v) => Err(pyo3::exceptions::PyValueError::new_err(format!(
            "dataset_info: `{r}` already names a version; version={v} as well is ambiguous"
        ))),
    }
}

/// info.json of a LeRobot v3.0 dataset (ours or LeRobot's own), as a dict: of the version
/// the reference names (`DIR@N`, `DIR@HEAD~k`, or `version=N`), else of HEAD. Reads only.
/// Raises DatasetError (NoSuchVersionError for a version the log does not have).
#[pyfunction]
#[pyo3(signature = (dataset, version=None))]
fn dataset_info(py: Python<'_>, dataset: PathBuf, version: Option<u64>) -> PyResult<Py<PyAny>> {
    let r = dataset_ref(py, &dataset, version)?;
    let reader = py
        .detach(|| collab_curate::DatasetReader::open_ref(&r))
        .map_err(|e| dataset_err(py, e))?;
    let value =
        serde_json::to_value(reader.info()).map_err(|e| DatasetError::new_err(e.to_string()))?;
    json_to_py(py, &value)
}

/// The bytes of version `version`'s commit as committed (from its log file, or from the log
/// segment gc packed it into), or None where the log has no such version. Raises
/// DatasetError for a dataset without a readable log. An `s3://` dataset's log is pulled
/// into its mirror first.
#[pyfunction]
fn commit_bytes(py: Python<'_>, dataset: PathBuf, version: u64) -> PyResult<Option<Vec<u8>>> {
    py.detach(|| {
        let (local, _) = collab_curate::remote::local_ref(
            &collab_curate::DatasetRef::head(&dataset),
            &collab_curate::remote::RemoteSettings::from_env(),
            &collab_curate::StoreOptions::default(),
            collab_curate::remote::Need::Log,
        )?;
        collab_curate::versions::open_log(local.path())?.commit_bytes(version)
    })
    .map(|b| b.map(|b| b.to_vec()))
    .map_err(|e| dataset_err(py, e))
}

/// The dataset's invariant violations as `file: field: reason` strings; empty when valid.
#[pyfunction]
fn validate_dataset(root: PathBuf) -> Vec<String> {
    collab_curate::validate(&root)
        .iter()
        .map(ToString::to_string)
        .collect()
}

/// Encodes an 8-bit RGB image (`height * width * 3` bytes, row-major) as a PNG file, with
/// the png crate's fast mode (fdeflate): several times faster than libpng's level 1 at a
/// similar size, which matters because the recorder encodes one frame per control step.
#[pyfunction]
fn encode_png(
    py: Python<'_>,
    data: &[u8],
    width: u32,
    height: u32,
) -> PyResult<Py<pyo3::types::PyBytes>> {
    let expected = width as usize * height as usize * 3;
    if data.len() != expected {
        return Err(pyo3::exceptions::PyValueError::new_err(format!(
            "encode_png: {} bytes for a {width}x{height} RGB image (expected {expected})",
            data.len()
        )));
    }
    let out = py
        .detach(|| {
            let mut out = Vec::with_capacity(expected / 2);
            let mut enc = png::Encoder::new(&mut out, width, height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_compression(png::Compression::Fast);
            let mut writer = enc.write_header()?;
            writer.write_image_data(data)?;
            writer.finish()?;
            Ok::<_, png::EncodingError>(out)
        })
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(format!("encode_png: {e}")))?;
    Ok(pyo3::types::PyBytes::new(py, &out).unbind())
}

/// The `select` dict of FrameLoader as a [`collab_curate::Selection`]: keys `actor`
/// ("expert" / "policy" / 1 / 0), `episodes` (list of episode_index), `task`, `source`,
/// `success`, `operator`, `min_expert_share`, `max_expert_share`.
fn selection(select: Option<&Bound<'_, PyDict>>) -> PyResult<collab_curate::Selection> {
    let mut s = collab_curate::Selection::default();
    let Some(d) = select else { return Ok(s) };
    let bad = |k: &str, why: &str| {
        pyo3::exceptions::PyValueError::new_err(format!("FrameLoader: select[{k:?}]: {why}"))
    };
    for (k, v) in d.iter() {
        let key: String = k.extract()?;
        if v.is_none() {
            continue;
        }
        match key.as_str() {
            "actor" => {
                let code = if let Ok(name) = v.extract::<String>() {
                    match name.as_str() {
                        "expert" => collab_curate::loader::ACTOR_EXPERT,
                        "policy" => collab_curate::loader::ACTOR_POLICY,
                        _ => return Err(bad(&key, "expected \"expert\", \"policy\", 1 or 0")),
                    }
                } else {
                    v.extract::<i64>()
                        .map_err(|_| bad(&key, "expected \"expert\", \"policy\", 1 or 0"))?
                };
                s.actor = Some(code);
            }
            "episodes" => s.episodes = Some(v.extract().map_err(|_| bad(&key, "a list of ints"))?),
            "task" => s.filter.task = Some(v.extract().map_err(|_| bad(&key, "a string"))?),
            "source" => s.filter.source = Some(v.extract().map_err(|_| bad(&key, "a string"))?),
            "operator" => s.filter.operator = Some(v.extract().map_err(|_| bad(&key, "a string"))?),
            "success" => s.filter.success = Some(v.extract().map_err(|_| bad(&key, "a bool"))?),
            "min_expert_share" => {
                s.filter.min_expert_share = Some(v.extract().map_err(|_| bad(&key, "a float"))?)
            }
            "max_expert_share" => {
                s.filter.max_expert_share = Some(v.extract().map_err(|_| bad(&key, "a float"))?)
            }
            _ => {
                return Err(bad(
                    &key,
                    "unknown key (actor, episodes, task, source, success, operator, \
                     min_expert_share, max_expert_share)",
                ))
            }
        }
    }
    Ok(s)
}

/// A numpy array over a copy of `bytes` (writable), with `dtype` and `shape`.
fn np_array<'py>(
    np: &Bound<'py, PyModule>,
    bytes: &[u8],
    dtype: &str,
    shape: Vec<usize>,
) -> PyResult<Bound<'py, PyAny>> {
    let buf = pyo3::types::PyByteArray::new(np.py(), bytes);
    np.call_method1("frombuffer", (buf, dtype))?
        .call_method1("reshape", (pyo3::types::PyTuple::new(np.py(), shape)?,))
}

fn le_bytes<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|x| f(*x)).collect()
}

fn i64_array<'py>(np: &Bound<'py, PyModule>, v: &[i64]) -> PyResult<Bound<'py, PyAny>> {
    np_array(np, &le_bytes(v, i64::to_le_bytes), "<i8", vec![v.len()])
}

/// Random access to the frames of one dataset version, for training (collab_curate::Loader).
#[pyclass(frozen, module = "collab._core")]
struct FrameLoader {
    inner: std::sync::Arc<collab_curate::Loader>,
}

#[pymethods]
impl FrameLoader {
    #[new]
    #[pyo3(signature = (dataset, select=None, history=0, chunk=1, cameras=None, observation_deltas=None, action_deltas=None, threads=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        dataset: PathBuf,
        select: Option<&Bound<'_, PyDict>>,
        history: usize,
        chunk: usize,
        cameras: Option<Vec<String>>,
        observation_deltas: Option<Vec<i64>>,
        action_deltas: Option<Vec<i64>>,
        threads: usize,
    ) -> PyResult<Self> {
        let r = dataset_ref(py, &dataset, None)?;
        let mut windows = collab_curate::Windows::new(history, chunk);
        if observation_deltas.is_some() {
            windows.observation = observation_deltas;
        }
        if let Some(a) = action_deltas {
            if a.is_empty() {
                return Err(pyo3::exceptions::PyValueError::new_err(
                    "FrameLoader: action_deltas must not be empty",
                ));
            }
            windows.action = a;
        }
        let opts = collab_curate::LoaderOptions {
            selection: selection(select)?,
            windows,
            cameras,
            threads,
        };
        let inner = py
            .detach(|| collab_curate::Loader::open(&r, opts))
            .map_err(|e| dataset_err(py, e))?;
        Ok(FrameLoader {
            inner: std::sync::Arc::new(inner),
        })
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    /// Global `index` of every selected frame (int64, ascending).
    fn indices<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        i64_array(&py.import("numpy")?, self.inner.indices())
    }

    /// `actor` of every selected frame, aligned with indices() (-1 without the column).
    fn actors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        i64_array(&py.import("numpy")?, self.inner.actors())
    }

    /// The reference as given.
    #[getter]
    fn dataset(&self) -> String {
        self.inner.name().to_string()
    }

    /// The version read (None for a dataset without a log).
    #[getter]
    fn version(&self) -> Option<u64> {
        self.inner.version()
    }

    #[getter]
    fn fps(&self) -> u32 {
        self.inner.reader().info().fps
    }

    /// Camera feature keys, in batch order.
    #[getter]
    fn cameras(&self) -> Vec<String> {
        self.inner.cameras().iter().map(|c| c.key.clone()).collect()
    }

    /// Task strings by task_index.
    #[getter]
    fn tasks(&self) -> Vec<String> {
        self.inner.reader().tasks().to_vec()
    }

    #[getter]
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }

    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }

    /// Observation offsets (None: no time axis) and action offsets, in frames.
    #[getter]
    fn deltas(&self) -> (Option<Vec<i64>>, Vec<i64>) {
        let w = self.inner.windows();
        (w.observation.clone(), w.action.clone())
    }

    /// meta/stats.json of the version read (from the log), as a dict; None when the dataset
    /// has none.
    fn stats(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match self
            .inner
            .reader()
            .stats()
            .map_err(|e| dataset_err(py, e))?
        {
            Some(s) => json_to_py(py, &s.to_json()),
            None => Ok(py.None()),
        }
    }

    /// Frames in the version, selected or not.
    #[getter]
    fn total_frames(&self) -> i64 {
        self.inner.total_frames()
    }

    /// The frames with these global `index` values (int64 array-like), as numpy arrays;
    /// decoding runs without the GIL.
    fn batch<'py>(
        &self,
        py: Python<'py>,
        indices: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let np = py.import("numpy")?;
        let arr = np.call_method1("ascontiguousarray", (indices, "<i8"))?;
        if arr.getattr("ndim")?.extract::<usize>()? != 1 {
            return Err(pyo3::exceptions::PyValueError::new_err(
                "FrameLoader.batch: indices must be one-dimensional",
            ));
        }
        let raw: Vec<u8> = arr.call_method0("tobytes")?.extract()?;
        let idx: Vec<i64> = raw
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        let inner = self.inner.clone();
        let b = py
            .detach(move || inner.batch(&idx))
            .map_err(|e| dataset_err(py, e))?;
        let out = PyDict::new(py);
        let n = b.len;
        let f32s = |v: &[f32]| le_bytes(v, f32::to_le_bytes);
        let bools = |v: &[bool]| v.iter().map(|&x| x as u8).collect::<Vec<u8>>();
        let t = b.obs_steps;
        let with_t = |rest: &[usize]| {
            let mut s = vec![n];
            s.extend(t);
            s.extend_from_slice(rest);
            s
        };
        for ((key, px), (h, w)) in b.images.iter().zip(&b.image_hw) {
            out.set_item(key, np_array(&np, px, "u1", with_t(&[*h, *w, 3]))?)?;
            if let Some(p) = &b.obs_is_pad {
                out.set_item(
                    format!("{key}_is_pad"),
                    np_array(&np, &bools(p), "?", vec![n, t.unwrap_or(1)])?,
                )?;
            }
        }
        if let Some(s) = &b.state {
            out.set_item(
                "observation.state",
                np_array(&np, &f32s(s), "<f4", with_t(&[b.state_dim]))?,
            )?;
            if let Some(p) = &b.obs_is_pad {
                out.set_item(
                    "observation.state_is_pad",
                    np_array(&np, &bools(p), "?", vec![n, t.unwrap_or(1)])?,
                )?;
            }
        }
        if let Some(a) = &b.action {
            out.set_item(
                "action",
                np_array(&np, &f32s(a), "<f4", vec![n, b.chunk, b.action_dim])?,
            )?;
        }
        out.set_item(
            "action_is_pad",
            np_array(&np, &bools(&b.action_is_pad), "?", vec![n, b.chunk])?,
        )?;
        out.set_item("index", i64_array(&np, &b.index)?)?;
        out.set_item("episode_index", i64_array(&np, &b.episode_index)?)?;
        out.set_item("frame_index", i64_array(&np, &b.frame_index)?)?;
        out.set_item("task_index", i64_array(&np, &b.task_index)?)?;
        out.set_item("actor", i64_array(&np, &b.actor)?)?;
        out.set_item(
            "timestamp",
            np_array(&np, &f32s(&b.timestamp), "<f4", vec![n])?,
        )?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!(
            "FrameLoader({:?}, version={:?}, frames={}, cameras={:?})",
            self.inner.name(),
            self.inner.version(),
            self.inner.len(),
            self.cameras()
        )
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    let base = py.get_type::<CollabError>();
    for attr in ERROR_ATTRS {
        base.setattr(attr, py.None())?;
    }
    m.add("CollabError", base)?;
    m.add("IngestError", py.get_type::<IngestError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add("NoSuchVersionError", py.get_type::<NoSuchVersionError>())?;
    m.add("LostRaceError", py.get_type::<LostRaceError>())?;
    m.add(
        "EpisodeConflictError",
        py.get_type::<EpisodeConflictError>(),
    )?;
    let classes = PyDict::new(py);
    for (kind, ty) in DATASET_SUBCLASSES {
        classes.set_item(kind, ty(py))?;
    }
    m.add("DATASET_ERROR_CLASSES", classes)?;
    m.add(
        "INGEST_ERROR_KINDS",
        pyo3::types::PyTuple::new(py, collab_ingest::IngestError::KINDS)?,
    )?;
    m.add_function(wrap_pyfunction!(read_recording, m)?)?;
    m.add_function(wrap_pyfunction!(dataset_info, m)?)?;
    m.add_function(wrap_pyfunction!(validate_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(commit_bytes, m)?)?;
    m.add_function(wrap_pyfunction!(encode_png, m)?)?;
    m.add_class::<FrameLoader>()?;
    registry::add_exceptions(m)?;
    m.add_class::<registry::Registry>()?;
    Ok(())
}
