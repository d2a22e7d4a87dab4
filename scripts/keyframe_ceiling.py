"""The ceiling a DEM method has on a sequence's revisit queries: how many of them have a
keyframe at all (their scan had a ground plane) and a positive that has one too. A query
without either is a miss for any method that reads keyframes, whatever its retrieval.

Reads `<seq>/poses.txt` and the DEM cache `findernet eval` made (`<seq>/cache/dem_*_v2.bin`);
the label is eval's: an earlier frame at least 50 frames back within 4 m in plan, queries
from frame 100. Plain Python, no packages.

    python3 scripts/keyframe_ceiling.py data/luf4 [data/luf5 ...]
"""
import glob
import math
import struct
import sys


def ground_flags(seq):
    path = sorted(glob.glob(f"{seq}/cache/dem_*_v2.bin"))[0]
    with open(path, "rb") as f:
        assert f.read(8) == b"FNDEM1\0\0", path
        cells, _res, _mh, n = struct.unpack("<4I", f.read(16))
        ok = []
        for _ in range(n):
            ok.append(f.read(13)[0] == 1)
            f.seek(cells * cells * 2, 1)
    return ok


def main():
    for seq in sys.argv[1:]:
        ok = ground_flags(seq)
        xy = []
        z = []
        for line in open(f"{seq}/poses.txt"):
            v = [float(t) for t in line.split()]
            xy.append((v[3], v[7]))
            z.append(v[11])
        queries = with_kf = both = 0
        for i in range(100, len(xy)):
            pos = [j for j in range(0, i - 50) if math.dist(xy[i], xy[j]) <= 4.0]
            if not pos:
                continue
            queries += 1
            with_kf += ok[i]
            both += ok[i] and any(ok[j] for j in pos)
        missing = [zz for zz, o in zip(z, ok) if not o]
        print(f"{seq}: {len(ok)} frames, {len(missing)} without a ground plane "
              f"(median world z {sorted(missing)[len(missing) // 2] if missing else 0:.1f} m); "
              f"{queries} revisit queries, {with_kf} with a keyframe, {both} also with a keyframed positive: "
              f"ceiling {both / max(queries, 1):.3f}")


if __name__ == "__main__":
    main()
