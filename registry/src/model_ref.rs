//! `ModelRef`: how a model version is named everywhere (`NAME`, `NAME@3`, `NAME@production`,
//! `NAME@latest`), parsed and printed in one place.

use crate::error::{RegistryError, Result};
use std::fmt;
use std::str::FromStr;

/// Which version of a model a reference means.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Selector {
    /// The newest registered version (`NAME` or `NAME@latest`).
    Latest,
    /// Version number N (`NAME@N`), counted from 1 per model.
    Version(i64),
    /// The version an alias points at (`NAME@production`).
    Alias(String),
}

/// A model and which of its versions: `NAME[@VERSION|@ALIAS|@latest]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelRef {
    pub name: String,
    pub selector: Selector,
}

impl ModelRef {
    pub fn version(name: &str, version: i64) -> Self {
        ModelRef {
            name: name.into(),
            selector: Selector::Version(version),
        }
    }

    pub fn alias(name: &str, alias: &str) -> Self {
        ModelRef {
            name: name.into(),
            selector: Selector::Alias(alias.into()),
        }
    }
}

impl FromStr for ModelRef {
    type Err = RegistryError;

    fn from_str(s: &str) -> Result<Self> {
        let (name, sel) = match s.split_once('@') {
            Some((n, v)) => (n, Some(v)),
            None => (s, None),
        };
        check_model_name(name).map_err(|_| RegistryError::BadRef(s.into()))?;
        let selector = match sel {
            None => Selector::Latest,
            Some(v) if v.eq_ignore_ascii_case("latest") => Selector::Latest,
            Some(v) if !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()) => {
                match v.parse::<i64>() {
                    Ok(n) if n >= 1 => Selector::Version(n),
                    _ => return Err(RegistryError::BadRef(s.into())),
                }
            }
            Some(v) => {
                check_alias(v).map_err(|_| RegistryError::BadRef(s.into()))?;
                Selector::Alias(v.into())
            }
        };
        Ok(ModelRef {
            name: name.into(),
            selector,
        })
    }
}

impl fmt::Display for ModelRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.selector {
            Selector::Latest => write!(f, "{}@latest", self.name),
            Selector::Version(v) => write!(f, "{}@{v}", self.name),
            Selector::Alias(a) => write!(f, "{}@{a}", self.name),
        }
    }
}

/// Model names: 1-128 characters of `A-Z a-z 0-9 . _ -`, starting with a letter or digit.
pub fn check_model_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name.as_bytes()[0].is_ascii_alphanumeric()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(RegistryError::BadName {
            what: "model name",
            value: name.into(),
            reason:
                "expected 1-128 characters of A-Z a-z 0-9 . _ -, starting with a letter or digit",
        })
    }
}

/// Alias names: 1-64 characters of `a-z 0-9 _ -` starting with a letter; not `latest` (that
/// always means the newest version).
pub fn check_alias(alias: &str) -> Result<()> {
    let ok = !alias.is_empty()
        && alias.len() <= 64
        && alias.as_bytes()[0].is_ascii_lowercase()
        && alias
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || matches!(b, b'_' | b'-'));
    if !ok {
        return Err(RegistryError::BadName {
            what: "alias",
            value: alias.into(),
            reason: "expected 1-64 characters of a-z 0-9 _ -, starting with a letter",
        });
    }
    if alias == "latest" {
        return Err(RegistryError::BadName {
            what: "alias",
            value: alias.into(),
            reason: "`latest` is reserved: it always means the newest version",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_every_form() {
        for (s, sel, shown) in [
            ("mt10", Selector::Latest, "mt10@latest"),
            ("mt10@LATEST", Selector::Latest, "mt10@latest"),
            ("mt10@3", Selector::Version(3), "mt10@3"),
            (
                "mt10@production",
                Selector::Alias("production".into()),
                "mt10@production",
            ),
        ] {
            let r: ModelRef = s.parse().unwrap();
            assert_eq!(r.selector, sel, "{s}");
            assert_eq!(r.to_string(), shown);
            assert_eq!(r.to_string().parse::<ModelRef>().unwrap(), r);
        }
    }

    #[test]
    fn refuses_malformed_refs() {
        for s in [
            "",
            "@3",
            "mt10@",
            "mt10@0",
            "mt10@-1",
            "mt 10",
            "mt10@Prod",
            "a@b@c",
            ".x",
        ] {
            assert!(s.parse::<ModelRef>().is_err(), "{s:?} parsed");
        }
        assert!(check_alias("latest").is_err());
    }
}
