//! `s3://bucket/prefix`: parsed and printed here only.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::CurateError;

/// A remote dataset root. The prefix names the dataset (as a local folder name does), so it
/// is never empty.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RemoteUrl {
    bucket: String,
    /// Without leading or trailing `/`.
    prefix: String,
}

pub const SCHEME: &str = "s3://";

impl RemoteUrl {
    /// Whether `s` is meant as a remote URL (so a bad one is an error, not a local path).
    pub fn is_remote(s: &str) -> bool {
        s.get(..SCHEME.len())
            .is_some_and(|p| p.eq_ignore_ascii_case(SCHEME))
    }

    pub fn bucket(&self) -> &str {
        &self.bucket
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The object key of `rel` (a path relative to the dataset root; "" for the root).
    pub fn key(&self, rel: &str) -> String {
        if rel.is_empty() {
            self.prefix.clone()
        } else {
            format!("{}/{}", self.prefix, rel.trim_start_matches('/'))
        }
    }

    /// `s3://bucket/prefix/rel`, for messages.
    pub fn object(&self, rel: &str) -> String {
        format!("{SCHEME}{}/{}", self.bucket, self.key(rel))
    }

    /// Where this dataset's mirror (its live path) is under a cache folder.
    pub fn mirror_under(&self, cache: &Path) -> PathBuf {
        let mut p = cache.join("s3").join(&self.bucket);
        for part in self.prefix.split('/') {
            p.push(part);
        }
        p
    }

    /// Another dataset under this one's prefix (`s3://b/datasets` + `mt10`).
    pub fn join(&self, name: &str) -> Result<RemoteUrl, CurateError> {
        format!("{self}/{}", name.trim_matches('/')).parse()
    }
}

impl fmt::Display for RemoteUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{SCHEME}{}/{}", self.bucket, self.prefix)
    }
}

impl FromStr for RemoteUrl {
    type Err = CurateError;

    fn from_str(s: &str) -> Result<RemoteUrl, CurateError> {
        let bad = |reason: &str| CurateError::Remote {
            url: s.to_string(),
            reason: reason.to_string(),
        };
        if !Self::is_remote(s) {
            return Err(bad("not an s3:// URL"));
        }
        let rest = &s[SCHEME.len()..];
        let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
        let bucket_ok = (3..=63).contains(&bucket.len())
            && bucket
                .bytes()
                .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'.')
            && !bucket.starts_with(['-', '.'])
            && !bucket.ends_with(['-', '.']);
        if !bucket_ok {
            return Err(bad(
                "the bucket must be 3-63 characters of a-z 0-9 - . (S3's bucket names)",
            ));
        }
        let prefix = prefix.trim_matches('/');
        if prefix.is_empty() {
            return Err(bad(
                "name the dataset under the bucket: s3://BUCKET/PREFIX (the prefix is its name)",
            ));
        }
        if prefix
            .split('/')
            .any(|p| p.is_empty() || p == "." || p == ".." || p.contains('@'))
        {
            return Err(bad(
                "the prefix's parts must be non-empty, not . or .., and hold no @ (it marks a version)",
            ));
        }
        Ok(RemoteUrl {
            bucket: bucket.to_string(),
            prefix: prefix.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints() {
        let u: RemoteUrl = "s3://my-bucket/teams/a/mt10/".parse().unwrap();
        assert_eq!(u.bucket(), "my-bucket");
        assert_eq!(u.prefix(), "teams/a/mt10");
        assert_eq!(u.to_string(), "s3://my-bucket/teams/a/mt10");
        assert_eq!(
            u.key("_collab/log/x.json"),
            "teams/a/mt10/_collab/log/x.json"
        );
        assert_eq!(
            u.mirror_under(Path::new("/c")),
            PathBuf::from("/c/s3/my-bucket/teams/a/mt10")
        );
        assert_eq!(u.join("more").unwrap().prefix(), "teams/a/mt10/more");
    }

    #[test]
    fn refuses_what_is_not_a_dataset_url() {
        for bad in [
            "s3://",
            "s3://ab/x",
            "s3://Bucket/x",
            "s3://bucket",
            "s3://bucket/",
            "s3://bucket/a//b",
            "s3://bucket/a/../b",
            "s3://bucket/a@b",
            "file:///x",
        ] {
            let e = bad.parse::<RemoteUrl>().unwrap_err();
            assert_eq!(e.kind(), "remote", "{bad}: {e}");
        }
    }
}
