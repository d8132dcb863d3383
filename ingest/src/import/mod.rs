//! Importing foreign MCAP recordings (ROS 2 bags first) through a declarative mapping
//! (docs/mapping.md).
//!
//! [`import_recording`] turns one file into a [`Recording`] of whole episodes, exactly as
//! [`crate::read_recording`] does for collab.v1, plus the [`ImportReport`] that says what it had
//! to align or drop. The pipeline treats both alike: exactly-once by content, quarantine with a
//! located reason, one commit per run.
//!
//! A run: read every record once (chunks CRC-checked); open a decoder for each mapped topic's
//! channel and check every mapped field against its schema; decode the mapped messages into
//! per-stream samples (numbers, frames, flags, texts), each at its `log_time` or `header.stamp`;
//! split the samples into episodes; on each episode lay the control clock (`fps`, from the
//! moment every required stream has a sample) and let the alignment rule pick one sample of
//! each stream per tick; a tick where some stream's pick is staler than its limit is dropped and
//! counted, never filled in.
//!
//! Identity: the recording uid is `ros2-` and the first 32 hex digits of the file's BLAKE3, the
//! episodes are `e0000`, `e0001`, … in file order, and each episode's content hash covers the
//! mapping's digest and every value it holds. So the same file imported again adds nothing,
//! and the same file under another mapping is refused as other content under the same uid.

mod align;
mod decode;
mod episodes;
mod image;
pub mod mapping;
mod read;
pub mod report;
mod roles;

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{IngestError, Location};
use crate::reader::Recording;
use episodes::Importer;
pub use mapping::{LoadedMapping, Mapping};
pub use report::ImportReport;
use roles::Role;

/// Reads `path` through the mapping.
pub fn import_recording(path: &Path, mapping: &LoadedMapping) -> Result<Recording, IngestError> {
    let meta = std::fs::metadata(path).map_err(|e| IngestError::io(path, e))?;
    if !meta.is_file() {
        return Err(IngestError::NotAFile {
            at: Box::new(Location::file(path)),
            what: if meta.is_dir() {
                "a directory".into()
            } else {
                "not a regular file".into()
            },
        });
    }
    // Each read thread keeps its buffer for the next file (a fresh one per file cost more in
    // page faults than the read itself), unless the file was a large one.
    thread_local! {
        static BUF: std::cell::RefCell<Vec<u8>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    const KEEP: usize = 256 << 20;
    BUF.with(|buf| {
        let mut buf = buf.borrow_mut();
        buf.clear();
        let read = std::fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_to_end(&mut f, &mut buf))
            .map_err(|e| IngestError::io(path, e));
        let out = read.and_then(|_| import_recording_bytes(path, &buf, mapping));
        if buf.capacity() > KEEP {
            *buf = Vec::new();
        }
        out
    })
}

/// Reads a recording held in memory through the mapping; `label` names it in errors.
pub fn import_recording_bytes(
    label: &Path,
    bytes: &[u8],
    mapping: &LoadedMapping,
) -> Result<Recording, IngestError> {
    let at = || Location::file(label);
    if bytes.is_empty() {
        return Err(IngestError::EmptyFile { at: Box::new(at()) });
    }
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(IngestError::NotMcap {
            at: Box::new(at()),
            reason: "the file does not start with the MCAP magic".into(),
        });
    }
    let roles = Role::all(&mapping.mapping);
    let mut file = match read::read_file(label, bytes, &roles) {
        Ok(f) => f,
        // A file cut short may still be being written (a recorder running, an upload not
        // finished): nothing of it is imported and it stays where it is, reported as truncated.
        // Its complete part is not imported either: the file's uid is its content's hash, so
        // the finished file is another recording, which would hold the same steps again.
        Err(IngestError::Truncated { reason, .. }) => {
            return Ok(Recording {
                path: label.to_path_buf(),
                recording_uid: String::new(),
                metadata: BTreeMap::new(),
                episodes: Vec::new(),
                truncated: Some(crate::reader::Truncation {
                    episode_uid: None,
                    steps_read: 0,
                    file_len: bytes.len() as u64,
                    data_complete: false,
                    reason: format!("{reason}; nothing of a cut file is imported"),
                }),
                import: None,
            })
        }
        Err(e) => return Err(e),
    };
    let file_blake3 = blake3::hash(bytes).to_hex().to_string();
    let recording_uid = format!("ros2-{}", &file_blake3[..32]);
    let imported = Importer {
        label,
        lm: mapping,
        roles: &roles,
        file: &mut file,
    }
    .run(&recording_uid, &file_blake3)?;
    let metadata = BTreeMap::from([
        ("recording_uid".to_string(), recording_uid.clone()),
        ("mapping".to_string(), mapping.mapping.name.clone()),
        ("mapping_blake3".to_string(), mapping.digest.clone()),
        ("file_blake3".to_string(), file_blake3),
    ]);
    Ok(Recording {
        path: label.to_path_buf(),
        recording_uid,
        metadata,
        episodes: imported.episodes,
        truncated: None,
        import: Some(Box::new(imported.report)),
    })
}
