#!/usr/bin/env bash
# The real-LiDAR benchmark (issue "Real LiDAR at scale"): findernet eval-bev on the BEVPlace
# images of KITTI 00, 02, 05 and 06 under BEVPlace's protocol, one report JSON per sequence
# in docs/results/ (each with its commit, date, machine and command), then the tables.
#
#   scripts/bev_benchmark.sh [MODEL_DIR] [extra eval-bev flags...]
#
# MODEL_DIR defaults to the shipped BEV model. Run it with nothing else on the machine for
# the timings.
set -euo pipefail
cd "$(dirname "$0")/.."
data="${FINDERNET_REAL_DATA:-../shared/data/real}"
bin=./target/release/findernet
model=()
if [[ $# -gt 0 && -d "$1" ]]; then model=(--model "$1"); shift; fi
# The validation split inside the training frames (00 frames 0-2999: database 0-1499,
# queries 1500-2999), where the search defaults were chosen: docs/results/bev_val00.json.
"$bin" eval-bev --images "$data/kitti_bev/00/imgs" --poses "$data/kitti_poses/00.txt" \
    --calib "$data/kitti_calib/Tr_velo_to_cam.txt" --kitti-seq 0 --frames 3000 --split 1500 --gap 0 \
    --name val00 --no-ap --no-baselines "${model[@]}" --out runs/bev_eval/val00 "$@"
cp runs/bev_eval/val00/report.json docs/results/bev_val00.json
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
