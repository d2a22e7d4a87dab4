//! `findernet-sim`: generate LUF-like LiDAR sequences and draw their worlds.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};

use findernet::cloud::{PoseFile, read_kitti_calib_tr, read_kitti_poses, velo_poses_from_cam};
use findernet_sim::hosts::Hosts;
use findernet_sim::render::render_world;
use findernet_sim::sequence::{
    FACTORS, LUF_AGENTS, MAX_AGENTS, Realism, Recorded, SequenceSpec, agent_poses, build_world, ground_vehicle, luf,
    luf_with, with_sensor,
};
use findernet_sim::soak;
use findernet_sim::swarm::{SwarmConfig, SwarmLink, generate_datasets, report, run_processes};
use findernet_sim::writer::{ScanLayout, write_sequence};

mod soak_cmd;
use soak_cmd::{SoakArgs, cmd_soak};

/// Synthetic worlds and 6-DOF LiDAR sequences for findernet.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Preset {
    /// A quadrotor with a 64-channel +-45 degree LiDAR over a procedural town (sequences 1-4).
    Luf,
    /// A car with the KITTI HDL-64E geometry following recorded poses (--poses).
    Kitti,
}

#[derive(Subcommand)]
enum Command {
    /// The sim-to-real check: statistics of simulated scans (a KITTI-layout folder) next to
    /// those of real scans of the same sensor (returns per ring, DEM occupancy and heights,
    /// ranges, ground-plane residual), as a markdown table or JSON.
    Sim2real {
        /// Real scans (any readable format), in groups: `--real NAME=FILE,FILE,...` (repeatable).
        #[arg(long = "real", required = true)]
        real: Vec<String>,
        /// Simulated sequence folders, `--sim NAME=DIR` (repeatable).
        #[arg(long = "sim", required = true)]
        sim: Vec<String>,
        /// Frames of the simulated sequences to use (comma separated; all by default).
        #[arg(long, value_delimiter = ',')]
        frames: Vec<usize>,
        /// The sensor's beam elevations come from this preset (os0-64, os1-64, hdl64).
        #[arg(long, default_value = "hdl64")]
        sensor: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write a sequence in KITTI layout (velodyne/NNNNNN.bin, poses.txt, times.txt, meta.json).
    Generate(GenerateArgs),
    /// Run a swarm: generate one world with N quadrotors, start the broker and one agent
    /// process per quadrotor, over iceoryx2 shared memory on this machine or over zenoh
    /// (signed messages) between network namespaces, and report bytes on the wire, loops
    /// found against ground truth, pose errors, latency, CPU and memory.
    Swarm(SwarmArgs),
    /// Re-optimise the pose graph a finished `swarm` run stored (its place database) with
    /// other graph settings, and score every agent's trajectory against the truth: for
    /// choosing the broker's `[map.graph]` settings on the development world without
    /// flying the swarm again.
    SwarmMap(SwarmMapArgs),
    /// Replay recorded sequences in a loop through real agent processes and one broker for a
    /// long time; with --chaos, kill and restart them at random. Reports keyframes
    /// published / stored / refused / lost, throughput, latency over time (and split into
    /// the agents' part, scan to published, and the broker's, published to acknowledged),
    /// memory and CPU of every process over time, the machine's CPU and the hypervisor's
    /// steal, kills and reconnection times.
    Soak(SoakArgs),
    /// Send damaged keyframe messages to a running broker (what `soak --rogue` starts).
    Rogue {
        /// Shared-memory prefix of the broker.
        #[arg(long)]
        prefix: String,
        /// Messages per second.
        #[arg(long, default_value_t = 2.0)]
        rate: f64,
        /// Stop at this Unix time (milliseconds).
        #[arg(long)]
        until_unix_ms: u64,
        /// Write what was sent, by kind of damage, as JSON here.
        #[arg(long)]
        stats: Option<PathBuf>,
    },
    /// Make (or complete) the cached set of distinct places the broker's query benchmark
    /// reads (`cargo bench --workspace --bench query`): keyframes as agents make them, of
    /// many quadrotors over many generated worlds, each with where it was taken; the
    /// quadrotors of one world more, and a last world, give queries with and without a loop.
    Places(PlacesArgs),
    /// Draw a LUF-like world from above with the routes of its quadrotors.
    World {
        /// LUF-like sequence number (1-5).
        #[arg(long)]
        seq: u32,
        /// Output PNG.
        #[arg(short, long)]
        output: PathBuf,
        /// Metres per pixel.
        #[arg(long, default_value_t = 0.5)]
        mpp: f32,
    },
}

/// `findernet-sim places`.
#[derive(clap::Args)]
struct PlacesArgs {
    /// The set's folder (worlds already in it with the same settings are kept).
    #[arg(long, default_value = "target/bench-places")]
    out: PathBuf,
    /// Stored places wanted (worlds are added until there are this many).
    #[arg(long, default_value_t = 100_000)]
    places: usize,
    /// Quadrotors per world whose keyframes are stored.
    #[arg(long, default_value_t = 16)]
    stored_agents: usize,
    /// Quadrotors per world whose keyframes are queries.
    #[arg(long, default_value_t = 1)]
    query_agents: usize,
    /// One keyframe every this many scans (0.2 s of flight apart).
    #[arg(long, default_value_t = 5)]
    keyframe_every: usize,
}

/// `findernet-sim generate`.
#[derive(clap::Args)]
struct GenerateArgs {
    /// Kind of sequence.
    #[arg(long, value_enum, default_value = "luf")]
    preset: Preset,
    /// LUF-like sequence number: 1-3 are for training, 5 is the development world (every
    /// default is chosen there), 4 is the test world.
    #[arg(long, default_value_t = 4)]
    seq: u32,
    /// Turn a realism factor off (repeatable): geometry, dynamics, aliasing, sensor,
    /// motion; `--without all` gives the first round's worlds.
    #[arg(long = "without")]
    without: Vec<String>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Write only the first K frames.
    #[arg(long)]
    frames: Option<usize>,
    /// Which quadrotor of the world (0-63; each flies its own route, the routes cross).
    #[arg(long, default_value_t = 0)]
    agent: usize,
    /// Sensor preset to use instead of the preset's own (os0-64, os1-64, hdl64).
    #[arg(long)]
    sensor: Option<String>,
    /// kitti: the poses file to follow (12 or 13 columns).
    #[arg(long)]
    poses: Option<PathBuf>,
    /// kitti: calibration with Tr (velodyne to camera); given, --poses are camera poses.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// kitti: the KITTI sequence number, to pick Tr from a multi-sequence calibration file.
    #[arg(long)]
    kitti_seq: Option<u32>,
    /// kitti: follow every N-th recorded pose.
    #[arg(long, default_value_t = 1)]
    stride: usize,
    /// kitti: world seed.
    #[arg(long, default_value_t = 0x5EED_00C0)]
    seed: u64,
    /// How the scans are stored: KITTI's velodyne/ folder, or one ROS 2 bag (DIR/flight.mcap,
    /// PointCloud2 with ground-truth poses and odometry); poses.txt, odometry.txt, times.txt
    /// and meta.json are written beside either.
    #[arg(long, value_enum, default_value = "kitti")]
    format: ScanLayout,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Scale the aliasing factor's shares of repeated facades and open places (1: the
    /// benchmark's 30 % and 15 %; each share capped at 1). For sim-to-real checks.
    #[arg(long, default_value_t = 1.0)]
    aliasing_scale: f32,
}

/// Run `findernet-sim generate`.
fn generate_cmd(args: GenerateArgs) -> Result<()> {
    let GenerateArgs {
        preset,
        seq,
        without,
        out,
        frames,
        agent,
        sensor,
        poses,
        calib,
        kitti_seq,
        stride,
        seed,
        format,
        json,
        aliasing_scale,
    } = args;
    let realism = realism_without(&without)?;
    if !(aliasing_scale.is_finite() && aliasing_scale >= 0.0) {
        bail!("--aliasing-scale {aliasing_scale}: a scale is finite and at least 0");
    }
    if aliasing_scale != 1.0 && !realism.aliasing {
        bail!("--aliasing-scale needs the aliasing factor on (it is turned off by --without)");
    }
    let (mut spec, recorded) = match preset {
        Preset::Luf => {
            if agent >= MAX_AGENTS {
                bail!("--agent {agent}: a LUF-like world has quadrotors 0..{}", MAX_AGENTS - 1);
            }
            (luf_with(seq, realism).with_context(|| format!("--seq {seq}: LUF-like sequences are 1 to 5"))?, None)
        }
        Preset::Kitti => {
            let path = poses.context("--preset kitti needs --poses FILE")?;
            let mut file = read_kitti_poses(&path)?;
            if let Some(calib) = &calib {
                file.poses = velo_poses_from_cam(&file.poses, &read_kitti_calib_tr(calib, kitti_seq)?);
            }
            let spec = ground_vehicle(&file.poses, &path.display().to_string(), stride, seed, realism);
            (spec, Some(file))
        }
    };
    if let Some(name) = sensor {
        spec = with_sensor(spec, &name)
            .with_context(|| format!("--sensor {name}: presets are {:?}", findernet_sim::lidar::PRESETS))?;
    }
    let town = &mut spec.world.town;
    town.template_fraction = (town.template_fraction * aliasing_scale).min(1.0);
    town.open_block_fraction = (town.open_block_fraction * aliasing_scale).min(1.0);
    generate(&spec, agent, (&out, format), frames, recorded, json)
}

/// Every realism factor on except those named (`all` turns every one off).
fn realism_without(names: &[String]) -> Result<Realism> {
    let mut r = Realism::all();
    for n in names {
        r = if n == "all" {
            Realism::none()
        } else {
            r.without(n).with_context(|| format!("--without {n}: the factors are {FACTORS:?} (or all)"))?
        };
    }
    Ok(r)
}

/// `NAME=VALUE` of a command-line group.
fn named(arg: &str) -> Result<(&str, &str)> {
    arg.split_once('=').with_context(|| format!("'{arg}': expected NAME=VALUE"))
}

/// Run `findernet-sim sim2real`.
fn sim2real(real: &[String], sim: &[String], frames: &[usize], sensor: &str, json: bool) -> Result<()> {
    use findernet_sim::sim2real::{mean, scan_stats};
    let lidar = findernet_sim::lidar::LidarConfig::preset(sensor)
        .with_context(|| format!("--sensor {sensor}: presets are {:?}", findernet_sim::lidar::PRESETS))?;
    let mut sets = Vec::new();
    for group in real {
        let (name, files) = named(group)?;
        let stats = files
            .split(',')
            .map(|f| {
                Ok(scan_stats(&findernet::cloud::read_cloud(std::path::Path::new(f))?.cloud, &lidar.elevations_deg))
            })
            .collect::<Result<Vec<_>>>()?;
        sets.push((name.to_owned(), mean(&stats)));
    }
    for group in sim {
        let (name, dir) = named(group)?;
        let seq = findernet::dataset::Sequence::open(std::path::Path::new(dir))?;
        let ids: Vec<usize> = if frames.is_empty() { (0..seq.len()).collect() } else { frames.to_vec() };
        let stats = ids
            .iter()
            .map(|&i| Ok(scan_stats(&seq.read_scan(i)?.cloud, &lidar.elevations_deg)))
            .collect::<Result<Vec<_>>>()?;
        sets.push((name.to_owned(), mean(&stats)));
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&sets)?);
    } else {
        let refs: Vec<(&str, &findernet_sim::sim2real::MeanStats)> =
            sets.iter().map(|(n, s)| (n.as_str(), s)).collect();
        print!("{}", findernet_sim::sim2real::markdown(&refs));
    }
    Ok(())
}

/// Run a swarm: generate one world with N quadrotors, start the broker and one agent
/// process per quadrotor, over iceoryx2 shared memory on this machine or over zenoh
/// (signed messages) between network namespaces, and report bytes on the wire, loops
/// found against ground truth, pose errors, latency, CPU and memory.
#[derive(clap::Args)]
struct SwarmArgs {
    /// Quadrotors (agent processes), 1-64; each flies its own route through the world
    /// (drawn from the world seed and its number), the routes crossing.
    #[arg(long, default_value_t = 4)]
    agents: usize,
    /// LUF-like world (sequence number 1-5; 4 is the test world, 5 the development world).
    #[arg(long, default_value_t = 4)]
    seq: u32,
    /// Seconds of keyframes each agent publishes.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Keyframes per second per agent.
    #[arg(long, default_value_t = 2.0)]
    rate: f64,
    /// A keyframe every n-th scan (scans are 0.2 s of flight apart).
    #[arg(long, default_value_t = 2)]
    keyframe_every: usize,
    /// Sensor preset instead of the world's own (os0-64, os1-64, hdl64 = KITTI geometry).
    #[arg(long)]
    sensor: Option<String>,
    /// Turn a realism factor of the world off (repeatable; `all` gives the first round's
    /// world; see `generate --help`).
    #[arg(long = "without")]
    without: Vec<String>,
    /// Odometry scale error of every agent (a fraction, e.g. 0.02 for 2 % of the distance;
    /// the sign and the yaw drift are drawn per agent). Default: drawn from 1-3 %.
    #[arg(long)]
    drift: Option<f64>,
    /// Output folder: datasets (reused when complete), database, logs, report.json, report.svg,
    /// trajectories.svg and the broker's map (map/: TUM trajectories, the g2o graph).
    #[arg(long, default_value = "runs/swarm")]
    out: PathBuf,
    /// Folder of findernet-agent and findernet-broker (default: next to this program).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Extra argument for the broker (repeatable), e.g. --broker-arg=--min-inliers=15.
    #[arg(long = "broker-arg", allow_hyphen_values = true)]
    broker_args: Vec<String>,
    /// How agents reach the broker: `ipc` (shared memory) or `zenoh` (TCP, every message
    /// signed with the agent's key, fresh keys per run).
    #[arg(long, default_value = "ipc", value_parser = ["ipc", "zenoh"])]
    link: String,
    /// With `--link zenoh`: run the broker and the agents on these hosts (the file
    /// `scripts/netns.sh up` writes: network namespaces joined by veth); without it,
    /// zenoh runs on loopback.
    #[arg(long)]
    hosts: Option<PathBuf>,
    /// With `--link zenoh`: mutual TLS on the link (fresh certificates per run, in
    /// OUT/keys/tls), the messages still signed.
    #[arg(long)]
    tls: bool,
    /// A found loop is correct, and a keyframe a loop opportunity, when the keyframes are at
    /// most this far apart (m; LCDNet's 4 m by default).
    #[arg(long, default_value_t = findernet::eval::loops::LoopProtocol::default().positive_radius)]
    radius: f64,
    /// Broker shards sharing the place database (1-4, with `--link ipc`): every shard sees
    /// every keyframe; its owner (a hash of agent and number) stores, searches and answers
    /// it, asking the others for their nearest places over zenoh on loopback; a replica is
    /// stored on the next shard, and shard 0 keeps the map. The report's broker CPU is
    /// summed over the shards.
    #[arg(long, default_value_t = 1)]
    brokers: usize,
    /// Kill shard I (SIGKILL) T seconds after the agents start, as `I@T`, and go on
    /// without it: its keyframes pass to the next shard, and nothing accepted is lost.
    #[arg(long, value_name = "I@T", value_parser = parse_kill)]
    kill_shard: Option<(usize, f64)>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

/// Arguments of `swarm-map`.
#[derive(clap::Args)]
struct SwarmMapArgs {
    /// The `--out` folder of a finished `swarm` run.
    run: PathBuf,
    /// Graph settings (TOML, the fields of the broker's `[map.graph]`; defaults otherwise).
    #[arg(long)]
    graph: Option<PathBuf>,
    /// One setting as a TOML line, over the file's (repeatable), e.g.
    /// `--set 'odometry_scale_sigma = 0'`.
    #[arg(long = "set")]
    set: Vec<String>,
    /// Write the re-optimised map here: TUM and KITTI trajectories (optimised, odometry,
    /// truth), the g2o graph and each agent's frame.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `swarm-map`: re-optimise a run's stored graph and print the scores.
fn cmd_swarm_map(a: SwarmMapArgs) -> Result<()> {
    let mut text = match &a.graph {
        Some(p) => std::fs::read_to_string(p).with_context(|| p.display().to_string())?,
        None => String::new(),
    };
    for line in &a.set {
        text.push('\n');
        text.push_str(line);
    }
    let cfg: findernet::graph::GraphConfig = toml::from_str(&text).context("graph settings")?;
    let scores = findernet_sim::swarm::remap(&a.run, &cfg, a.out.as_deref())?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&scores)?);
    } else {
        for t in &scores {
            println!("{}", findernet_sim::swarm::trajectories::line(t));
        }
    }
    Ok(())
}

/// `swarm`: run it from its arguments.
fn cmd_swarm(a: SwarmArgs) -> Result<()> {
    let bin_dir = match a.bin_dir {
        Some(d) => d,
        None => std::env::current_exe()?.parent().context("program folder")?.to_path_buf(),
    };
    let link = match (a.link.as_str(), a.hosts) {
        ("ipc", None) if a.tls => anyhow::bail!("--tls needs --link zenoh (shared memory has no TLS)"),
        ("ipc", None) => SwarmLink::Ipc,
        ("ipc", Some(_)) => anyhow::bail!("--hosts needs --link zenoh (shared memory does not cross hosts)"),
        (_, hosts) => SwarmLink::Zenoh(hosts.as_deref().map(Hosts::load).transpose()?),
    };
    let cfg = SwarmConfig {
        agents: a.agents,
        seq: a.seq,
        duration: a.duration,
        rate: a.rate,
        keyframe_every: a.keyframe_every,
        sensor: a.sensor,
        realism: realism_without(&a.without)?,
        drift: a.drift,
        out: a.out,
        bin_dir,
        broker_args: a.broker_args,
        link,
        tls: a.tls,
        brokers: a.brokers,
        kill_shard: a.kill_shard,
    };
    run_swarm(&cfg, a.radius, a.json)
}

/// `I@T` of `--kill-shard`.
fn parse_kill(s: &str) -> Result<(usize, f64), String> {
    let (i, t) = s.split_once('@').ok_or_else(|| format!("{s}: give the shard and the time as I@T, e.g. 1@20"))?;
    let i = i.parse().map_err(|e| format!("{s}: shard {i}: {e}"))?;
    let t = t.parse().map_err(|e| format!("{s}: time {t}: {e}"))?;
    Ok((i, t))
}

/// `world`: draw a LUF-like world from above with its quadrotor routes.
fn world(seq: u32, output: &std::path::Path, mpp: f32) -> Result<()> {
    let spec = luf(seq).with_context(|| format!("--seq {seq}: LUF-like sequences are 1 to 5"))?;
    let world = build_world(&spec)?;
    let routes: Vec<Vec<[f32; 2]>> = (0..LUF_AGENTS)
        .map(|a| {
            agent_poses(&spec, &world, a, None)
                .iter()
                .map(|p| [p.pose.translation.x as f32, p.pose.translation.y as f32])
                .collect()
        })
        .collect();
    render_world(&world, &routes, mpp, output).with_context(|| format!("writing {}", output.display()))?;
    eprintln!("wrote {} ({} objects, {} quadrotor routes)", output.display(), world.objects.len(), routes.len());
    Ok(())
}

fn main() -> Result<()> {
    findernet::logging::init("info");
    match Cli::parse().command {
        Command::Sim2real { real, sim, frames, sensor, json } => sim2real(&real, &sim, &frames, &sensor, json),
        Command::Generate(args) => generate_cmd(args),
        Command::Swarm(args) => cmd_swarm(args),
        Command::SwarmMap(args) => cmd_swarm_map(args),
        Command::Soak(args) => cmd_soak(args),
        Command::Rogue { prefix, rate, until_unix_ms, stats } => {
            let c: findernet::model::ModelConfig = serde_json::from_slice(findernet::model::weights::EMBEDDED_CONFIG)?;
            let shape = [c.latent_channels as u16, c.latent_side() as u16, c.latent_side() as u16];
            soak::rogue::run(&prefix, rate, until_unix_ms, shape, stats.as_deref())
        }
        Command::Places(args) => cmd_places(args),
        Command::World { seq, output, mpp } => world(seq, &output, mpp),
    }
}

/// Run `findernet-sim places`.
fn cmd_places(args: PlacesArgs) -> Result<()> {
    let spec = findernet_sim::places::PlaceSetSpec {
        places: args.places,
        stored_agents: args.stored_agents,
        query_agents: args.query_agents,
        keyframe_every: args.keyframe_every,
        ..Default::default()
    };
    let bar = std::sync::Mutex::new(None::<(usize, indicatif::ProgressBar)>);
    let progress = |w: usize, done: usize, total: usize| {
        let mut b = bar.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if b.as_ref().is_none_or(|(at, _)| *at != w) {
            if let Some((_, old)) = b.take() {
                old.finish();
            }
            *b = Some((w, findernet::progress::bar(total as u64, format!("world {w}"), "scans")));
        }
        if let Some((_, pb)) = b.as_ref() {
            pb.set_position(done as u64);
        }
    };
    let set = findernet_sim::places::open_or_generate(&args.out, &spec, &progress)?;
    if let Some((_, pb)) = bar.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take() {
        pb.finish();
    }
    let worlds = set.stored.last().map_or(0, |p| p.world + 1) + 1;
    let bytes: usize = set.stored.iter().map(|p| p.keyframe.len()).sum();
    eprintln!(
        "{}: {} stored places and {} queries from {worlds} worlds, {:.0} bytes per keyframe",
        args.out.display(),
        set.stored.len(),
        set.queries.len(),
        bytes as f64 / set.stored.len().max(1) as f64
    );
    Ok(())
}

fn generate(
    spec: &SequenceSpec,
    agent: usize,
    (out, layout): (&std::path::Path, ScanLayout),
    frames: Option<usize>,
    recorded: Option<PoseFile>,
    json: bool,
) -> Result<()> {
    let world = build_world(spec)?;
    let rec = recorded.as_ref().map(|f| Recorded { poses: &f.poses, times: f.timestamps.as_deref() });
    let mut poses = agent_poses(spec, &world, agent, rec);
    if let Some(k) = frames {
        poses.truncate(k);
    }
    if poses.is_empty() {
        bail!("the trajectory has no poses");
    }
    tracing::info!(
        objects = world.objects.len(),
        triangles = world.surfaces.len(),
        frames = poses.len(),
        "world built"
    );
    let bar = findernet::progress::bar(
        poses.len() as u64,
        format!("{} seq {} agent {agent}", spec.preset, spec.seq),
        "scans",
    );
    let stats = write_sequence(out, layout, spec, &world, agent, &poses, &|k| bar.set_position(k as u64))?;
    bar.finish();
    let summary = serde_json::json!({
        "out": out.display().to_string(),
        "frames": stats.frames,
        "revisit_frames": stats.revisit_frames,
        "revisit_opposite_heading": stats.opposite_heading,
        "revisit_opposite_fraction": stats.opposite_heading as f64 / stats.revisit_frames.max(1) as f64,
        "revisit_offset_over_2m": stats.offset_over_2m,
        "revisit_altitude_over_5m": stats.altitude_over_5m,
        "pairs_4_to_10m": stats.pairs_4_to_10m,
    });
    if json {
        println!("{summary}");
    } else {
        println!(
            "wrote {} frames to {}; {} frames revisit a place seen >= 50 frames earlier within 4 m, {} of them ({:.0} %) with a heading > 90 deg away",
            stats.frames,
            out.display(),
            stats.revisit_frames,
            stats.opposite_heading,
            100.0 * stats.opposite_heading as f64 / stats.revisit_frames.max(1) as f64
        );
    }
    Ok(())
}

fn run_swarm(cfg: &SwarmConfig, radius: f64, json: bool) -> Result<()> {
    std::fs::create_dir_all(&cfg.out).with_context(|| cfg.out.display().to_string())?;
    let bar = findernet::progress::bar(0, "", "scans");
    let datasets = generate_datasets(cfg, &|a, k, n| {
        bar.set_length(n as u64);
        bar.set_message(format!("scans of quadrotor {a}"));
        bar.set_position(k as u64);
    })?;
    bar.finish_and_clear();
    eprintln!("running the broker and {} agents ({} keyframes/s each for {} s)", cfg.agents, cfg.rate, cfg.duration);
    let files = run_processes(cfg, &datasets)?;
    // The broker's default: its own recent keyframes are not loop candidates for an agent.
    let own_recent = findernet_broker::places::PlaceConfig::default().own_recent;
    let r = report::build(&files, own_recent, radius)?;
    let json_text = serde_json::to_string_pretty(&r)?;
    std::fs::write(cfg.out.join("report.json"), &json_text)?;
    std::fs::write(cfg.out.join("report.svg"), report::svg(&files, &r)?)?;
    if !r.trajectories.is_empty() {
        let agents = files.read_agents()?;
        let svg = findernet_sim::swarm::trajectories::svg(&files.map, &files.datasets, &agents, &r.trajectories)?;
        std::fs::write(cfg.out.join("trajectories.svg"), svg)?;
        findernet_sim::swarm::trajectories::write_truth(&files.map, &files.datasets, &agents)?;
    }
    if json {
        println!("{json_text}");
    } else {
        print!("{}", report::text(&r));
        println!("report: {} and {}", cfg.out.join("report.json").display(), cfg.out.join("report.svg").display());
        if !r.trajectories.is_empty() {
            println!(
                "trajectories: {} (TUM files and the pose graph in {})",
                cfg.out.join("trajectories.svg").display(),
                files.map.display()
            );
        }
    }
    Ok(())
}
