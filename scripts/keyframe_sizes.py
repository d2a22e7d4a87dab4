#!/usr/bin/env python3
"""Keyframe sizes of the real KITTI scans we hold, by coder and bit width, measured with
`findernet encode --json` (the whole message the agent sends, headers included, and the
payload each coder would give: the context coder, zstd with and without the row-delta
filter; the message carries the smallest).

The scans are in two groups: `development` (KITTI 00 frames 0-5, `kitti_consecutive_patchwork`,
inside the part of 00 the protocols let us train and choose on: the context coder was
designed on them and on world 5) and `evaluation` (the four KITTI 00 samples and the four
scans of `kitti_loop_pairs`: issue 15's line, at most 1.2 KB, is read on these). Plain
Python, no packages.

    python3 scripts/keyframe_sizes.py [--model DIR] [--bits 8 6 4] --out docs/results/keyframe_sizes_NAME.json
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

from provenance import provenance

ROOT = Path(__file__).resolve().parent.parent
REAL = ROOT.parent / "shared" / "data" / "real"
GROUPS = {
    "development": sorted((REAL / "kitti_consecutive_patchwork").glob("*.bin")),
    "evaluation": sorted((REAL / "kitti00_samples").glob("*.bin"))
    + sorted((REAL / "kitti_loop_pairs" / "05").glob("*.bin"))
    + sorted((REAL / "kitti_loop_pairs" / "08").glob("*.bin")),
}


def encode(binary: str, scan: Path, bits: int, model) -> dict:
    """`findernet encode SCAN --bits B --json`."""
    cmd = [binary, "encode", str(scan), "--bits", str(bits), "--json"] + (["--model", model] if model else [])
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed: {run.stderr.strip()}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def summary(rows: list) -> dict:
    """Largest and mean message, and the mean payload by coder."""
    coders = rows[0]["payload_bytes"].keys()
    return {
        "scans": len(rows),
        "bytes_max": max(r["bytes"] for r in rows),
        "bytes_mean": sum(r["bytes"] for r in rows) / len(rows),
        "payload_mean": {c: sum(r["payload_bytes"][c] for r in rows) / len(rows) for c in coders},
        "coder_used": {c: sum(r["coder"] == c for r in rows) for c in coders},
        "header_bytes_max": max(r["bytes"] - r["payload_bytes"][r["coder"]] for r in rows),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--findernet", default=str(ROOT / "target" / "release" / "findernet"))
    ap.add_argument("--model", help="model folder (the shipped model by default)")
    ap.add_argument("--bits", type=int, nargs="+", default=[8, 6, 4])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    report = {"provenance": provenance("scripts/keyframe_sizes.py"), "model": args.model or "shipped", "line_bytes": 1200,
              "widths": []}
    for bits in args.bits:
        width = {"bits": bits, "groups": {}}
        for group, scans in GROUPS.items():
            rows = []
            for scan in scans:
                r = encode(args.findernet, scan, bits, args.model)
                rows.append({"scan": str(scan.relative_to(REAL)), "bytes": r["bytes"], "coder": r["coder"],
                             "payload_bytes": r["payload_bytes"]})
            width["groups"][group] = {"summary": summary(rows), "scans": rows}
        report["widths"].append(width)
        ev = width["groups"]["evaluation"]["summary"]
        print(f"{bits} bits: evaluation scans at most {ev['bytes_max']} bytes (mean {ev['bytes_mean']:.0f})")
    Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
