//! `findernet keygen`: credentials of a swarm's agents.

use std::path::Path;

use anyhow::{Context, Result, bail};
use findernet::codec::seal::{AgentKey, Keyring};

/// Agent numbers from `1 2 3` or `1-8` (or both).
pub fn parse_agents(specs: &[String]) -> Result<Vec<u32>> {
    let mut agents = Vec::new();
    for spec in specs {
        let spec = spec.trim();
        let range = spec.split_once('-');
        match range {
            Some((a, b)) => {
                let (a, b): (u32, u32) = (a.parse()?, b.parse()?);
                if a > b {
                    bail!("agent range {spec} is empty");
                }
                agents.extend(a..=b);
            }
            None => agents.push(spec.parse().with_context(|| format!("agent number {spec:?}"))?),
        }
    }
    agents.sort_unstable();
    agents.dedup();
    Ok(agents)
}

/// Write `agent-<N>.key` for each agent and the keyring `swarm.keys` into `out`.
pub fn run(specs: &[String], out: &Path, add: bool) -> Result<()> {
    let agents = parse_agents(specs)?;
    std::fs::create_dir_all(out).with_context(|| out.display().to_string())?;
    let ring_path = out.join("swarm.keys");
    let mut keys: Vec<AgentKey> = Vec::new();
    if ring_path.exists() {
        if !add {
            bail!("{} exists; pass --add to add agents to it", ring_path.display());
        }
        let old = Keyring::load(&ring_path)?;
        if let Some(a) = agents.iter().find(|a| old.get(**a).is_some()) {
            bail!("agent {a} already holds a key in {}", ring_path.display());
        }
        keys.extend(old.keys().cloned());
    }
    for &agent in &agents {
        let key = AgentKey::generate(agent);
        let path = out.join(format!("agent-{agent}.key"));
        Keyring::new([key.clone()]).save(&path)?;
        keys.push(key);
    }
    let ring = Keyring::new(keys);
    ring.save(&ring_path)?;
    println!("{} agent key files and the keyring {} ({} agents)", agents.len(), ring_path.display(), ring.len());
    Ok(())
}
