#!/usr/bin/env python3
"""How much does a street change between visits, real KITTI against the simulator?

The sim-to-real check of the dynamics factor (parked cars moved, vegetation, moving traffic).
Every frame becomes a BEVPlace density image with the recipe of the real images in
../shared/data/real/kitti_bev (README there): points with |x|, |y|, |z| < 25 m in the sensor
frame, voxels of 0.4 m, occupied voxels counted per 0.4 m column and capped at 10, on the
151 x 151 grid with forward up. A column of at least 3 occupied voxels is structure (more
than the ground). The real images are read back to the same counts (grey level / 25.5).

Two frames' structure is compared after turning one onto the other with the ground-truth
poses (a measurement, not an inference), inside the disc of 25 m both sensors see: the
F-score of structure cells, a cell matching when the other frame has structure within one
cell. Pairs 0.5-2 m apart in plan, heading within 30 degrees:
- "moments apart": 1-10 frames (at most a second) apart, so the world is the same;
- "a revisit": at least 100 frames apart (the nearest such earlier frame per query).
A static world scores alike in both; what the revisit loses is the change between visits
(plus what the viewpoint alone changes at the same distance, which the simulator has too).

Real: KITTI 00 frames 0-2999 (the part of 00 BEVPlace's protocol trains on; never the test
queries), images and pose.txt of kitti_bev/00. Simulated: `kitti`-preset sequences along the
same poses, with and without the dynamics factor. Writes a report JSON with provenance.

    target/peers-venv/bin/python scripts/peers/sim2real_change.py \\
        --sim all=data/k00_3000 --sim no_dynamics=data/k00_3000_nodyn \\
        --out docs/results/sim2real_change_kitti00.json

The pinned venv of scripts/peers/map_closures.sh (numpy and OpenCV). Not CI.
"""

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
from mapclosures_peer import provenance

CELL = 0.4  # metres per pixel
HALF = 75  # the centre pixel of the 151-px image
CROP = 25.0  # metres: the images' crop and the compared disc
STRUCTURE = 3  # occupied voxels in a column that make it structure
NEAR = (0.5, 2.0)  # metres apart in plan
MAX_YAW = np.radians(30.0)
SHORT_GAP = 10  # frames: "moments apart"
REVISIT_GAP = 100  # frames: "a revisit"


def counts_from_scan(points: np.ndarray) -> np.ndarray:
    """The density image of a sensor-frame scan (occupied voxels per column, capped at 10)."""
    p = points[np.all(np.abs(points[:, :3]) < CROP, axis=1), :3]
    vox = np.unique(np.floor(p / CELL).astype(np.int32), axis=0)
    rows, cols = HALF - vox[:, 0], HALF - vox[:, 1]
    ok = (rows >= 0) & (rows <= 2 * HALF) & (cols >= 0) & (cols <= 2 * HALF)
    img = np.zeros((2 * HALF + 1, 2 * HALF + 1), np.int32)
    np.add.at(img, (rows[ok], cols[ok]), 1)
    return np.minimum(img, 10)


def counts_from_png(path: Path) -> np.ndarray:
    """The counts of a real BEVPlace image. Its grey levels are the counts scaled by 255 over
    the image's largest count (25.5 per voxel when that is 10), so the smallest non-zero level
    is one voxel."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        sys.exit(f"{path}: not an image")
    step = img[img > 0].min() if (img > 0).any() else 1
    return np.rint(img / step).astype(np.int32)


def read_poses(path: Path, frames: int) -> np.ndarray:
    """The first `frames` 3 x 4 poses of a KITTI pose file, as 4 x 4 matrices."""
    rows = np.loadtxt(path, max_rows=frames).reshape(-1, 3, 4)
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3, :] = rows
    return out


def cell_centres(mask: np.ndarray) -> np.ndarray:
    """Sensor-frame (x, y) of the centres of a mask's cells."""
    r, c = np.nonzero(mask)
    return np.stack([(HALF - r + 0.5) * CELL, (HALF - c + 0.5) * CELL], axis=1)


def to_cells(xy: np.ndarray) -> tuple:
    return HALF - np.floor(xy[:, 0] / CELL).astype(int), HALF - np.floor(xy[:, 1] / CELL).astype(int)


def matched_share(xy: np.ndarray, mask: np.ndarray) -> float:
    """Share of points `xy` (frame of `mask`) with a structure cell of `mask` within one cell."""
    if len(xy) == 0:
        return float("nan")
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    r, c = to_cells(xy)
    inside = (r >= 0) & (r <= 2 * HALF) & (c >= 0) & (c <= 2 * HALF)
    return float(np.mean(grown[r[inside], c[inside]])) if inside.any() else float("nan")


def f_score(counts_i, counts_j, pose_i, pose_j) -> float:
    """Structure F-score of frame j turned onto frame i, in the disc both see."""
    rel = np.linalg.inv(pose_i) @ pose_j
    yaw = np.arctan2(rel[1, 0], rel[0, 0])
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    t = rel[:2, 3]
    a, b = counts_i >= STRUCTURE, counts_j >= STRUCTURE
    xa, xb = cell_centres(a), cell_centres(b) @ rot.T + t
    seen = lambda xy: (np.linalg.norm(xy, axis=1) < CROP) & (np.linalg.norm(xy - t, axis=1) < CROP)
    precision, recall = matched_share(xb[seen(xb)], a), matched_share(xa[seen(xa)], drawn(xb))
    if not precision + recall > 0:
        return float("nan")
    return 2 * precision * recall / (precision + recall)


def drawn(xy: np.ndarray) -> np.ndarray:
    """A mask of the cells that the points `xy` fall in."""
    r, c = to_cells(xy)
    out = np.zeros((2 * HALF + 1, 2 * HALF + 1), bool)
    ok = (r >= 0) & (r <= 2 * HALF) & (c >= 0) & (c <= 2 * HALF)
    out[r[ok], c[ok]] = True
    return out


def pairs(poses: np.ndarray) -> dict:
    """Per query frame, its "moments apart" and "revisit" partner (0.5-2 m, heading <= 30 deg)."""
    xy, yaw = poses[:, :2, 3], np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    out = {"moments_apart": [], "revisit": []}
    for i in range(len(poses)):
        d = np.linalg.norm(xy[:i] - xy[i], axis=1)
        turn = np.abs(np.angle(np.exp(1j * (yaw[:i] - yaw[i]))))
        ok = (d >= NEAR[0]) & (d < NEAR[1]) & (turn <= MAX_YAW)
        near = [j for j in range(max(0, i - SHORT_GAP), i) if ok[j]]
        if near:
            out["moments_apart"].append((i, near[-1]))
        far = np.nonzero(ok[: max(0, i - REVISIT_GAP + 1)])[0]
        if len(far):
            out["revisit"].append((i, int(far[np.argmin(d[far])])))
    return out


def scores(counts, poses, kind_pairs) -> dict:
    """Median, quartiles and count of the F-scores of each kind of pair, with their distances."""
    out = {}
    for kind, ps in kind_pairs.items():
        f = np.array([f_score(counts(i), counts(j), poses[i], poses[j]) for i, j in ps])
        dist = np.array([np.linalg.norm(poses[i][:2, 3] - poses[j][:2, 3]) for i, j in ps])
        f = f[np.isfinite(f)]
        out[kind] = {
            "pairs": len(f),
            "f_median": float(np.median(f)) if len(f) else None,
            "f_quartiles": [float(q) for q in np.quantile(f, [0.25, 0.75])] if len(f) else None,
            "distance_median_m": float(np.median(dist)) if len(dist) else None,
            "frames_apart_median": float(np.median([i - j for i, j in ps])) if ps else None,
        }
    m, r = out["moments_apart"]["f_median"], out["revisit"]["f_median"]
    out["revisit_loss"] = None if m is None or r is None else 1.0 - r / m
    return out


def cached_counts(make) -> callable:
    """`make(i)` remembered per frame."""
    cache = {}

    def get(i):
        if i not in cache:
            cache[i] = make(i)
        return cache[i]

    return get


def run_sets(description: str, measure) -> tuple:
    """Parse the flags both sim-to-real checks share (--bev, --frames, --sim, --out) and
    run `measure(counts, poses)` on the real KITTI 00 images and on every simulated set
    (`counts(i)`: frame i's density image, remembered). Returns the flags and the results
    by set name, the real one first."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--bev", type=Path, default=Path("../shared/data/real/kitti_bev/00"),
                    help="the real images (imgs/, pose.txt) of KITTI 00")
    ap.add_argument("--frames", type=int, default=3000, help="frames 0..N-1 (BEVPlace trains on 00 below 3000)")
    ap.add_argument("--sim", action="append", default=[], metavar="NAME=DIR",
                    help="a simulated KITTI-layout sequence along the same poses (repeatable)")
    ap.add_argument("--out", type=Path, required=True, help="report JSON")
    args = ap.parse_args()
    real = cached_counts(lambda i: counts_from_png(args.bev / "imgs" / f"{i:06d}.png"))
    sets = {"kitti": measure(real, read_poses(args.bev / "pose.txt", args.frames))}
    print("kitti", json.dumps(sets["kitti"]), file=sys.stderr)
    for spec in args.sim:
        name, _, folder = spec.partition("=")
        folder = Path(folder)
        scan = lambda i, f=folder: np.fromfile(f / "velodyne" / f"{i:06d}.bin", np.float32).reshape(-1, 4)
        sim = cached_counts(lambda i, scan=scan: counts_from_scan(scan(i)))
        sets[name] = measure(sim, read_poses(folder / "poses.txt", args.frames))
        print(name, json.dumps(sets[name]), file=sys.stderr)
    return args, sets


def main() -> None:
    args, sets = run_sets(__doc__.split("\n\n")[0], lambda counts, poses: scores(counts, poses, pairs(poses)))
    report = {"provenance": provenance("scripts/peers/sim2real_change.py"), "frames": args.frames,
              "structure_voxels": STRUCTURE, "near_m": NEAR, "sets": sets}
    args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
