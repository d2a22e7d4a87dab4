#!/usr/bin/env python3
"""Summarise a registration sweep on the validation split (scripts/bev_registration_sweep.sh).

    python3 scripts/bev_sweep_summary.py RUN_DIR OUT.json

RUN_DIR holds NAME.a/report.json and NAME.b/report.json per setting (the two validation
parts); OUT.json gets, per setting, the yaw hypotheses, the fan, the spectral peaks (each adds
up to two tries), the tries per registration,
Recall@1 and the registration success over both parts, plain and rotated, and each part's
provenance.
"""

import json
import pathlib
import sys


def combine(parts, variant):
    pairs = sum(v["registration"]["pairs"] for v in variant)
    queries = sum(p["queries"] for p in parts)
    return {
        "queries": queries,
        "pairs": pairs,
        "recall_at_1": sum(v["recall_at_1"] * p["queries"] for v, p in zip(variant, parts)) / queries,
        "success_rate": sum(v["registration"]["success_rate"] * v["registration"]["pairs"] for v in variant) / pairs,
    }


def validation_parts(run_dir):
    """(setting, [report of part a, report of part b]) for each setting with both parts."""
    for a in sorted(pathlib.Path(run_dir).glob("*.a/report.json")):
        name = a.parent.name[:-2]
        b = a.parent.parent / f"{name}.b" / "report.json"
        if b.is_file():
            yield name, [json.loads(a.read_text()), json.loads(b.read_text())]


def main(run_dir, out):
    rows = []
    for name, parts in validation_parts(run_dir):
        cmd = parts[0]["provenance"]["command"].split()
        flag = lambda f, d: cmd[cmd.index(f) + 1] if f in cmd else d
        h, steps, deg = int(flag("--yaw-hypotheses", 3)), int(flag("--yaw-fan-steps", 2)), float(flag("--yaw-fan-deg", 12))
        spectral = int(flag("--yaw-spectral-peaks", 0))
        rows.append({
            "setting": name,
            "yaw_hypotheses": h,
            "yaw_fan_steps": steps,
            "yaw_fan_deg": deg,
            "spectral_peaks": spectral,
            "tries_per_registration": h * (2 * steps + 1),
            "plain": combine(parts, parts),
            "rotated": combine(parts, [p["rotated"] for p in parts]),
            "provenance": [p["provenance"] for p in parts],
        })
    rows.sort(key=lambda r: (r["tries_per_registration"], r["spectral_peaks"], r["setting"]))
    pathlib.Path(out).write_text(json.dumps({"validation_sweep": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:3])
