//! `findernet keygen`: credentials of a swarm's agents.

use std::path::Path;

use anyhow::{Context, Result, bail};
use findernet::codec::seal::{AgentKey, Keyring};
use findernet::codec::tls::SwarmCa;

/// Most agents one call makes keys for.
const MAX_AGENTS: u64 = 65_536;

/// Agent numbers from `1 2 3` or `1-8` (or both).
pub fn parse_agents(specs: &[String]) -> Result<Vec<u32>> {
    let mut agents = Vec::new();
    for spec in specs {
        let spec = spec.trim();
        let range = spec.split_once('-');
        match range {
            Some((a, b)) => {
                let number = |n: &str| n.trim().parse::<u32>().with_context(|| format!("agent range {spec:?}: {n:?}"));
                let (a, b) = (number(a)?, number(b)?);
                if a > b {
                    bail!("agent range {spec} is empty");
                }
                if u64::from(b - a) + 1 + agents.len() as u64 > MAX_AGENTS {
                    bail!("agent range {spec} holds {} agents; at most {MAX_AGENTS} at once", u64::from(b - a) + 1);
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

/// Mutual-TLS certificates in `dir`: the CA (made if missing, else loaded and added to),
/// the broker's certificate for `names` (made again each time) and one per agent.
pub fn run_tls(specs: &[String], dir: &Path, names: &[String]) -> Result<()> {
    let agents = parse_agents(specs)?;
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    let ca = if dir.join("ca.pem").exists() {
        SwarmCa::load(dir)?
    } else {
        let ca = SwarmCa::generate()?;
        ca.save(dir)?;
        ca
    };
    ca.issue_broker(dir, names)?;
    for &a in &agents {
        ca.issue_agent(dir, a)?;
    }
    println!(
        "TLS: the CA, the broker's certificate for {names:?} and {} agent certificates in {}",
        agents.len(),
        dir.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn specs(s: &[&str]) -> Vec<String> {
        s.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn agents_come_from_lists_and_ranges() {
        assert_eq!(parse_agents(&specs(&["3", "1-2", "2"])).unwrap(), vec![1, 2, 3]);
        assert!(parse_agents(&specs(&["4-2"])).unwrap_err().to_string().contains("empty"));
        let err = parse_agents(&specs(&["1-x"])).unwrap_err().to_string();
        assert!(err.contains("1-x"), "{err}");
        // A range of four billion agents is refused, not allocated.
        let err = parse_agents(&specs(&["0-4294967295"])).unwrap_err().to_string();
        assert!(err.contains("at most"), "{err}");
        assert_eq!(parse_agents(&specs(&["1-65536"])).unwrap().len(), 65_536);
    }
}
