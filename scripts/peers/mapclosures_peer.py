#!/usr/bin/env python3
"""MapClosures (Gupta et al., PRBonn, PyPI `map-closures`) as a peer in `findernet eval`.

Runs MapClosures with its own KISS-ICP odometry over a KITTI-layout folder (velodyne/*.bin),
exactly as its pipeline does (a local map every 100 m of odometry, BEV density map, ORB,
HBST matching, 2-D RANSAC), then turns its map-to-map closures into one candidate per
frame, the records `findernet eval --map-closures FILE` scores with our protocol:

- every frame of a query local map takes that map's closure with the most inliers;
- the frame's odometry position in the query map is carried by the closure pose into the
  reference map, and its candidate is the reference map's frame nearest in plan (x, y) to
  it, by odometry alone;
- the score is the closure's inlier count (more is better); a frame whose carried position
  lies farther than --max-offset metres from every reference frame gets no candidate (the
  method knows it did not see that place);
- frames of maps without a closure get no candidate.

No ground truth is read. The run (odometry and closures) is cached in --work, so another
--max-offset only converts again. Use scripts/peers/map_closures.sh, which pins the venv.
"""

import argparse
import json
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from provenance import provenance  # noqa: E402  (scripts/provenance.py; re-exported to the other peers)


def read_kitti_poses(path: Path) -> np.ndarray:
    """12-column KITTI poses as 4x4 matrices."""
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    return np.concatenate([rows, np.tile([[[0, 0, 0, 1.0]]], (len(rows), 1, 1))], axis=1)


PIPELINE_MAP_DISTANCE = 100.0  # map_closures.pipeline: a local map per KISS-ICP max_range


def run_map_closures(seq: Path, work: Path, odometry_source: str, map_distance: float) -> dict:
    """The MapClosures pipeline's own loop, keeping every closure with its inliers. The
    odometry is its own KISS-ICP (`kiss`) or the sequence's drifting odometry.txt (`file`); a
    local map ends when the odometry is `map_distance` from its start (the pipeline's: 100 m,
    KISS-ICP's max_range)."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP
    from map_closures.config import MapClosuresConfig
    from map_closures.map_closures import MapClosures
    from map_closures.voxel_map import VoxelMap

    scans = sorted((seq / "velodyne").glob("*.bin"))
    if not scans:
        sys.exit(f"{seq}/velodyne holds no .bin scans")
    config = MapClosuresConfig()
    closer = MapClosures(config)
    kiss = KISSConfig()
    kiss.mapping.voxel_size = 1.0  # the values of map_closures.pipeline
    kiss.data.max_range = 100.0
    odometry = KissICP(kiss)
    given = read_kitti_poses(seq / "odometry.txt") if odometry_source == "file" else None
    if given is not None and len(given) != len(scans):
        sys.exit(f"{seq}/odometry.txt has {len(given)} poses for {len(scans)} scans")
    local_map = VoxelMap(voxel_size=config.density_map_resolution, max_distance=kiss.data.max_range)
    odom = np.zeros((len(scans), 4, 4))
    ranges, closures = [], []
    map_idx, start, map_pose = 0, 0, np.eye(4)
    started = time.time()
    for k, path in enumerate(scans):
        points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        if given is None:
            deskewed, _ = odometry.register_frame(points, np.array([]))
            odom[k] = odometry.last_pose
        else:  # KISS-ICP's preprocessing without its registration: the range clip
            deskewed = points[np.linalg.norm(points, axis=1) <= kiss.data.max_range]
            odom[k] = np.linalg.inv(given[0]) @ given[k]
        frame_to_map = np.linalg.inv(map_pose) @ odom[k]
        local_map.integrate_frame(deskewed, frame_to_map)
        if np.linalg.norm(frame_to_map[:3, 3]) > map_distance or k == len(scans) - 1:
            for c in closer.get_closures(map_idx, local_map.point_cloud()):
                if c.number_of_inliers > config.inliers_threshold:
                    closures.append(
                        {
                            "reference_map": int(c.source_id),
                            "query_map": int(c.target_id),
                            "inliers": int(c.number_of_inliers),
                            "pose": np.asarray(c.pose).ravel().tolist(),
                        }
                    )
            ranges.append([start, k + 1])
            local_map.remove_far_away_points(frame_to_map[:3, 3])
            kept = local_map.point_cloud()
            local_map.clear()
            local_map.integrate_frame(kept, np.linalg.inv(odom[k]) @ map_pose)
            map_pose, start, map_idx = odom[k].copy(), k, map_idx + 1
        if k % 250 == 0:
            print(f"{k}/{len(scans)} scans, {map_idx} local maps, {len(closures)} closures", file=sys.stderr)
    raw = {
        "frames": len(scans),
        "seconds": time.time() - started,
        "local_maps": ranges,
        "closures": closures,
    }
    work.mkdir(parents=True, exist_ok=True)
    np.savetxt(work / "kiss_poses_kitti.txt", odom[:, :3].reshape(-1, 12))  # the odometry used
    (work / "closures.json").write_text(json.dumps(raw))
    return raw


def per_frame_candidates(raw: dict, odom: np.ndarray, max_offset: float) -> list:
    """One (query, candidate, inliers) record per frame that MapClosures places (see the doc)."""
    best = {}
    for c in raw["closures"]:
        q = c["query_map"]
        if q not in best or c["inliers"] > best[q]["inliers"]:
            best[q] = c
    ranges = raw["local_maps"]
    records = []
    for q, c in sorted(best.items()):
        (qa, qb), (ra, rb) = ranges[q], ranges[c["reference_map"]]
        t_query_ref = np.asarray(c["pose"]).reshape(4, 4)  # p_query = pose @ p_ref (AlignRansac2D)
        in_query = np.linalg.inv(odom[qa]) @ odom[qa:qb]
        in_ref = np.linalg.inv(t_query_ref) @ in_query
        ref = (np.linalg.inv(odom[ra]) @ odom[ra:rb])[:, :2, 3]
        for offset, pose in enumerate(in_ref):
            gaps = np.linalg.norm(ref - pose[:2, 3], axis=1)
            j = int(np.argmin(gaps))
            if gaps[j] <= max_offset:
                records.append({"query": qa + offset, "candidate": ra + j, "score": c["inliers"]})
    # a frame shared by two maps (each map starts on the last frame of the one before) keeps
    # its best record
    by_query = {}
    for r in records:
        if r["query"] not in by_query or r["score"] > by_query[r["query"]]["score"]:
            by_query[r["query"]] = r
    return [by_query[i] for i in sorted(by_query)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seq", type=Path, help="KITTI-layout folder (velodyne/*.bin)")
    ap.add_argument("--out", type=Path, required=True, help="records for `findernet eval --map-closures`")
    ap.add_argument("--work", type=Path, help="cache of the run (default: OUT's folder/map_closures_<seq>)")
    ap.add_argument("--odometry", choices=["kiss", "file"], default="kiss",
                    help="MapClosures' own KISS-ICP, or the sequence's drifting odometry.txt (no ground truth)")
    ap.add_argument("--max-offset", type=float, default=4.0,
                    help="metres from the reference trajectory beyond which a frame gets no candidate")
    ap.add_argument("--map-distance", type=float, default=PIPELINE_MAP_DISTANCE,
                    help="metres of odometry after which a local map ends (the pipeline's: 100)")
    args = ap.parse_args()
    split = "" if args.map_distance == PIPELINE_MAP_DISTANCE else f"_{args.map_distance:g}m"
    work = args.work or args.out.parent / f"map_closures_{args.seq.name}_{args.odometry}{split}"
    if (work / "closures.json").exists():
        raw = json.loads((work / "closures.json").read_text())
    else:
        raw = run_map_closures(args.seq, work, args.odometry, args.map_distance)
    odom = read_kitti_poses(work / "kiss_poses_kitti.txt")
    records = per_frame_candidates(raw, odom, args.max_offset)
    out = {
        "method": "MapClosures",
        "versions": {p: version(p) for p in ("map_closures", "kiss-icp", "numpy")},
        "sequence": str(args.seq),
        "frames": raw["frames"],
        "odometry": args.odometry,
        "max_offset_m": args.max_offset,
        "map_distance_m": args.map_distance,
        "local_maps": len(raw["local_maps"]),
        "closures": len(raw["closures"]),
        "seconds": raw["seconds"],
        "provenance": provenance("scripts/peers/map_closures.sh"),
        "records": records,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"{len(records)} frames with a candidate of {raw['frames']}; {len(raw['closures'])} closures "
          f"between {len(raw['local_maps'])} local maps; {raw['seconds']:.0f} s; {args.out}")


if __name__ == "__main__":
    main()
