//! Broker shards as the orchestrators start them: each shard's files, flags and log, all
//! started before any is waited for (a shard waits for the others before it is ready).

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

use crate::procs::Proc;

/// Most broker shards of a run (the shared-memory link's limit).
pub const MAX_BROKERS: usize = findernet_link::ipc::MAX_BROKERS;

/// Shard `i`'s database and stats files, given shard 0's (`places_<i>.redb` and
/// `broker_stats_<i>.json` beside them for the others).
pub fn files(db: &Path, stats: &Path, i: usize) -> (PathBuf, PathBuf) {
    if i == 0 {
        return (db.to_path_buf(), stats.to_path_buf());
    }
    let near = |p: &Path, name: String| p.parent().unwrap_or(Path::new(".")).join(name);
    (near(db, format!("places_{i}.redb")), near(stats, format!("broker_stats_{i}.json")))
}

/// The other shards' files that exist (none for one broker).
pub fn others(db: &Path, stats: &Path) -> Vec<(PathBuf, PathBuf)> {
    (1..MAX_BROKERS).map(|i| files(db, stats, i)).take_while(|(d, _)| d.is_file()).collect()
}

/// Remove the other shards' files of an earlier run.
pub fn remove_others(db: &Path, stats: &Path) {
    for i in 1..MAX_BROKERS {
        let (d, s) = files(db, stats, i);
        let _ = (std::fs::remove_file(d), std::fs::remove_file(s));
    }
}

/// Shard `i`'s log file name.
pub fn log_name(i: usize) -> String {
    if i == 0 { "broker.log".into() } else { format!("broker_{i}.log") }
}

/// Shard `i` of `n`'s arguments from one broker's (which name `--db` and `--stats`): its
/// own database and stats file, the shard flags; the loop log and the map stay with shard 0.
fn shard_args(args: &[String], i: usize, n: usize, endpoints: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    let mut it = args.iter();
    let (mut db, mut stats) = (PathBuf::new(), PathBuf::new());
    while let Some(a) = it.next() {
        match a.as_str() {
            "--db" => db = it.next().map(PathBuf::from).unwrap_or_default(),
            "--stats" => stats = it.next().map(PathBuf::from).unwrap_or_default(),
            "--loops" | "--map-out" if i > 0 => {
                it.next();
            }
            _ => out.push(a.clone()),
        }
    }
    let (db, stats) = files(&db, &stats, i);
    out.extend(["--db".into(), db.display().to_string(), "--stats".into(), stats.display().to_string()]);
    out.extend(["--shards".into(), n.to_string(), "--shard-index".into(), i.to_string()]);
    out.extend(["--shard-endpoints".into(), endpoints.join(",")]);
    out
}

/// Start `n` brokers with `args` (one broker as it is when `n` is 1; else shards with
/// loopback endpoints of this process's own ports), logs in `out`, in network namespace
/// `ns` if given; wait until each is ready and return them with their ready lines.
pub fn start(program: &Path, args: &[String], n: usize, out: &Path, ns: Option<&str>) -> Result<Vec<(Proc, String)>> {
    if n == 0 || n > MAX_BROKERS {
        bail!("--brokers {n}: 1 to {MAX_BROKERS} shards");
    }
    let base = 40_000 + (std::process::id() % 5_000) as u16 * MAX_BROKERS as u16;
    let endpoints: Vec<String> = (0..n).map(|i| format!("tcp/127.0.0.1:{}", base + i as u16)).collect();
    let mut procs = Vec::new();
    for i in 0..n {
        let a = if n == 1 { args.to_vec() } else { shard_args(args, i, n, &endpoints) };
        let log = out.join(log_name(i));
        let _ = std::fs::remove_file(&log);
        let name = if n == 1 { "broker".to_string() } else { format!("broker shard {i}") };
        procs.push((Proc::spawn_in(ns, &name, program, &a, &log, true)?, log));
    }
    procs
        .into_iter()
        .map(|(mut p, log)| {
            let line = p.ready_line(&log)?;
            Ok((p, line))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A shard's flags name its own files and its place in the set; shard 0 keeps the loop
    /// log and the map, the others drop them.
    #[test]
    fn shards_get_their_own_files_and_flags() {
        let args: Vec<String> =
            ["--db", "/r/places.redb", "--stats", "/r/broker_stats.json", "--loops", "/r/l.jsonl", "--tick", "1"]
                .map(String::from)
                .into();
        let e = vec!["tcp/a".to_string(), "tcp/b".to_string()];
        let zero = shard_args(&args, 0, 2, &e).join(" ");
        assert!(zero.contains("--loops /r/l.jsonl") && zero.contains("--db /r/places.redb"), "{zero}");
        let one = shard_args(&args, 1, 2, &e).join(" ");
        assert!(!one.contains("--loops"), "{one}");
        assert!(one.contains("--db /r/places_1.redb --stats /r/broker_stats_1.json"), "{one}");
        assert!(one.contains("--tick 1"), "{one}");
        assert!(one.ends_with("--shards 2 --shard-index 1 --shard-endpoints tcp/a,tcp/b"), "{one}");
    }
}
