//! `DatasetRef`: one parser and printer for `DIR`, `DIR@N`, `DIR@HEAD`, `DIR@HEAD~k`.

use collab_curate::{DatasetRef, VersionSpec};
use proptest::prelude::*;

fn version() -> impl Strategy<Value = VersionSpec> {
    prop_oneof![
        Just(VersionSpec::Head),
        (1u64..10_000).prop_map(VersionSpec::HeadMinus),
        (0u64..1_000_000).prop_map(VersionSpec::Number),
    ]
}

/// Paths as people write them, `@` and dots included.
fn path() -> impl Strategy<Value = String> {
    prop::collection::vec("[a-zA-Z0-9_.@-]{1,12}", 1..4).prop_map(|parts| parts.join("/"))
}

proptest! {
    #[test]
    fn printing_then_parsing_gives_the_same_reference(p in path(), v in version()) {
        let r = DatasetRef::new(&p, v);
        let printed = r.to_string();
        let back: DatasetRef = printed.parse().unwrap();
        prop_assert_eq!(&back, &r, "{} printed as {}", p, printed);
    }

    #[test]
    fn parsing_then_printing_is_stable(p in path(), suffix in prop::option::of("(?i:head)(~[0-9]{1,3})?|[0-9]{1,4}")) {
        let s = match &suffix { Some(v) => format!("{p}@{v}"), None => p.clone() };
        if let Ok(r) = s.parse::<DatasetRef>() {
            let again: DatasetRef = r.to_string().parse().unwrap();
            prop_assert_eq!(again, r);
        }
    }
}

#[test]
fn the_forms_people_type() {
    let cases = [
        ("ds", "ds", VersionSpec::Head),
        ("ds@HEAD", "ds", VersionSpec::Head),
        ("ds@head", "ds", VersionSpec::Head),
        ("ds@Head~2", "ds", VersionSpec::HeadMinus(2)),
        ("ds@HEAD~0", "ds", VersionSpec::Head),
        ("ds@latest", "ds", VersionSpec::Head),
        ("ds@12", "ds", VersionSpec::Number(12)),
        ("a/b@c/ds@3", "a/b@c/ds", VersionSpec::Number(3)),
        ("runs/me@lab", "runs/me@lab", VersionSpec::Head),
    ];
    for (s, path, v) in cases {
        let r: DatasetRef = s.parse().unwrap();
        assert_eq!((r.path().to_str().unwrap(), r.version()), (path, &v), "{s}");
    }
    assert_eq!(
        DatasetRef::new("ds", VersionSpec::HeadMinus(3)).to_string(),
        "ds@HEAD~3"
    );
    // A path whose own `@…` looks like a version keeps an explicit `@HEAD` when printed.
    assert_eq!(DatasetRef::head("runs@5").to_string(), "runs@5@HEAD");
}

#[test]
fn a_bad_version_is_an_error_that_says_what_a_version_is() {
    for s in ["ds@HEAD~x", "ds@head~-1", "ds@1x", "ds@headless"] {
        let e = s.parse::<DatasetRef>().unwrap_err();
        assert_eq!(e.kind(), "format", "{s}");
        assert!(
            e.to_string().contains("a number, HEAD or HEAD~N"),
            "{s}: {e}"
        );
    }
    assert!(""
        .parse::<DatasetRef>()
        .unwrap_err()
        .to_string()
        .contains("empty"));
}
