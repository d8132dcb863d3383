//! Shared by curate's tests: synthetic episodes (`synthetic`), test images, dataset trees.
#![allow(dead_code)]

mod synthetic;

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

pub use synthetic::*;

pub fn jpeg(w: u32, h: u32, seed: u64) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 3) as u8, seed as u8])
    });
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Jpeg)
        .unwrap();
    out
}

/// Every file under `root` with its bytes.
pub fn snapshot(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, root, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    walk(root, root, &mut out);
    out
}

/// Copies a directory tree.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

/// Copies a dataset: its store (`NAME.collab/`) and its live link (same relative target), or
/// a plain folder as it is.
pub fn copy_dataset(from: &Path, to: &Path) {
    let store_of = |p: &Path| {
        p.with_file_name(format!(
            "{}.collab",
            p.file_name().unwrap().to_string_lossy()
        ))
    };
    let store = store_of(from);
    if !store.is_dir() {
        copy_tree(from, to);
        return;
    }
    copy_tree(&store, &store_of(to));
    if let Ok(target) = std::fs::read_link(from) {
        std::os::unix::fs::symlink(target, to).unwrap();
    }
}

/// The store of the dataset whose live path is `root`.
pub fn store(root: &Path) -> PathBuf {
    collab_curate::Layout::resolve(root).unwrap().store
}
