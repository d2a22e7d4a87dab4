//! Helpers: locate the executables and the real data, run commands.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, OnceLock, PoisonError};
use std::time::SystemTime;

/// Path of a workspace executable in the same target profile folder as this test. It must
/// be newer than every workspace file it was built from: a test never runs a stale build.
/// Those files are the ones cargo's dep-info (`<name>.d` beside it) lists, so a change to a
/// test-only module, which the executable does not contain, does not make it stale; without
/// a dep-info file, every source of its crates counts.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/integration-HASH -> target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target profile folder");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not built: run `cargo build --workspace --bins` first (looked for {})",
        name,
        path.display()
    );
    let built = modified(&path).expect("executable time");
    let listed = dir.join(format!("{name}.d"));
    let newest = std::fs::read_to_string(&listed).ok().map_or_else(|| newest_source(name), |d| newest_listed(&d));
    if let Some((changed, source)) = newest {
        assert!(
            built >= changed,
            "{} is older than {}: run `cargo build --workspace --bins` first",
            path.display(),
            source.display()
        );
    }
    path
}

fn modified(path: &Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

/// The most recently changed workspace file among those a dep-info file lists as the
/// executable's inputs (`target: input input ...`, spaces in a path escaped), and when.
fn newest_listed(dep_info: &str) -> Option<(SystemTime, PathBuf)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent()?;
    let (_, inputs) = dep_info.lines().next()?.split_once(": ")?;
    let unescaped = inputs.replace("\\ ", "\u{0}");
    unescaped
        .split(' ')
        .filter(|f| !f.is_empty())
        .map(|f| PathBuf::from(f.replace('\u{0}', " ")))
        .filter(|p| p.starts_with(root))
        .filter_map(|p| Some((modified(&p)?, p)))
        .max_by_key(|(t, _)| *t)
}

/// The folders an executable is built from (its crate and the workspace crates it uses).
fn crates_of(name: &str) -> &'static [&'static str] {
    match name {
        "findernet" => &["common"],
        "findernet-agent" => &["common", "agent"],
        "findernet-broker" => &["common", "broker"],
        _ => &["common", "agent", "broker", "sim"],
    }
}

/// Newest source time and file, by executable.
type Newest = HashMap<String, Option<(SystemTime, PathBuf)>>;

/// The most recently changed Rust source or manifest an executable is built from, and when.
fn newest_source(exe: &str) -> Option<(SystemTime, PathBuf)> {
    static NEWEST: OnceLock<Mutex<Newest>> = OnceLock::new();
    let mut cache = NEWEST.get_or_init(Default::default).lock().unwrap_or_else(PoisonError::into_inner);
    cache
        .entry(exe.to_owned())
        .or_insert_with(|| {
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent()?;
            let mut newest: Option<(SystemTime, PathBuf)> = None;
            let mut stack: Vec<PathBuf> = crates_of(exe).iter().map(|c| root.join(c)).collect();
            while let Some(d) = stack.pop() {
                for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
                    let p = e.path();
                    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
                    // The science crate's executable is not built from the transport crate.
                    let transport = p == root.join("common/link") && crates_of(exe) == ["common"];
                    if p.is_dir() && !transport && !matches!(name, "target" | "tests" | "benches" | "weights") {
                        stack.push(p);
                    } else if (name.ends_with(".rs") || name == "Cargo.toml")
                        && let Some(t) = modified(&p)
                        && newest.as_ref().is_none_or(|(n, _)| t > *n)
                    {
                        newest = Some((t, p));
                    }
                }
            }
            newest
        })
        .clone()
}

/// The shared real-data folder (`$FINDERNET_REAL_DATA` or `../shared/data/real`).
pub fn real_data() -> PathBuf {
    let dir = std::env::var_os("FINDERNET_REAL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/real").into());
    assert!(dir.is_dir(), "real test data not found: looked in {}", dir.display());
    dir
}

/// Run an executable with arguments and return its output.
pub fn run(name: &str, args: &[&str]) -> Output {
    Command::new(bin(name))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
}

/// Run and require success; returns stdout.
pub fn run_ok(name: &str, args: &[&str]) -> String {
    let out = run(name, args);
    assert!(out.status.success(), "{name} {args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Run and require a clean failure: a non-zero exit code (not a panic or a signal); returns stderr.
pub fn run_err(name: &str, args: &[&str]) -> String {
    let out = run(name, args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{name} {args:?} should fail with exit code 1: {stderr}");
    assert!(!stderr.contains("panicked"), "{name} {args:?} panicked: {stderr}");
    stderr
}

/// A dep-info line gives the newest of the workspace files it lists (escaped spaces read
/// back), and files outside the workspace, such as registry sources, do not count.
#[test]
fn dep_info_inputs_outside_the_workspace_do_not_count() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace root");
    let dir = tempfile::tempdir_in(env!("CARGO_MANIFEST_DIR")).expect("a folder in the workspace");
    let (old, new) = (dir.path().join("old input.rs"), dir.path().join("new.rs"));
    std::fs::write(&old, "").unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(&new, "").unwrap();
    let outside = std::env::temp_dir().join("findernet_dep_info_outside.rs");
    assert!(!outside.starts_with(root), "the temporary folder is outside the workspace");
    std::fs::write(&outside, "").unwrap();
    let esc = |p: &Path| p.display().to_string().replace(' ', "\\ ");
    let line = format!("target/debug/x: {} {} {}\n{}:\n", esc(&old), esc(&new), esc(&outside), esc(&new));
    assert_eq!(newest_listed(&line).map(|n| n.1), Some(new.clone()));
    let line = format!("target/debug/x: {} {}\n", esc(&old), esc(&outside));
    assert_eq!(newest_listed(&line).map(|n| n.1), Some(old), "the escaped space is part of the path");
}
