//! `findernet-sim soak`: recorded sequences replayed in a loop through real agent processes
//! and one broker for a long time, with the memory and CPU time of every process, and the
//! machine's CPU time, sampled as it runs.
//! With chaos, agents and the broker are killed at random (SIGKILL) and restarted at once:
//! the broker restores and checks its database, agents resend what was not acknowledged.
//! A rogue publisher may send damaged messages all along. The report ([`report`]) counts
//! every published keyframe against the database at the end.

pub mod cpu;
pub mod picture;
pub mod report;
pub mod rogue;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use findernet_agent::journal::unix_ms;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::procs::Proc;

/// Random kills during a soak.
#[derive(Clone, Copy, Debug)]
pub struct Chaos {
    /// Mean seconds between agent kills (each 0.5 to 1.5 times this).
    pub agent_every: f64,
    /// Mean seconds between broker kills.
    pub broker_every: f64,
    /// No kill in the last seconds of the run, so every agent can drain.
    pub quiet_end: f64,
    /// Seed of the kill schedule.
    pub seed: u64,
}

/// What a soak run does.
#[derive(Clone, Debug)]
pub struct SoakConfig {
    /// Agent processes.
    pub agents: usize,
    /// Seconds of keyframes.
    pub duration: f64,
    /// Sequence folders (KITTI layout), agent k replays folder k modulo their number.
    pub replay: Vec<PathBuf>,
    /// Keyframes per second per agent.
    pub rate: f64,
    /// A keyframe every n-th scan.
    pub keyframe_every: usize,
    /// Kill and restart processes at random.
    pub chaos: Option<Chaos>,
    /// Run a rogue publisher of damaged messages.
    pub rogue: bool,
    /// Seconds between samples of memory and CPU.
    pub sample_every: f64,
    /// Output folder (database, journals, logs, report).
    pub out: PathBuf,
    /// Folder of the `findernet-agent` and `findernet-broker` binaries.
    pub bin_dir: PathBuf,
    /// Extra arguments for the broker.
    pub broker_args: Vec<String>,
    /// Broker shards sharing the place database (1: one broker; shards run without chaos).
    pub brokers: usize,
    /// Spread the agents' keyframe clocks over the period; otherwise they start together.
    pub stagger: bool,
}

/// One process killed and started again.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Kill {
    /// Seconds into the run.
    pub at_s: f64,
    /// "broker" or "agent_<k>".
    pub process: String,
    /// When the new process was started (Unix ms).
    pub restarted_ms: u64,
}

/// One broker process of the run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct BrokerLife {
    /// Started (Unix ms).
    pub started_ms: u64,
    /// Ready to serve (Unix ms).
    pub ready_ms: u64,
    /// Its ready line (with the database check).
    pub ready_line: String,
}

/// What the orchestrator saw during a run (a field an older orchestrator did not record
/// reads as empty).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct RunRecord {
    /// Start (Unix ms).
    pub start_ms: u64,
    /// End of keyframe making (Unix ms).
    pub end_ms: u64,
    /// Kills, in order.
    pub kills: Vec<Kill>,
    /// Every broker process, in order.
    pub brokers: Vec<BrokerLife>,
    /// The agents' keyframe period (ms).
    pub period_ms: f64,
    /// Each agent's pace origin (Unix ms) with `stagger`: its keyframes fall on it plus
    /// whole periods.
    pub pace_origins: BTreeMap<u32, u64>,
    /// Start times (Unix ms) of each agent's processes.
    pub agent_starts: BTreeMap<u32, Vec<u64>>,
    /// Resident memory samples per process name: (seconds into the run, MiB).
    pub memory: BTreeMap<String, Vec<(f64, f64)>>,
    /// CPU samples per process name: (seconds into the run, CPU seconds that process has
    /// used so far).
    pub cpu: BTreeMap<String, Vec<(f64, f64)>>,
    /// The machine's CPU time samples: (seconds into the run, its times so far).
    pub machine: Vec<(f64, cpu::MachineTimes)>,
}

/// The files of a soak run.
#[derive(Clone, Debug)]
pub struct SoakFiles {
    /// Place database.
    pub db: PathBuf,
    /// Loop log.
    pub loops: PathBuf,
    /// Counters of the running broker (each broker process overwrites it).
    pub broker_stats: PathBuf,
    /// Agent journals.
    pub journals: Vec<PathBuf>,
    /// Rogue publisher's counters.
    pub rogue_stats: PathBuf,
}

impl SoakFiles {
    /// The files of a run in `out` with `agents` agents.
    pub fn new(out: &std::path::Path, agents: usize) -> Self {
        Self {
            db: out.join("places.redb"),
            loops: out.join("loops.jsonl"),
            broker_stats: out.join("broker_stats.json"),
            journals: (0..agents).map(|a| out.join(format!("agent_{a}.journal"))).collect(),
            rogue_stats: out.join("rogue_stats.json"),
        }
    }
}

struct Run<'a> {
    cfg: &'a SoakConfig,
    files: SoakFiles,
    prefix: String,
    record: RunRecord,
    t0: Instant,
}

impl Run<'_> {
    /// The broker, or the shards (the record keeps shard 0's start, whose database holds
    /// every keyframe).
    fn brokers(&mut self) -> Result<Vec<Proc>> {
        if self.cfg.brokers <= 1 {
            return Ok(vec![self.broker()?]);
        }
        let args = self.broker_args();
        let started_ms = unix_ms();
        let program = self.cfg.bin_dir.join("findernet-broker");
        let procs = crate::shards::start(&program, &args, self.cfg.brokers, &self.cfg.out, None)?;
        let ready_line = procs[0].1.clone();
        self.record.brokers.push(BrokerLife { started_ms, ready_ms: unix_ms(), ready_line });
        Ok(procs.into_iter().map(|(p, _)| p).collect())
    }

    fn broker_args(&self) -> Vec<String> {
        let f = &self.files;
        let mut args: Vec<String> = [
            "--db",
            &f.db.display().to_string(),
            "--prefix",
            &self.prefix,
            "--stats",
            &f.broker_stats.display().to_string(),
            "--loops",
            &f.loops.display().to_string(),
            "--tick",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        args.extend(self.cfg.broker_args.iter().cloned());
        args
    }

    fn broker(&mut self) -> Result<Proc> {
        let args = self.broker_args();
        let log = self.cfg.out.join("broker.log");
        let started_ms = unix_ms();
        let mut p = Proc::spawn("broker", &self.cfg.bin_dir.join("findernet-broker"), &args, &log, true)?;
        let ready_line = p.ready_line(&log)?;
        self.record.brokers.push(BrokerLife { started_ms, ready_ms: unix_ms(), ready_line });
        Ok(p)
    }

    fn agent(&mut self, a: usize) -> Result<Proc> {
        let cfg = self.cfg;
        let dir = &cfg.replay[a % cfg.replay.len()];
        // Agents sharing a sequence start at evenly spaced places along it.
        let sharing = cfg.agents.div_ceil(cfg.replay.len());
        let phase = (a / cfg.replay.len()) as f64 / sharing as f64;
        let mut args: Vec<String> = vec![
            "--agent".into(),
            a.to_string(),
            "--replay".into(),
            dir.display().to_string(),
            "--loop".into(),
            "--phase".into(),
            phase.to_string(),
            "--rate".into(),
            cfg.rate.to_string(),
            "--keyframe-every".into(),
            cfg.keyframe_every.to_string(),
            "--until-unix-ms".into(),
            self.record.end_ms.to_string(),
            "--prefix".into(),
            self.prefix.clone(),
            "--journal".into(),
            self.files.journals[a].display().to_string(),
            "--linger".into(),
            "0.5".into(),
        ];
        if cfg.stagger {
            let origin = pace_origin(self.record.start_ms, a, cfg.agents, cfg.rate);
            self.record.pace_origins.insert(a as u32, origin);
            args.extend(["--pace-origin-unix-ms".into(), origin.to_string()]);
        }
        let log = cfg.out.join(format!("agent_{a}.log"));
        self.record.agent_starts.entry(a as u32).or_default().push(unix_ms());
        Proc::spawn(&format!("agent {a}"), &cfg.bin_dir.join("findernet-agent"), &args, &log, false)
    }

    fn rogue(&mut self) -> Result<Proc> {
        let args: Vec<String> = vec![
            "rogue".into(),
            "--prefix".into(),
            self.prefix.clone(),
            "--until-unix-ms".into(),
            self.record.end_ms.to_string(),
            "--stats".into(),
            self.files.rogue_stats.display().to_string(),
        ];
        let log = self.cfg.out.join("rogue.log");
        Proc::spawn("rogue", &std::env::current_exe()?, &args, &log, false)
    }

    /// Sample a process's resident memory and CPU time.
    fn sample(&mut self, name: &str, p: &Proc) {
        let t = self.t0.elapsed().as_secs_f64();
        if let Some(rss) = p.rss_mib() {
            self.record.memory.entry(name.to_owned()).or_default().push((t, rss));
        }
        if let Some(cpu) = findernet_link::procstats::process_cpu_s(p.child.id()) {
            self.record.cpu.entry(name.to_owned()).or_default().push((t, cpu));
        }
    }
}

/// A random wait of 0.5 to 1.5 times `mean` seconds.
fn jitter(rng: &mut ChaCha8Rng, mean: f64) -> Duration {
    Duration::from_secs_f64(mean * rng.random_range(0.5..1.5))
}

/// The chaos of a soak: when the next agent and the next broker are killed.
struct Killer {
    chaos: Chaos,
    rng: ChaCha8Rng,
    next_agent: Instant,
    next_broker: Instant,
}

impl Killer {
    fn new(chaos: Chaos, t0: Instant) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(chaos.seed);
        let next_agent = t0 + jitter(&mut rng, chaos.agent_every);
        let next_broker = t0 + jitter(&mut rng, chaos.broker_every);
        Self { chaos, rng, next_agent, next_broker }
    }

    /// Kill (SIGKILL) and restart a random agent and the broker when their times come.
    fn kill_due(&mut self, run: &mut Run, now: Instant, agents: &mut [Proc], broker: &mut Proc) -> Result<()> {
        if now >= self.next_agent {
            let a = self.rng.random_range(0..agents.len());
            if agents[a].running() {
                agents[a].kill()?;
                tracing::info!(agent = a, "killed agent");
                agents[a] = run.agent(a)?;
                let at_s = run.t0.elapsed().as_secs_f64();
                run.record.kills.push(Kill { at_s, process: format!("agent_{a}"), restarted_ms: unix_ms() });
            }
            self.next_agent = now + jitter(&mut self.rng, self.chaos.agent_every);
        }
        if now >= self.next_broker {
            broker.kill()?;
            tracing::info!("killed broker");
            let at_s = run.t0.elapsed().as_secs_f64();
            *broker = run.broker()?;
            run.record.kills.push(Kill { at_s, process: "broker".into(), restarted_ms: unix_ms() });
            self.next_broker = Instant::now() + jitter(&mut self.rng, self.chaos.broker_every);
        }
        Ok(())
    }
}

/// Whether every agent has ended; an agent that failed is an error naming its logs.
fn all_ended(agents: &mut [Proc], out: &std::path::Path) -> Result<bool> {
    let mut done = true;
    for p in agents {
        match p.child.try_wait()? {
            None => done = false,
            Some(s) if !s.success() => bail!("{} failed ({s}); see its log in {}", p.name, out.display()),
            Some(_) => {}
        }
    }
    Ok(done)
}

/// Agent `a`'s pace origin (Unix ms) when `agents` agents making `rate` keyframes/s spread
/// their clocks evenly over one period from `start_ms`, as independent robots' clocks are.
pub fn pace_origin(start_ms: u64, a: usize, agents: usize, rate: f64) -> u64 {
    start_ms + (1e3 / rate * a as f64 / agents.max(1) as f64).round() as u64
}

/// Run the soak: start the broker and the agents, sample memory, kill and restart
/// processes if asked, wait for every agent to drain, stop the broker. `progress` gets the
/// seconds elapsed.
pub fn run(cfg: &SoakConfig, progress: &dyn Fn(f64)) -> Result<(SoakFiles, RunRecord)> {
    if cfg.replay.is_empty() || cfg.agents == 0 {
        bail!("a soak needs at least one agent and one --replay folder");
    }
    let files = SoakFiles::new(&cfg.out, cfg.agents);
    for f in [&files.db, &files.loops, &files.broker_stats, &files.rogue_stats].into_iter().chain(&files.journals) {
        let _ = std::fs::remove_file(f);
    }
    for k in 0..cfg.agents {
        let _ = std::fs::remove_file(cfg.out.join(format!("agent_{k}.log")));
    }
    let _ = std::fs::remove_file(cfg.out.join("broker.log"));
    let start_ms = unix_ms();
    let mut run = Run {
        cfg,
        files,
        prefix: format!("fnsk_{}_", std::process::id()),
        record: RunRecord {
            start_ms,
            end_ms: start_ms + (cfg.duration * 1e3) as u64,
            period_ms: 1e3 / cfg.rate,
            ..RunRecord::default()
        },
        t0: Instant::now(),
    };
    if cfg.brokers > 1 && cfg.chaos.is_some() {
        bail!("--chaos kills and restarts the one broker: run shards (--brokers {}) without it", cfg.brokers);
    }
    crate::shards::remove_others(&run.files.db, &run.files.broker_stats);
    let mut brokers = run.brokers()?;
    let mut agents: Vec<Proc> = (0..cfg.agents).map(|a| run.agent(a)).collect::<Result<_>>()?;
    let mut rogue = if cfg.rogue { Some(run.rogue()?) } else { None };
    let end = run.t0 + Duration::from_secs_f64(cfg.duration);
    let mut kills = cfg.chaos.map(|c| Killer::new(c, run.t0));
    let mut next_sample = run.t0;
    loop {
        let now = Instant::now();
        if now >= next_sample {
            if let Some(m) = cpu::MachineTimes::now() {
                run.record.machine.push((run.t0.elapsed().as_secs_f64(), m));
            }
            for (i, b) in brokers.iter().enumerate() {
                run.sample(&if i == 0 { "broker".into() } else { format!("broker_{i}") }, b);
            }
            for (a, p) in agents.iter().enumerate() {
                run.sample(&format!("agent_{a}"), p);
            }
            progress(run.t0.elapsed().as_secs_f64());
            next_sample += Duration::from_secs_f64(cfg.sample_every.max(0.1));
        }
        if let Some(k) = kills.as_mut().filter(|k| now + Duration::from_secs_f64(k.chaos.quiet_end) < end) {
            k.kill_due(&mut run, now, &mut agents, &mut brokers[0])?;
        }
        if let Some(i) = brokers.iter_mut().position(|b| !b.running()) {
            bail!("a broker died on its own; see {}", cfg.out.join(crate::shards::log_name(i)).display());
        }
        if all_ended(&mut agents, &cfg.out)? {
            break;
        }
        if now > end + Duration::from_secs(180) {
            bail!("agents still running 180 s after the end; see their logs in {}", cfg.out.display());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Some(r) = &mut rogue {
        r.stop(Duration::from_secs(5))?;
    }
    for (i, b) in brokers.iter_mut().enumerate() {
        let status = b.stop(Duration::from_secs(30))?;
        if !status.success() {
            bail!("{} failed ({status}); see {}", b.name, cfg.out.join(crate::shards::log_name(i)).display());
        }
    }
    let files = run.files.clone();
    Ok((files, run.record))
}

/// The default binary folder: next to this program.
pub fn default_bin_dir() -> Result<PathBuf> {
    Ok(std::env::current_exe()?.parent().context("program folder")?.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record of an orchestrator from before the CPU samples (no `cpu`, no `machine`)
    /// still reads, with those empty.
    #[test]
    fn an_older_record_reads_without_its_cpu_samples() {
        let text = r#"{"start_ms":1000,"end_ms":61000,"kills":[],"brokers":[],"period_ms":500.0,
            "pace_origins":{},"agent_starts":{"0":[1000]},"memory":{"broker":[[1.0,40.0]]}}"#;
        let r: RunRecord = serde_json::from_str(text).unwrap();
        assert_eq!((r.start_ms, r.end_ms, r.agent_starts[&0].as_slice()), (1000, 61000, &[1000][..]));
        assert!(r.cpu.is_empty() && r.machine.is_empty());
        assert_eq!(r.memory["broker"], vec![(1.0, 40.0)]);
    }

    /// Spread clocks: 16 agents at 2 keyframes/s are 31-32 ms apart, all within one period.
    #[test]
    fn pace_origins_spread_over_one_period() {
        let origins: Vec<u64> = (0..16).map(|a| pace_origin(1_000, a, 16, 2.0) - 1_000).collect();
        assert_eq!(origins[..3], [0, 31, 63]);
        assert_eq!(origins[15], 469);
        assert!(origins.windows(2).all(|w| (31..=32).contains(&(w[1] - w[0]))), "{origins:?}");
    }
}
