//! The real `collab-data` binary, on what it prints:
//!
//! - stdout closed early (`collab-data episodes DS | head -1`): no panic, nothing on stderr,
//!   and the exit status the command would have had anyway (0; 1 for `validate` finding
//!   violations) — every reading command, both with the pipe closed before the command writes
//!   and with it closed after one line of an output larger than the pipe's buffer.
//! - a stored PNG damaged at rest (one flipped byte in its compressed data, in the data file):
//!   `validate` reports its episode, frame and camera and exits 1 (`--shallow` does not see
//!   it); `frame` refuses to export it (exit 2, file/episode/frame/camera named, nothing
//!   written) and exports an intact frame byte for byte.

use collab_ingest::{Actor, EpisodeMeta, RecordingWriter, StepInput, WriterOptions};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_collab-data");
const CAMERA: &str = "observation.images.main";
const DATA0: &str = "data/chunk-000/file-000.parquet";

const W: u32 = 32;
const H: u32 = 24;

/// CRC-32 (PNG's, bitwise).
fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let crc = crc32(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// A W x H RGB PNG of noise seeded by `seed`, its deflate stream in stored (uncompressed)
/// blocks: the pixels appear as they are in the file, and in a data file, where snappy leaves
/// incompressible bytes as they are. (The root package has no image encoder; this is the
/// whole format.)
fn noise_png(seed: u64) -> Vec<u8> {
    // splitmix64
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut raw = Vec::new();
    for _ in 0..H {
        raw.push(0); // filter: none
        raw.extend((0..W * 3).map(|_| (next() >> 56) as u8));
    }
    let mut z = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = raw.chunks(65_535).collect();
    for (i, b) in blocks.iter().enumerate() {
        z.push(u8::from(i + 1 == blocks.len()));
        z.extend_from_slice(&(b.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(b.len() as u16)).to_le_bytes());
        z.extend_from_slice(b);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &v in &raw {
        a = (a + v as u32) % 65_521;
        b = (b + a) % 65_521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&W.to_be_bytes());
    ihdr.extend_from_slice(&H.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]); // 8-bit RGB
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(&mut png, b"IDAT", &z);
    chunk(&mut png, b"IEND", &[]);
    png
}

/// The frame of episode `e`, step `k`.
fn frame_png(e: usize, k: usize) -> Vec<u8> {
    noise_png((e * 100_000 + k) as u64)
}

fn meta(task: &str) -> EpisodeMeta {
    EpisodeMeta {
        task: task.into(),
        instruction: format!("do {task}"),
        source: "test/cli-output".into(),
        policy: "tiny@1".into(),
        success: true,
        ..EpisodeMeta::example(4, 2, W, H)
    }
}

/// A recording with one episode per length; step k of episode e shows `frame_png(e, k)`.
fn write_recording(path: &Path, lengths: &[usize]) {
    let mut w = RecordingWriter::create(path, WriterOptions::default()).unwrap();
    for (e, &steps) in lengths.iter().enumerate() {
        w.start_episode(&meta(if e % 2 == 0 { "reach-v3" } else { "push-v3" }))
            .unwrap();
        for k in 0..steps {
            let state: Vec<f32> = (0..4).map(|i| (k * 10 + i + e) as f32).collect();
            let actor = if k % 4 == 3 {
                Actor::Expert
            } else {
                Actor::Policy
            };
            let png = frame_png(e, k);
            let images: [&[u8]; 1] = [&png];
            w.step(&StepInput {
                timestamp_s: k as f64 / 10.0,
                observation_state: &state,
                action: &[0.5, -0.5],
                actor,
                expert_kind: if actor == Actor::Expert {
                    "scripted"
                } else {
                    ""
                },
                expert_latency_s: if actor == Actor::Expert { 0.1 } else { 0.0 },
                reward: k as f32,
                success: k + 1 == steps,
                images: &images,
                log_time: None,
            })
            .unwrap();
        }
        w.end_episode(true, "success").unwrap();
    }
    w.finish().unwrap();
}

fn run(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let mut c = Command::new(BIN);
    for a in args {
        c.arg(a);
    }
    c.output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A dataset made by `collab-data ingest` from one recording (episode lengths `lengths`).
fn dataset(dir: &Path, name: &str, lengths: &[usize]) -> PathBuf {
    let rec = dir.join(format!("{name}.mcap"));
    write_recording(&rec, lengths);
    let ds = dir.join(name);
    let out = run(&[
        &"ingest",
        &rec,
        &"--dataset",
        &ds,
        &"--quiet",
        &"--no-quarantine",
    ]);
    assert!(
        out.status.success(),
        "ingest: {}\n{}",
        text(&out.stdout),
        text(&out.stderr)
    );
    ds
}

/// Runs `args` with stdout a pipe whose read end is closed after `lines` lines (0: at once,
/// before the command can have written anything); the exit code and stderr.
fn with_stdout_closed(args: &[&dyn AsRef<std::ffi::OsStr>], lines: usize) -> (Option<i32>, String) {
    let mut c = Command::new(BIN);
    for a in args {
        c.arg(a);
    }
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    if lines > 0 {
        let mut r = BufReader::new(stdout);
        for _ in 0..lines {
            let mut line = String::new();
            assert!(
                r.read_line(&mut line).unwrap() > 0,
                "fewer than {lines} lines"
            );
        }
        drop(r);
    } else {
        drop(stdout);
    }
    let out = child.wait_with_output().unwrap();
    (out.status.code(), text(&out.stderr))
}

#[test]
fn a_closed_stdout_ends_output_quietly_with_the_commands_own_status() {
    let dir = tempfile::tempdir().unwrap();
    // One episode of 800 frames, 150 of 4: `show 0` and `episodes` print over 64 KiB.
    let lengths: Vec<usize> = std::iter::once(800)
        .chain(std::iter::repeat_n(4, 150))
        .collect();
    let ds = dataset(dir.path(), "big", &lengths);
    let png = dir.path().join("frame.png");
    // checkout writes a new folder each run; the command list runs each twice.
    let co_ref = format!("{}@1", ds.display());
    let co_out = dir.path().join("co");
    let commands: Vec<(&str, Vec<&dyn AsRef<std::ffi::OsStr>>)> = vec![
        ("info", vec![&"info", &ds]),
        ("info --json", vec![&"info", &ds, &"--json"]),
        ("episodes", vec![&"episodes", &ds]),
        ("episodes --json", vec![&"episodes", &ds, &"--json"]),
        ("show", vec![&"show", &ds, &"0"]),
        ("show --json", vec![&"show", &ds, &"0", &"--json"]),
        ("stats", vec![&"stats", &ds]),
        ("stats --json", vec![&"stats", &ds, &"--json"]),
        ("validate", vec![&"validate", &ds]),
        ("validate --json", vec![&"validate", &ds, &"--json"]),
        ("log", vec![&"log", &ds]),
        ("log --json", vec![&"log", &ds, &"--json"]),
        ("diff", vec![&"diff", &ds, &"0", &"HEAD"]),
        ("diff --json", vec![&"diff", &ds, &"0", &"HEAD", &"--json"]),
        ("verify", vec![&"verify", &ds]),
        ("verify --json", vec![&"verify", &ds, &"--json"]),
        ("gc --dry-run", vec![&"gc", &ds, &"--dry-run"]),
        ("repair", vec![&"repair", &ds]),
        ("checkout", vec![&"checkout", &co_ref, &"--out", &co_out]),
        (
            "frame",
            vec![
                &"frame",
                &ds,
                &"--episode",
                &"1",
                &"--frame",
                &"2",
                &"--out",
                &png,
            ],
        ),
    ];
    for (name, args) in &commands {
        // Each runs with its stdout readable first, so it is known to succeed and print.
        let _ = std::fs::remove_dir_all(&co_out);
        let out = run(args);
        assert!(
            out.status.success(),
            "{name}: {}\n{}",
            text(&out.stdout),
            text(&out.stderr)
        );
        assert!(!out.stdout.is_empty(), "{name} printed nothing");
        let _ = std::fs::remove_dir_all(&co_out);
        let (code, stderr) = with_stdout_closed(args, 0);
        assert!(
            !stderr.contains("panicked"),
            "{name} panicked on a closed stdout:\n{stderr}"
        );
        assert_eq!(
            stderr, "",
            "{name}: a closed stdout prints nothing on stderr"
        );
        assert_eq!(code, Some(0), "{name}: exit status with stdout closed");
    }
    // Larger than a pipe's buffer (64 KiB): the command is still writing when the reader
    // goes away after one line, as with `| head -1`.
    for (name, args, lines) in [
        (
            "show --json",
            vec![&"show" as &dyn AsRef<std::ffi::OsStr>, &ds, &"0", &"--json"],
            1,
        ),
        ("episodes --json", vec![&"episodes", &ds, &"--json"], 1),
        (
            "show --limit 800",
            vec![&"show", &ds, &"0", &"--limit", &"800"],
            5,
        ),
    ] {
        let size = run(&args).stdout.len();
        assert!(
            size > 64 * 1024,
            "{name}: only {size} bytes, the pipe would take them all"
        );
        let (code, stderr) = with_stdout_closed(&args, lines);
        assert!(
            !stderr.contains("panicked"),
            "{name} | head -{lines} panicked:\n{stderr}"
        );
        assert_eq!(stderr, "", "{name} | head -{lines}");
        assert_eq!(code, Some(0), "{name} | head -{lines}: exit status");
    }
}

/// Where `needle` occurs in `hay`.
fn find_all(hay: &[u8], needle: &[u8]) -> Vec<usize> {
    (0..hay.len().saturating_sub(needle.len()) + 1)
        .filter(|&i| hay[i..].starts_with(needle))
        .collect()
}

/// The byte range of the data of the first IDAT chunk of a PNG.
fn idat_data(png: &[u8]) -> std::ops::Range<usize> {
    let mut at = 8;
    while at + 8 <= png.len() {
        let len = u32::from_be_bytes(png[at..at + 4].try_into().unwrap()) as usize;
        if &png[at + 4..at + 8] == b"IDAT" {
            return at + 8..at + 8 + len;
        }
        at += 12 + len;
    }
    panic!("no IDAT chunk");
}

#[test]
fn a_png_damaged_at_rest_is_reported_by_validate_and_refused_by_frame() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dataset(dir.path(), "damaged", &[6]);
    let pngs: Vec<Vec<u8>> = (0..6).map(|k| frame_png(0, k)).collect();
    let out = dir.path().join("ok.png");
    let exported = run(&[
        &"frame",
        &ds,
        &"--episode",
        &"0",
        &"--frame",
        &"3",
        &"--out",
        &out,
    ]);
    assert!(exported.status.success(), "{}", text(&exported.stderr));
    assert_eq!(
        std::fs::read(&out).unwrap(),
        pngs[3],
        "the stored PNG, exported as it is"
    );

    // Flip one byte in the middle of frame 3's IDAT data where it lies in the data file
    // (snappy keeps the noise as it is; parquet pages carry no checksum).
    let data = ds.join(DATA0);
    let mut bytes = std::fs::read(&data).unwrap();
    let idat = idat_data(&pngs[3]);
    // The pixels inside it (the PNGs' common header bytes may be stored as back-references).
    let needle = &pngs[3][idat.start + 16..idat.end - 16];
    let at = find_all(&bytes, needle);
    assert_eq!(
        at.len(),
        1,
        "frame 3's pixels are stored once in {DATA0}, found at {at:?}"
    );
    bytes[at[0] + needle.len() / 2] ^= 0x10;
    // In place: the live file may be a hard link the dataset's store shares.
    std::fs::OpenOptions::new()
        .write(true)
        .open(&data)
        .and_then(|mut f| std::io::Write::write_all(&mut f, &bytes))
        .unwrap();

    let v = run(&[&"validate", &ds]);
    let stdout = text(&v.stdout);
    assert_eq!(v.status.code(), Some(1), "{stdout}\n{}", text(&v.stderr));
    let bad: Vec<&str> = stdout
        .lines()
        .filter(|l| l.contains("does not decode"))
        .collect();
    assert_eq!(bad.len(), 1, "{stdout}");
    assert!(
        bad[0].contains(&format!(
            "{DATA0}: `{CAMERA}`: episode 0 frame 3 (row 3): image does not decode"
        )),
        "{stdout}"
    );
    assert!(stdout.ends_with("1 violation(s)\n"), "{stdout}");
    let v = run(&[&"validate", &ds, &"--json"]);
    let report: serde_json::Value = serde_json::from_slice(&v.stdout).unwrap();
    assert_eq!(report["valid"], false);
    assert_eq!(report["images"], "decoded");
    assert_eq!(report["violations"][0]["field"], CAMERA);
    // Headers only: blind to it, and says so.
    let v = run(&[&"validate", &ds, &"--shallow"]);
    assert_eq!(v.status.code(), Some(0), "{}", text(&v.stdout));
    assert!(
        text(&v.stdout).contains("valid (image headers only: --shallow)"),
        "{}",
        text(&v.stdout)
    );
    // A closed stdout does not turn "invalid" into success.
    let (code, stderr) = with_stdout_closed(&[&"validate", &ds], 0);
    assert_eq!((code, stderr.as_str()), (Some(1), ""));

    let refused = dir.path().join("refused.png");
    let f = run(&[
        &"frame",
        &ds,
        &"--episode",
        &"0",
        &"--frame",
        &"3",
        &"--out",
        &refused,
    ]);
    let stderr = text(&f.stderr);
    assert_eq!(f.status.code(), Some(2), "{}\n{stderr}", text(&f.stdout));
    assert!(f.stdout.is_empty(), "{}", text(&f.stdout));
    for part in [
        "episode 0 frame 3",
        CAMERA,
        DATA0,
        "does not decode",
        "nothing written",
    ] {
        assert!(
            stderr.contains(part),
            "frame's error names {part:?}: {stderr}"
        );
    }
    assert!(!refused.exists(), "frame wrote the damaged image");
    // The frames around it still export, byte for byte.
    let f = run(&[
        &"frame",
        &ds,
        &"--episode",
        &"0",
        &"--frame",
        &"4",
        &"--out",
        &out,
    ]);
    assert!(f.status.success(), "{}", text(&f.stderr));
    assert_eq!(std::fs::read(&out).unwrap(), pngs[4]);
}
