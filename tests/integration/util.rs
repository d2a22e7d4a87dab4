//! Helpers: locate the executables and the real data, run commands.

use std::path::PathBuf;
use std::process::{Command, Output};

/// Path of a workspace executable in the same target profile folder as this test.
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
    path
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
