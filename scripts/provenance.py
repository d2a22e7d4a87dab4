"""Provenance of a report made by a script: the commit, the date, the machine and the command
line, in the form the Rust reports give them (`docs/results/*.json`, `scripts/tables.py`).
Plain Python, no packages."""
import datetime
import os
import platform
import subprocess
import sys
from pathlib import Path


def git_commit() -> str:
    """`git describe --always --dirty --abbrev=12`, as the Rust reports give it."""
    try:
        return subprocess.check_output(["git", "describe", "--always", "--dirty", "--abbrev=12"], text=True).strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    """CPU model, cores and memory, as the Rust reports name the machine."""
    field = lambda path, key: next((l.split(":", 1)[1].strip() for l in Path(path).read_text().splitlines()
                                    if l.startswith(key)), "")
    try:
        model = field("/proc/cpuinfo", "model name") or platform.machine()
        mem_gib = int(field("/proc/meminfo", "MemTotal").split()[0]) / 1024**2
    except (OSError, IndexError, ValueError):
        return platform.processor() or platform.machine()
    return f"{model}, {len(os.sched_getaffinity(0))} cores, {mem_gib:.0f} GiB"


def provenance(command: str) -> dict:
    """Commit, date, machine and command line of this run (`command` names the entry point)."""
    return {
        "commit": git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": machine(),
        "command": " ".join([command] + sys.argv[1:]),
    }
