//! `findernet-sim soak`: its arguments, the run, and the report written and printed (also
//! built again from a finished run's folder with `--report-only`). Part of the binary; the
//! soak itself is `findernet_sim::soak`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use findernet_sim::soak::{self, Chaos, SoakConfig};

/// Replay recorded sequences in a loop through real agent processes and one broker for a
/// long time; with --chaos, kill and restart them at random. Reports keyframes
/// published / stored / refused / lost, throughput, latency over time (and split into the
/// agents' part, scan to published, and the broker's, published to acknowledged), memory and
/// CPU of every process over time, the machine's CPU and the hypervisor's steal, kills and
/// reconnection times.
#[derive(clap::Args)]
pub struct SoakArgs {
    /// Agent processes.
    #[arg(long, default_value_t = 8)]
    agents: usize,
    /// Seconds of keyframes.
    #[arg(long, default_value_t = 1800.0)]
    duration: f64,
    /// Sequence folders (KITTI layout) to replay; agent k replays folder k modulo their
    /// number.
    #[arg(long, num_args = 1.., required_unless_present = "report_only")]
    replay: Vec<PathBuf>,
    /// Keyframes per second per agent.
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// A keyframe every n-th scan.
    #[arg(long, default_value_t = 2)]
    keyframe_every: usize,
    /// Kill agents and the broker at random (SIGKILL) and restart them.
    #[arg(long)]
    chaos: bool,
    /// With --chaos: mean seconds between agent kills.
    #[arg(long, default_value_t = 60.0)]
    agent_kill_every: f64,
    /// With --chaos: mean seconds between broker kills.
    #[arg(long, default_value_t = 300.0)]
    broker_kill_every: f64,
    /// With --chaos: no kill in the last seconds of the run.
    #[arg(long, default_value_t = 10.0)]
    quiet_end: f64,
    /// Seed of the kill schedule.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also run a rogue publisher of damaged messages.
    #[arg(long)]
    rogue: bool,
    /// Broker shards sharing the place database (1-4; not with --chaos): the broker's
    /// stats files are `broker_stats.json` and `broker_stats_<i>.json`, its databases
    /// `places.redb` and `places_<i>.redb`.
    #[arg(long, default_value_t = 1)]
    brokers: usize,
    /// Spread the agents' keyframe clocks evenly over the period (agent k's keyframes fall
    /// k / agents of a period after agent 0's), as independent robots' clocks are. Without
    /// it the agents start together and their keyframes arrive in step, a burst of one per
    /// agent every period: the harder load.
    #[arg(long)]
    stagger: bool,
    /// Seconds between samples of memory and CPU.
    #[arg(long, default_value_t = 1.0)]
    sample_every: f64,
    /// Output folder: database, journals, logs, report.json, report.svg.
    #[arg(long, default_value = "runs/soak")]
    out: PathBuf,
    /// Folder of findernet-agent and findernet-broker (default: next to this program).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Extra argument for the broker (repeatable).
    #[arg(long = "broker-arg", allow_hyphen_values = true)]
    broker_args: Vec<String>,
    /// Run nothing: build report.json and report.svg of the finished run in --out again
    /// from its files (journals, database, loop log, broker stats and record.json), e.g.
    /// after the report gained a figure. The agents, duration and clocks are the run's.
    #[arg(long)]
    report_only: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// `soak`: run it from its arguments.
pub fn cmd_soak(a: SoakArgs) -> Result<()> {
    if a.report_only {
        return soak_report_again(&a.out, a.json);
    }
    let chaos = a.chaos.then_some(Chaos {
        agent_every: a.agent_kill_every,
        broker_every: a.broker_kill_every,
        quiet_end: a.quiet_end,
        seed: a.seed,
    });
    let cfg = SoakConfig {
        agents: a.agents,
        duration: a.duration,
        replay: a.replay,
        rate: a.rate,
        keyframe_every: a.keyframe_every,
        chaos,
        rogue: a.rogue,
        sample_every: a.sample_every,
        out: a.out,
        bin_dir: a.bin_dir.map_or_else(soak::default_bin_dir, Ok)?,
        broker_args: a.broker_args,
        brokers: a.brokers,
        stagger: a.stagger,
    };
    run_soak(&cfg, a.json)
}

fn run_soak(cfg: &SoakConfig, json: bool) -> Result<()> {
    std::fs::create_dir_all(&cfg.out).with_context(|| cfg.out.display().to_string())?;
    eprintln!(
        "soak: broker and {} agents ({} keyframes/s each{}) for {} s{}{}",
        cfg.agents,
        cfg.rate,
        if cfg.stagger { ", clocks spread over the period" } else { ", in step" },
        cfg.duration,
        if cfg.chaos.is_some() { ", with chaos" } else { "" },
        if cfg.rogue { ", with a rogue publisher" } else { "" }
    );
    let bar = findernet::progress::bar(cfg.duration.ceil() as u64, "soak", "s");
    let (files, record) = soak::run(cfg, &|t| bar.set_position(t as u64))?;
    bar.finish_and_clear();
    std::fs::write(cfg.out.join("record.json"), serde_json::to_string(&record)?)?;
    write_soak_report(&cfg.out, &files, &record, cfg.duration, cfg.stagger, json)
}

/// `soak --report-only`: the report of the finished run in `out`, from its record.json
/// (the agents are those it started, the duration its span, its clocks spread when it
/// recorded pace origins) and its files.
fn soak_report_again(out: &Path, json: bool) -> Result<()> {
    let path = out.join("record.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("{}: the run's record", path.display()))?;
    let record: soak::RunRecord = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
    if record.agent_starts.is_empty() || record.end_ms <= record.start_ms {
        bail!("{}: a record without agents or without a span", path.display());
    }
    let files = soak::SoakFiles::new(out, record.agent_starts.len());
    let duration = (record.end_ms - record.start_ms) as f64 / 1e3;
    write_soak_report(out, &files, &record, duration, !record.pace_origins.is_empty(), json)
}

/// Build a soak's report from its files and record; write report.json and report.svg in
/// `out` and print it (as JSON with `json`).
fn write_soak_report(
    out: &Path,
    files: &soak::SoakFiles,
    record: &soak::RunRecord,
    duration: f64,
    stagger: bool,
    json: bool,
) -> Result<()> {
    let r = soak::report::SoakReport { stagger, ..soak::report::build(files, record, duration)? };
    let json_text = serde_json::to_string_pretty(&r)?;
    std::fs::write(out.join("report.json"), &json_text)?;
    std::fs::write(out.join("report.svg"), soak::picture::svg(&r, record))?;
    if json {
        println!("{json_text}");
    } else {
        print!("{}", soak::report::text(&r));
        println!("report: {} and {}", out.join("report.json").display(), out.join("report.svg").display());
    }
    Ok(())
}
