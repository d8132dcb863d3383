//! `collab._core`: the native half of the `collab` Python package (pyo3). Thin: it converts
//! arguments and results, maps each crate's error enum to a Python exception, and calls the
//! Rust crates, which hold the logic.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use std::path::PathBuf;

create_exception!(_core, CollabError, PyException, "Base class of the errors raised by collab's native core.");
create_exception!(_core, IngestError, CollabError, "A recording was rejected: the message names file, channel, episode and step.");
create_exception!(_core, DatasetError, CollabError, "A dataset could not be read or written: the message names file, field and reason.");

fn ingest_err(e: collab_ingest::IngestError) -> PyErr {
    IngestError::new_err(e.to_string())
}

fn dataset_err(e: collab_curate::CurateError) -> PyErr {
    DatasetError::new_err(e.to_string())
}

fn json_to_py(py: Python<'_>, value: &serde_json::Value) -> PyResult<Py<PyAny>> {
    let json = py.import("json")?;
    Ok(json.call_method1("loads", (value.to_string(),))?.unbind())
}

/// Reads and validates a collab.v1 recording; returns a summary of its episodes.
/// Raises IngestError for a rejected recording.
#[pyfunction]
fn read_recording(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
    let rec = py.detach(|| collab_ingest::read_recording(&path)).map_err(ingest_err)?;
    let episodes: Vec<serde_json::Value> = rec
        .episodes
        .iter()
        .map(|e| {
            serde_json::json!({
                "uid": e.uid,
                "task": e.meta.task,
                "instruction": e.meta.instruction,
                "steps": e.len(),
                "expert_steps": e.expert_steps(),
                "success": e.meta.success,
                "content_hash": e.content_hash_hex(),
            })
        })
        .collect();
    let truncated = rec.truncated.as_ref().map(|t| t.to_error(&rec.path).to_string());
    let summary = serde_json::json!({
        "path": rec.path,
        "recording_uid": rec.recording_uid,
        "episodes": episodes,
        "truncated": truncated,
    });
    json_to_py(py, &summary)
}

/// info.json of a LeRobot v3.0 dataset (ours or LeRobot's own), as a dict.
#[pyfunction]
fn dataset_info(py: Python<'_>, root: PathBuf) -> PyResult<Py<PyAny>> {
    let reader = collab_curate::DatasetReader::open(&root).map_err(dataset_err)?;
    let value = serde_json::to_value(reader.info()).map_err(|e| DatasetError::new_err(e.to_string()))?;
    json_to_py(py, &value)
}

/// The dataset's invariant violations as `file: field: reason` strings; empty when valid.
#[pyfunction]
fn validate_dataset(root: PathBuf) -> Vec<String> {
    collab_curate::validate(&root).iter().map(ToString::to_string).collect()
}

/// Encodes an 8-bit RGB image (`height * width * 3` bytes, row-major) as a PNG file, with
/// the png crate's fast mode (fdeflate): several times faster than libpng's level 1 at a
/// similar size, which matters because the recorder encodes one frame per control step.
#[pyfunction]
fn encode_png(py: Python<'_>, data: &[u8], width: u32, height: u32) -> PyResult<Py<pyo3::types::PyBytes>> {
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

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("CollabError", py.get_type::<CollabError>())?;
    m.add("IngestError", py.get_type::<IngestError>())?;
    m.add("DatasetError", py.get_type::<DatasetError>())?;
    m.add_function(wrap_pyfunction!(read_recording, m)?)?;
    m.add_function(wrap_pyfunction!(dataset_info, m)?)?;
    m.add_function(wrap_pyfunction!(validate_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(encode_png, m)?)?;
    Ok(())
}
