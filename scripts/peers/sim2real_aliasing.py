#!/usr/bin/env python3
"""How alike do distinct places look, real KITTI against the simulator?

The sim-to-real check of the aliasing factor (repeated facades, open places). Every frame
becomes a BEVPlace density image with the recipe of the real images (sim2real_change.py),
then a Scan Context on it: 20 rings x 60 sectors over the 25 m disc, each bin the largest
count in it, compared at the best of the 60 column shifts (the mean cosine distance over the
sectors that both hold something). So yaw does not matter, and a place is known by its
structure alone, as a loop detector knows it.

For every query frame i that has a frame "moments apart" (1-10 frames back, 0.5-2 m away in
plan, heading within 30 degrees: the same place, the same state of the world, a step on):
- d_self: the distance to that frame, what the place's own look changes over a step;
- d_impostor: the distance to the most alike frame more than 50 m away in plan (the discs
  of 25 m cannot share a cell): the place's best look-alike.
The ratio d_impostor / d_self says how much further the best look-alike lies than the place
itself a step on: a lower ratio is a more aliased world. Its quartiles are reported, and the
share of queries whose look-alike comes within 2 and within 3 times d_self. For the
revisits of sim2real_change.py (at least 100 frames back, 0.5-2 m, heading within 30
degrees), also the share whose look-alike is nearer than the revisit itself (dynamics and
aliasing together: a detector's recall@1 failures).

Real: KITTI 00 frames 0-2999 (never the test queries), images and pose.txt of kitti_bev/00.
Simulated: `kitti`-preset sequences along the same poses, with and without the aliasing
factor. Writes a report JSON with provenance.

    target/peers-venv/bin/python scripts/peers/sim2real_aliasing.py \\
        --sim all=data/k00_3000 --sim no_aliasing=data/k00_3000_noalias \\
        --out docs/results/aliasing_kitti00.json

The pinned venv of scripts/peers/map_closures.sh (numpy and OpenCV). Not CI.
"""

import json

import numpy as np
from mapclosures_peer import provenance
from sim2real_change import CELL, CROP, HALF, pairs, run_sets

RINGS, SECTORS = 20, 60
FAR = 50.0  # metres in plan: a frame this far away is another place
RATIOS = (2.0, 3.0)  # look-alike within this many times d_self
CHUNK = 40  # queries per matrix product


def polar_bins() -> tuple:
    """Ring and sector of every pixel of the 151 x 151 image (-1 outside the disc)."""
    r, c = np.mgrid[0 : 2 * HALF + 1, 0 : 2 * HALF + 1]
    x, y = (HALF - r + 0.5) * CELL, (HALF - c + 0.5) * CELL
    rho, theta = np.hypot(x, y), np.arctan2(y, x) + np.pi
    ring = np.where(rho < CROP, np.minimum((rho / CROP * RINGS).astype(int), RINGS - 1), -1)
    sector = np.minimum((theta / (2 * np.pi) * SECTORS).astype(int), SECTORS - 1)
    return ring.ravel(), sector.ravel()


def scan_context(counts: np.ndarray, bins: tuple) -> np.ndarray:
    """The rings x sectors descriptor of a density image (largest count per bin)."""
    ring, sector = bins
    inside = ring >= 0
    out = np.zeros((RINGS, SECTORS), np.float32)
    np.maximum.at(out, (ring[inside], sector[inside]), counts.ravel()[inside].astype(np.float32))
    return out


def distances(descs: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Scan Context distances of `queries` (indices) to every frame, at the best shift."""
    n = len(descs)
    norms = np.linalg.norm(descs, axis=1, keepdims=True)  # (n, 1, sectors)
    unit = np.divide(descs, norms, out=np.zeros_like(descs), where=norms > 0)
    occupied = (norms[:, 0, :] > 0).astype(np.float32)  # (n, sectors)
    flat_unit = unit.reshape(n, -1)
    out = np.empty((len(queries), n), np.float32)
    for start in range(0, len(queries), CHUNK):
        q = queries[start : start + CHUNK]
        shifted = np.stack([np.roll(unit[q], s, axis=2) for s in range(SECTORS)], axis=1)
        occ = np.stack([np.roll(occupied[q], s, axis=1) for s in range(SECTORS)], axis=1)
        sim = shifted.reshape(len(q) * SECTORS, -1) @ flat_unit.T
        both = occ.reshape(len(q) * SECTORS, -1) @ occupied.T
        mean = np.divide(sim, both, out=np.zeros_like(sim), where=both > 0)
        out[start : start + len(q)] = 1.0 - mean.reshape(len(q), SECTORS, n).max(axis=1)
    return out


def aliasing(counts, poses: np.ndarray) -> dict:
    """The look-alike statistics of one sequence (`counts(i)`: frame i's density image)."""
    bins = polar_bins()
    descs = np.stack([scan_context(counts(i), bins) for i in range(len(poses))])
    kind_pairs = pairs(poses)
    steps, revisits = dict(kind_pairs["moments_apart"]), dict(kind_pairs["revisit"])
    queries = np.array(sorted(steps))
    d = distances(descs, queries)
    xy = poses[:, :2, 3]
    far = np.linalg.norm(xy[queries][:, None, :] - xy[None, :, :], axis=2) > FAR
    impostor = np.where(far, d, np.inf).min(axis=1)
    own = d[np.arange(len(queries)), [steps[i] for i in queries]]
    ok = np.isfinite(impostor) & (own > 0)
    ratio = impostor[ok] / own[ok]
    row = {int(q): k for k, q in enumerate(queries)}
    beaten = [impostor[row[i]] < d[row[i], j] for i, j in revisits.items() if i in row]
    return {
        "queries": int(ok.sum()),
        "d_self_median": float(np.median(own[ok])),
        "d_impostor_median": float(np.median(impostor[ok])),
        "ratio_quartiles": [float(q) for q in np.quantile(ratio, [0.25, 0.5, 0.75])],
        "lookalike_within": {f"{r:g}": float(np.mean(ratio < r)) for r in RATIOS},
        "revisits": len(beaten),
        "revisits_beaten_by_impostor": float(np.mean(beaten)) if beaten else None,
    }


def main() -> None:
    args, sets = run_sets(__doc__.split("\n\n")[0], aliasing)
    report = {"provenance": provenance("scripts/peers/sim2real_aliasing.py"), "frames": args.frames,
              "rings": RINGS, "sectors": SECTORS, "far_m": FAR, "sets": sets}
    args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
