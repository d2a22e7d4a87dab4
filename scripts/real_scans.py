#!/usr/bin/env python3
"""Issue 15's real-scan lines, measured with `findernet register --json` on the real scans
we hold (EVALUATION ONLY: nothing is chosen on them):

- the two real revisits of `kitti_loop_pairs`, registered from their keyframes and scored
  against the ICP-refined transforms given with them: KITTI 05 540/1319 (same direction,
  8.8 m sideways) must land within 0.5 m / 2 deg, KITTI 08 720/1500 (reverse) within
  0.5 m / 1 deg;
- each revisit's learned distance against the distances of its two scans to every
  unrelated real scan (the KITTI 00 samples, the NCLT scan and the other revisit's scans):
  the line asks the revisit's to be below all of them;
- the keyframe's size on the wire for every real KITTI scan (the line: at most 1.2 KB).

The registration runs with `findernet register`'s defaults (the yaw search chosen on the
development world 5) unless `--register-arg` adds flags. Plain Python, no packages.

    python3 scripts/real_scans.py [--model DIR] [--findernet BIN] --out docs/results/real_scans_NAME.json
"""
import argparse
import json
import subprocess
import sys
from pathlib import Path

from provenance import provenance

ROOT = Path(__file__).resolve().parent.parent
REAL = ROOT.parent / "shared" / "data" / "real"

# (name, folder, scan a, scan b, transform mapping b into a, TE limit m, RE limit deg)
REVISITS = [
    ("kitti05_540_1319", "kitti_loop_pairs/05", "000540.bin", "001319.bin",
     "T_velo000540_velo001319_icp_refined.txt", 0.5, 2.0),
    ("kitti08_720_1500_reverse", "kitti_loop_pairs/08", "000720.bin", "001500.bin",
     "T_velo000720_velo001500_icp_refined.txt", 0.5, 1.0),
]


def register(binary: str, extra: list, a: Path, b: Path, truth: Path = None) -> dict:
    """`findernet register A B --json`: its JSON whether or not the registration succeeded
    (it exits 1 then, with `registered: false` and a `reason`)."""
    cmd = [binary, "register", str(a), str(b), "--json"] + extra
    if truth is not None:
        cmd += ["--truth", str(truth)]
    run = subprocess.run(cmd, capture_output=True, text=True)
    lines = [l for l in run.stdout.splitlines() if l.startswith("{")]
    if not lines:
        sys.exit(f"{' '.join(cmd)} printed no JSON (exit {run.returncode}): {run.stderr.strip()}")
    return json.loads(lines[-1])


def rel(scan: Path) -> str:
    """A real scan's path inside the real-data folder."""
    return str(scan.relative_to(REAL))


def unrelated_scans(revisit_folder: str) -> list:
    """Every real scan that is not of this revisit's place."""
    scans = sorted((REAL / "kitti00_samples").glob("*.bin")) + sorted((REAL / "other").glob("*.bin"))
    for _, folder, a, b, *_ in REVISITS:
        if folder != revisit_folder:
            scans += [REAL / folder / a, REAL / folder / b]
    return scans


def revisit_report(binary: str, extra: list, revisit: tuple) -> dict:
    name, folder, a, b, truth, te_limit, re_limit = revisit
    a, b = REAL / folder / a, REAL / folder / b
    reg = register(binary, extra, a, b, REAL / folder / truth)
    ok = reg.get("registered", False) and reg["te_m"] <= te_limit and reg["re_deg"] <= re_limit
    others = []
    for scan in (a, b):
        for u in unrelated_scans(folder):
            r = register(binary, extra, scan, u)
            others.append({"scan": rel(scan), "unrelated": rel(u), "distance": r["distance"],
                           "keyframe_bytes": r["keyframe_bytes"]})
    closest = min(o["distance"] for o in others)
    keep = ["registered", "reason", "te_m", "re_deg", "re_yaw_deg", "yaw_deg", "dyt_yaw_deg", "seed_yaw_deg", "inliers",
            "keypoint_method", "distance", "keyframe_bytes", "yaw_search", "timings_ms"]
    return {
        "name": name, "scans": [rel(a), rel(b)], "limits": {"te_m": te_limit, "re_deg": re_limit},
        "registration": {k: reg[k] for k in keep if k in reg}, "within_limits": bool(ok),
        "unrelated": others, "closest_unrelated_distance": closest,
        "below_every_unrelated": reg["distance"] < closest,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--findernet", default=str(ROOT / "target" / "release" / "findernet"))
    ap.add_argument("--model", help="model folder (the shipped model by default)")
    ap.add_argument("--register-arg", action="append", default=[], help="extra flag for findernet register")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    extra = (["--model", args.model] if args.model else []) + args.register_arg
    revisits = [revisit_report(args.findernet, extra, r) for r in REVISITS]
    kitti_bytes = {}
    for r in revisits:
        kitti_bytes.update(dict(zip(r["scans"], r["registration"]["keyframe_bytes"])))
        for o in r["unrelated"]:
            if o["unrelated"].startswith("kitti"):
                kitti_bytes[o["unrelated"]] = o["keyframe_bytes"][1]
    report = {
        "provenance": provenance("scripts/real_scans.py"), "model": args.model or "shipped",
        "register_args": extra, "revisits": revisits,
        "kitti_keyframe_bytes": kitti_bytes, "kitti_keyframe_bytes_max": max(kitti_bytes.values()),
    }
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    for r in revisits:
        g = r["registration"]
        print(f"{r['name']}: registered {g['registered']}, TE {g.get('te_m', float('nan')):.3f} m, "
              f"RE {g.get('re_deg', float('nan')):.3f} deg (within limits: {r['within_limits']}); distance "
              f"{g['distance']:.3f} against the closest unrelated {r['closest_unrelated_distance']:.3f}")
    print(f"largest KITTI keyframe: {report['kitti_keyframe_bytes_max']} bytes; written {args.out}")


if __name__ == "__main__":
    main()
