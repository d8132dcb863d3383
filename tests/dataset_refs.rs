//! Every reading command of `collab-data` takes the same dataset reference forms (`DIR`,
//! `DIR@N`, `DIR@HEAD`, `DIR@HEAD~k`, any case) and answers for that version.

mod versions_support;

use std::path::Path;
use std::process::Command;
use versions_support::*;

fn out(args: &[String]) -> std::process::Output {
    Command::new(BIN)
        .args(args)
        .env_remove("COLLAB_FAULT")
        .output()
        .unwrap()
}

fn json(args: &[String]) -> serde_json::Value {
    let o = ok(out(args));
    serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("{args:?}: {e}: {}", String::from_utf8_lossy(&o.stdout)))
}

#[test]
fn every_command_reads_the_version_a_reference_names() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    for i in 0..3 {
        let rec = dir.path().join(format!("r{i}.mcap"));
        write_recording(&rec, &format!("rec-{i}"), &[(&format!("e{i}"), 3 + i)]);
        ok(run(ingest_cmd(&ds, &[&rec])));
    }
    let d = ds.display().to_string();
    // Version 2 of 3, in every spelling.
    let forms = [
        format!("{d}@2"),
        format!("{d}@HEAD~1"),
        format!("{d}@head~1"),
        format!("{d}@Head~1"),
    ];
    let mut seen = Vec::new();
    for f in &forms {
        let info = json(&["info".into(), f.clone(), "--json".into()]);
        assert_eq!(info["total_episodes"], 2, "{f}: {info:#}");
        let eps = json(&["episodes".into(), f.clone(), "--json".into()]);
        assert_eq!(eps.as_array().unwrap().len(), 2, "{f}");
        let stats = json(&["stats".into(), f.clone(), "--json".into()]);
        let shown = json(&["show".into(), f.clone(), "1".into(), "--json".into()]);
        let v = out(&["validate".into(), f.clone()]);
        assert!(
            v.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&v.stderr)
        );
        let png = dir.path().join(format!("frame-{}.png", seen.len()));
        ok(out(&[
            "frame".into(),
            f.clone(),
            "--episode".into(),
            "1".into(),
            "--frame".into(),
            "0".into(),
            "--out".into(),
            png.display().to_string(),
        ]));
        let co = dir.path().join(format!("co-{}", seen.len()));
        let c = json(&[
            "checkout".into(),
            f.clone(),
            "--out".into(),
            co.display().to_string(),
            "--json".into(),
        ]);
        assert_eq!(c["version"], 2, "{f}");
        seen.push((info, eps, stats, shown, std::fs::read(&png).unwrap()));
    }
    assert!(
        seen.windows(2).all(|w| w[0] == w[1]),
        "the spellings of one version disagree"
    );
    // HEAD (no suffix) is version 3, and differs.
    let head = json(&["info".into(), d.clone(), "--json".into()]);
    assert_eq!(head["total_episodes"], 3);
    // A version past HEAD, or a malformed one, is refused with what is wrong.
    for (bad, says) in [
        (format!("{d}@9"), "no version 9"),
        (format!("{d}@HEAD~7"), "only 4 version(s)"),
        (format!("{d}@HEAD~x"), "not a version"),
    ] {
        let o = out(&["info".into(), bad.clone()]);
        assert!(!o.status.success(), "{bad}");
        let msg = String::from_utf8_lossy(&o.stderr);
        assert!(msg.contains(says), "{bad}: {msg}");
    }
    // Commands that work on the whole dataset refuse a pinned one.
    let o = out(&["verify".into(), format!("{d}@1")]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("not one version"));
    assert!(Path::new(&ds).exists());
}
