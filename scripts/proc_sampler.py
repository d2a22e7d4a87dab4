#!/usr/bin/env python3
"""Sample the machine beside a soak or swarm run, once a second, and summarise the samples.

  proc_sampler.py record OUT.jsonl      # until killed: one JSON line a second
  proc_sampler.py summary IN.jsonl [--skip 5]   # rates over the run, as JSON

Each line holds the machine's CPU ticks (/proc/stat), a few /proc/vmstat counters, the
IPI and virtio interrupt counts, and for the broker and the agents (summed) their minor and
major page faults, resident memory and bytes read from disk. The summary gives page faults a
second of the broker and of the agents, the machine's steal, system, user and busy shares,
the disk reads and the TLB shootdowns between cores, from the sample `--skip` seconds in to the last but one.
"""
import argparse
import glob
import json
import sys
import time

VMSTAT = ("pgfault", "pgmajfault", "pgpgin", "pgpgout", "nr_free_pages", "nr_file_pages")


def processes(prefix):
    """PIDs whose command name starts with prefix (names are cut at 15 characters)."""
    found = []
    for comm in glob.glob("/proc/[0-9]*/comm"):
        try:
            if open(comm).read().strip().startswith(prefix):
                found.append(comm.split("/")[2])
        except OSError:
            pass
    return found


def usage(pid):
    """(minor faults, major faults, resident bytes, bytes read from disk) of a process."""
    try:
        fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
        io = dict(line.split(": ") for line in open(f"/proc/{pid}/io").read().splitlines())
        return int(fields[7]), int(fields[9]), int(fields[21]) * 4096, int(io["read_bytes"])
    except (OSError, IndexError, KeyError, ValueError):
        return 0, 0, 0, 0


def sample(t0):
    s = {"t": round(time.time() - t0, 2), "unix": time.time()}
    s["cpu"] = list(map(int, open("/proc/stat").readline().split()[1:]))
    vm = dict(line.split() for line in open("/proc/vmstat"))
    s["vm"] = {k: int(vm.get(k, 0)) for k in VMSTAT}
    irq = {}
    for line in open("/proc/interrupts").read().splitlines()[1:]:
        p = line.split()
        if p and (p[0].rstrip(":") in ("RES", "CAL", "TLB", "LOC") or "virtio" in line):
            key = p[-1] if "virtio" in line else p[0].rstrip(":")
            irq[key] = sum(int(x) for x in p[1:3] if x.isdigit())
    s["irq"] = irq
    broker = processes("findernet-broke")
    s["broker"] = usage(broker[0]) if broker else None
    agents = [usage(p) for p in processes("findernet-agent")]
    s["agents"] = [sum(a[i] for a in agents) for i in range(4)] if agents else None
    return s


def record(path):
    with open(path, "w") as out:
        t0 = time.time()
        while True:
            out.write(json.dumps(sample(t0)) + "\n")
            out.flush()
            time.sleep(1.0 - (time.time() - t0) % 1.0)


def summary(path, skip):
    rows = [json.loads(line) for line in open(path)]
    rows = [r for r in rows if r["agents"] and r["broker"] and r["t"] >= skip]
    if len(rows) < 3:
        sys.exit(f"{path}: fewer than three samples with the broker and agents running")
    a, b = rows[0], rows[-2]
    dt = b["t"] - a["t"]
    ticks = [y - x for x, y in zip(a["cpu"], b["cpu"])]
    total = sum(ticks)
    share = lambda k: round(100 * ticks[k] / total, 2)
    rate = lambda x, y: round((y - x) / dt, 1)
    return {
        "seconds": round(dt, 1),
        "agents_minor_faults_per_s": rate(a["agents"][0], b["agents"][0]),
        "broker_minor_faults_per_s": rate(a["broker"][0], b["broker"][0]),
        "machine_faults_per_s": rate(a["vm"]["pgfault"], b["vm"]["pgfault"]),
        "disk_read_kib_per_s": rate(a["vm"]["pgpgin"], b["vm"]["pgpgin"]),
        "tlb_shootdowns_per_s": rate(a["irq"].get("TLB", 0), b["irq"].get("TLB", 0)),
        "user_pct": share(0),
        "system_pct": share(2),
        "steal_pct": share(7),
        "busy_pct": round(100 * (total - ticks[3] - ticks[4]) / total, 2),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="sample once a second until killed")
    r.add_argument("out")
    s = sub.add_parser("summary", help="rates over a recorded run, as JSON")
    s.add_argument("samples")
    s.add_argument("--skip", type=float, default=5.0, help="seconds of the start left out (default 5)")
    args = ap.parse_args()
    if args.cmd == "record":
        record(args.out)
    else:
        print(json.dumps(summary(args.samples, args.skip), indent=1))


if __name__ == "__main__":
    main()
