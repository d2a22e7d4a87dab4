//! The services' settings files: `--config FILE` with the flags given over it, and
//! `--print-config`, on the real executables (no link is opened for printing).

use crate::util::{run_err, run_ok};

/// The broker prints the settings in force: a flag over the file, the file over the
/// defaults, and the defaults for what neither names; the printed text, given back as the
/// file, prints the same.
#[test]
fn broker_prints_the_file_under_its_flags() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("broker.toml");
    std::fs::write(&file, "db = \"file.redb\"\n[ipc]\nprefix = \"from_file_\"\n[places]\nverify = 9\n").unwrap();
    let f = file.to_str().unwrap();
    let printed = run_ok("findernet-broker", &["--config", f, "--db", "flag.redb", "--print-config"]);
    for line in ["db = \"flag.redb\"", "prefix = \"from_file_\"", "verify = 9", "candidates = 5", "tick_s = 5.0"] {
        assert!(printed.lines().any(|l| l.trim() == line), "no `{line}` in\n{printed}");
    }
    let head = printed.lines().next().unwrap();
    assert!(head.starts_with('#') && head.contains("keys") && !head.contains(" db"), "{head}");
    let again = dir.path().join("again.toml");
    std::fs::write(&again, &printed).unwrap();
    assert_eq!(run_ok("findernet-broker", &["--config", again.to_str().unwrap(), "--print-config"]), printed);
}

/// The agent does the same, and names what is wrong in a file or missing from the settings.
#[test]
fn agent_prints_its_settings_and_names_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("agent.toml");
    std::fs::write(&file, "agent = 4\n[schedule]\nrate = 5.0\n[delivery]\nlinger_s = 1.0\n").unwrap();
    let f = file.to_str().unwrap();
    let printed = run_ok("findernet-agent", &["--config", f, "--rate", "3", "--print-config"]);
    for line in ["agent = 4", "rate = 3.0", "linger_s = 1.0", "ack_timeout_s = 2.0", "kind = \"ipc\""] {
        assert!(printed.lines().any(|l| l.trim() == line), "no `{line}` in\n{printed}");
    }
    std::fs::write(&file, "[schedule]\nrates = 5.0\n").unwrap();
    let e = run_err("findernet-agent", &["--config", f, "--agent", "1", "--replay", "x"]);
    assert!(e.contains("rates") && e.contains("agent.toml"), "{e}");
    let e = run_err("findernet-agent", &["--replay", "x"]);
    assert!(e.contains("--agent"), "{e}");
    let e = run_err("findernet-broker", &["--prefix", "p_"]);
    assert!(e.contains("--db"), "{e}");
}
