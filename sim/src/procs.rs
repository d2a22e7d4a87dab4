//! Child processes of the orchestrators: start one with its log, wait for the broker's
//! ready line, stop one politely or kill it, and read its resident memory.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// A child process that is killed if still running when dropped.
pub struct Proc {
    /// Name in messages ("broker", "agent 3").
    pub name: String,
    /// The process.
    pub child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Proc {
    /// Start `program` with its stderr appended to `log` (and its stdout piped if asked).
    pub fn spawn(name: &str, program: &Path, args: &[String], log: &Path, stdout: bool) -> Result<Self> {
        Self::spawn_in(None, name, program, args, log, stdout)
    }

    /// [`Proc::spawn`] in network namespace `netns` (`ip netns exec`, which becomes the
    /// program: the process is the program itself).
    pub fn spawn_in(
        netns: Option<&str>,
        name: &str,
        program: &Path,
        args: &[String],
        log: &Path,
        stdout: bool,
    ) -> Result<Self> {
        let err = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| log.display().to_string())?;
        let mut command = match netns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        };
        let child = command
            .args(args)
            .stdout(if stdout { Stdio::piped() } else { Stdio::null() })
            .stderr(err)
            .spawn()
            .with_context(|| {
                format!("starting {} (build it with cargo build --release --workspace)", program.display())
            })?;
        Ok(Self { name: name.into(), child })
    }

    /// Wait for the first stdout line (a broker prints one when it is ready to serve);
    /// fails if the process ends first or the line does not say "ready".
    pub fn ready_line(&mut self, log: &Path) -> Result<String> {
        let stdout = self.child.stdout.take().context("the process's stdout is not piped")?;
        let mut first = String::new();
        BufReader::new(stdout).read_line(&mut first)?;
        if !first.contains("ready") {
            bail!("{} did not start (see {})", self.name, log.display());
        }
        Ok(first.trim().to_owned())
    }

    /// Whether the process still runs.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Kill the process at once (SIGKILL) and reap it.
    pub fn kill(&mut self) -> Result<()> {
        self.child.kill()?;
        self.child.wait()?;
        Ok(())
    }

    /// Ask the process to stop (SIGTERM) and wait for it, killing it after `grace`.
    pub fn stop(&mut self, grace: Duration) -> Result<std::process::ExitStatus> {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let start = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait()? {
                return Ok(s);
            }
            if start.elapsed() > grace {
                self.child.kill()?;
                return Ok(self.child.wait()?);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Resident memory now (MiB), from `/proc/<pid>/status`; `None` once it has ended.
    pub fn rss_mib(&self) -> Option<f64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).ok()?;
        rss_from_status(&status)
    }
}

/// `VmRSS` of a `/proc/<pid>/status` text, in MiB.
fn rss_from_status(status: &str) -> Option<f64> {
    let kb: f64 = status.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Resident memory is read from the VmRSS line; a zombie's status has none.
    #[test]
    fn reads_resident_memory() {
        assert_eq!(rss_from_status("Name:\tx\nVmHWM:\t 4096 kB\nVmRSS:\t 2048 kB\n"), Some(2.0));
        assert_eq!(rss_from_status("Name:\tx\nState:\tZ (zombie)\n"), None);
    }
}
