//! findernet-sim: a LUF-like synthetic world, a 6-DOF LiDAR simulator, a dataset writer and
//! the swarm orchestrator.
//!
//! - [`world`]: seeded procedural towns (terrain, roads, buildings, trees, poles, walls,
//!   parked cars) baked into one parry3d triangle mesh;
//! - [`lidar`]: spinning multi-beam LiDAR presets and the ray caster;
//! - [`trajectory`]: quadrotor flights with revisits, ground vehicles on recorded paths;
//! - [`sequence`]: the LUF-like sequence presets 1-4 and revisit statistics;
//! - [`writer`]: KITTI-layout output with metadata;
//! - [`render`]: a top-down PNG of a world and its trajectories;
//! - [`swarm`]: a broker and agent processes on one world, and the swarm report;
//! - [`soak`]: long runs of replayed sequences through real processes, with chaos (killed
//!   and restarted processes) and a rogue publisher;
//! - [`procs`]: child processes (start, ready line, stop, kill, memory), optionally in a
//!   network namespace;
//! - [`latency`]: latency percentiles per minute of a run;
//! - [`hosts`]: test hosts in network namespaces and their interfaces' byte counters;
//! - [`accounting`]: every published keyframe against the database after a run;
//! - [`places`]: distinct places (keyframes of many worlds) cached for the query benchmark.

pub mod accounting;
pub mod hosts;
pub mod latency;
pub mod lidar;
pub mod odometry;
pub mod places;
pub mod procs;
pub mod render;
pub mod sequence;
pub mod shards;
pub mod sim2real;
pub mod soak;
pub mod swarm;
pub mod trajectory;
pub mod world;
pub mod writer;
