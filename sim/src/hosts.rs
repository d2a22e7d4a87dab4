//! Test hosts on one machine: network namespaces made by `scripts/netns.sh`, described in a
//! JSON file, and the byte counters of their interfaces (what crossed the "network").

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

/// The broker's host.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct BrokerHost {
    /// Network namespace.
    pub ns: String,
    /// Address the agents reach it at.
    pub addr: String,
}

/// One agent host.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct AgentHost {
    /// Network namespace.
    pub ns: String,
    /// Its interface towards the broker.
    pub dev: String,
    /// Its address.
    pub addr: String,
}

/// The hosts of a run.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct Hosts {
    /// The broker's.
    pub broker: BrokerHost,
    /// The agents' (agent k runs on host k modulo their number).
    pub agents: Vec<AgentHost>,
}

/// Bytes an interface sent and received.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
pub struct Counters {
    /// Bytes sent (Ethernet frames: IP, TCP and zenoh headers included).
    pub tx_bytes: u64,
    /// Bytes received.
    pub rx_bytes: u64,
}

impl Hosts {
    /// Read a hosts file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| path.display().to_string())?;
        let hosts: Hosts =
            serde_json::from_str(&text).with_context(|| format!("{}: bad hosts file", path.display()))?;
        if hosts.agents.is_empty() {
            bail!("{}: no agent host", path.display());
        }
        Ok(hosts)
    }

    /// The host of agent `k`.
    pub fn agent(&self, k: usize) -> &AgentHost {
        &self.agents[k % self.agents.len()]
    }

    /// The counters of every agent host's interface now.
    pub fn agent_counters(&self) -> Result<Vec<Counters>> {
        self.agents.iter().map(|h| counters(&h.ns, &h.dev)).collect()
    }
}

/// The byte counters of interface `dev` in namespace `ns` (`ip -s -j link show`).
pub fn counters(ns: &str, dev: &str) -> Result<Counters> {
    let out = Command::new("ip")
        .args(["-n", ns, "-s", "-j", "link", "show", "dev", dev])
        .output()
        .context("running ip (iproute2)")?;
    if !out.status.success() {
        bail!("ip -n {ns} link show dev {dev}: {}", String::from_utf8_lossy(&out.stderr).trim());
    }
    parse_counters(&String::from_utf8_lossy(&out.stdout)).with_context(|| format!("counters of {dev} in {ns}"))
}

/// The counters in `ip -s -j link show` output.
fn parse_counters(json: &str) -> Result<Counters> {
    let v: serde_json::Value = serde_json::from_str(json)?;
    let stats = &v[0]["stats64"];
    let get = |dir: &str| stats[dir]["bytes"].as_u64().with_context(|| format!("no {dir} bytes"));
    Ok(Counters { tx_bytes: get("tx")?, rx_bytes: get("rx")? })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The byte counters are read from iproute2's JSON, and a host file names its hosts.
    #[test]
    fn reads_counters_and_hosts() {
        let json = r#"[{"ifname":"eth0","stats64":{"rx":{"bytes":1234,"packets":3},"tx":{"bytes":987,"packets":2}}}]"#;
        assert_eq!(parse_counters(json).unwrap(), Counters { tx_bytes: 987, rx_bytes: 1234 });
        assert!(parse_counters("[{}]").is_err());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("hosts.json");
        std::fs::write(
            &p,
            r#"{"broker":{"ns":"b","addr":"10.0.0.1"},"agents":[{"ns":"a1","dev":"eth0","addr":"10.0.0.11"}]}"#,
        )
        .unwrap();
        let h = Hosts::load(&p).unwrap();
        assert_eq!(h.agent(3).ns, "a1");
        std::fs::write(&p, r#"{"broker":{"ns":"b","addr":"x"},"agents":[]}"#).unwrap();
        assert!(Hosts::load(&p).unwrap_err().to_string().contains("no agent host"));
    }
}
