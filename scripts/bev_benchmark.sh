#!/usr/bin/env bash
# The real-LiDAR benchmark (issue "Real LiDAR at scale"): findernet eval-bev on the BEVPlace
# images of KITTI 00, 02, 05 and 06 under BEVPlace's protocol, one report JSON per sequence
# in docs/results/ (each with its commit, date, machine and command), then the tables.
#
#   scripts/bev_benchmark.sh [MODEL_DIR] [extra eval-bev flags...]
#
# MODEL_DIR defaults to the shipped BEV model. About 15-25 minutes per sequence on 2 cores
# (00 and 02 are the longest); run it with nothing else on the machine for the timings.
set -euo pipefail
cd "$(dirname "$0")/.."
data="${FINDERNET_REAL_DATA:-../shared/data/real}"
bin=./target/release/findernet
model=()
if [[ $# -gt 0 && -d "$1" ]]; then model=(--model "$1"); shift; fi
for seq in 00 02 05 06; do
    poses=(--poses "$data/kitti_bev/$seq/pose.txt")
    # The 00 pose file of the BEVPlace folder is up to 1.08 m off: use KITTI's with Tr.
    if [[ $seq == 00 ]]; then
        poses=(--poses "$data/kitti_poses/00.txt" --calib "$data/kitti_calib/Tr_velo_to_cam.txt")
    fi
    out="runs/bev_eval/$seq"
    "$bin" eval-bev --images "$data/kitti_bev/$seq/imgs" "${poses[@]}" --kitti-seq "$((10#$seq))" \
        --name "$seq" "${model[@]}" --out "$out" "$@"
    cp "$out/report.json" "docs/results/bev_$seq.json"
done
python3 scripts/tables.py
