//! Registry artifacts on a remote object store (object_store's local file system standing in
//! for S3): registry A registers with the remote set; registry B shares only A's database
//! (its file copied, no artifacts/) and the remote, and downloads what it resolves.

mod common;

use collab_curate::remote::{Remote, RemoteUrl};
use collab_registry::artifacts::{remote_file, remote_manifest, sha256_file};
use collab_registry::registry::{ARTIFACTS_DIR, DB_FILE};
use collab_registry::{ModelRef, Registry, RegistryError};
use common::*;
use object_store::local::LocalFileSystem;
use std::path::{Path, PathBuf};
use std::sync::Arc;

const URL: &str = "s3://bucket/team/registry";
const PREFIX: &str = "team/registry";

fn remote(objects: &Path) -> Remote {
    let url: RemoteUrl = URL.parse().unwrap();
    let store = LocalFileSystem::new_with_prefix(objects).unwrap();
    Remote::with_store(url, Arc::new(store)).unwrap()
}

/// The file behind a remote object (relative to the remote root).
fn object(objects: &Path, rel: &str) -> PathBuf {
    objects.join(PREFIX).join(rel)
}

/// A and B: A registered `m@1` with the remote; B has A's database and nothing else.
fn two_machines(t: &Path) -> (Registry, PathBuf, String) {
    let objects = t.join("objects");
    std::fs::create_dir_all(&objects).unwrap();
    let ckpt = checkpoint(&t.join("ckpt"), b"weights of m", None);
    let mut a = Registry::create(t.join("a"))
        .unwrap()
        .with_remote_artifacts(remote(&objects));
    let v = a.register("m", &ckpt, "alice").unwrap();
    // Registering the same checkpoint again finds it uploaded (and changes nothing there).
    a.register("m", &ckpt, "alice").unwrap();
    drop(a);
    std::fs::create_dir_all(t.join("b")).unwrap();
    std::fs::copy(t.join("a").join(DB_FILE), t.join("b").join(DB_FILE)).unwrap();
    assert!(!t.join("b").join(ARTIFACTS_DIR).exists());
    let b = Registry::open(t.join("b"))
        .unwrap()
        .with_remote_artifacts(remote(&objects));
    (b, objects, v.artifact_sha256)
}

#[test]
fn register_uploads_and_another_machine_downloads_verified() {
    let t = tempfile::tempdir().unwrap();
    let (b, objects, sha) = two_machines(t.path());
    // Files and manifest are on the remote under artifacts/<sha256>/.
    assert!(object(&objects, &remote_manifest(&sha)).is_file());
    let remote_weights = object(&objects, &remote_file(&sha, "model.safetensors"));
    assert_eq!(std::fs::read(&remote_weights).unwrap(), b"weights of m");

    let r: ModelRef = "m@1".parse().unwrap();
    let resolved = b.resolve(&r).unwrap();
    assert!(resolved
        .path
        .starts_with(t.path().join("b").join(ARTIFACTS_DIR)));
    let (weights, _) = sha256_file(&resolved.path.join("model.safetensors")).unwrap();
    assert_eq!(weights, sha256_hex(b"weights of m"));
    assert_eq!(weights, resolved.version.weights_sha256);
    // The downloaded copy is an ordinary local artifact now: fetch re-hashes it all.
    let out = t.path().join("out");
    b.fetch(&r, &out).unwrap();
    assert_eq!(
        std::fs::read(out.join("model.safetensors")).unwrap(),
        b"weights of m"
    );
}

#[test]
fn fetch_downloads_too_and_a_flipped_remote_byte_is_refused() {
    let t = tempfile::tempdir().unwrap();
    let (b, objects, sha) = two_machines(t.path());
    let remote_weights = object(&objects, &remote_file(&sha, "model.safetensors"));
    let mut bytes = std::fs::read(&remote_weights).unwrap();
    bytes[0] ^= 1;
    std::fs::write(&remote_weights, &bytes).unwrap();

    let r: ModelRef = "m@1".parse().unwrap();
    let err = b.fetch(&r, &t.path().join("out")).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, RegistryError::RemoteArtifact { .. }),
        "{err:?}"
    );
    assert!(
        msg.contains(&format!("{URL}/artifacts/{sha}/model.safetensors")),
        "{msg}"
    );
    assert!(msg.contains("sha256"), "{msg}");
    // Nothing half-downloaded was left to be trusted later, and nothing was fetched.
    assert!(!b.artifacts().path_of(&sha).exists());
    assert!(!t.path().join("out").exists());
    assert!(b.resolve(&r).is_err());

    // Restored on the remote, the same registry downloads it.
    bytes[0] ^= 1;
    std::fs::write(&remote_weights, &bytes).unwrap();
    b.fetch(&r, &t.path().join("out")).unwrap();
}

#[test]
fn a_remote_without_the_manifest_is_refused_naming_it() {
    let t = tempfile::tempdir().unwrap();
    let (b, objects, sha) = two_machines(t.path());
    std::fs::remove_file(object(&objects, &remote_manifest(&sha))).unwrap();
    let err = b.resolve(&"m@1".parse().unwrap()).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("{URL}/artifacts/{sha}.manifest.json")),
        "{msg}"
    );
    assert!(msg.contains("no manifest"), "{msg}");
    assert_eq!(err.kind(), "remote_artifact");
}

#[test]
fn without_a_remote_a_missing_folder_is_still_damage() {
    let t = tempfile::tempdir().unwrap();
    let (b, _objects, _sha) = two_machines(t.path());
    drop(b);
    let b = Registry::open(t.path().join("b")).unwrap();
    let err = b.resolve(&"m@1".parse().unwrap()).unwrap_err();
    assert_eq!(err.kind(), "artifact_corrupt", "{err}");
}
