#!/usr/bin/env bash
# Choose the registration's yaw hypotheses on the validation split, never on a test query:
# KITTI 00 queries 1500-1699 against frames 0-1499, and 2400-2499 against 0-2399, the two
# parts train-bev held out (docs/MODEL.md). Each setting runs `findernet eval-bev` on both
# parts; the summary goes to docs/results/bev_val_sweep.json and its table into
# docs/EVALUATION.md (scripts/tables.py).
#
#   scripts/bev_registration_sweep.sh [OUT_DIR [SUMMARY.json]]   (about 5 minutes per setting here)
#
# FINDERNET_SWEEP_SETTINGS replaces the settings below (name:hypotheses:fan-steps:fan-deg[:spectral-peaks]),
# for example "h3f2d6:3:2:6 h3f2d6s1:3:2:6:1" with docs/results/bev_val_spectral.json as the summary.
set -euo pipefail
cd "$(dirname "$0")/.."
data="${FINDERNET_REAL_DATA:-../shared/data/real}"
bin=./target/release/findernet
out="${1:-runs/bev_val_sweep}"
summary="${2:-docs/results/bev_val_sweep.json}"
mkdir -p "$out"
# name: hypotheses fan-steps fan-deg [spectral-peaks]
settings=(h1f0:1:0:12 h3f0:3:0:12 h1f2d12:1:2:12 h3f1d12:3:1:12 h3f2d6:3:2:6 h3f2d8:3:2:8
    h3f2d12:3:2:12 h3f2d16:3:2:16 h3f3d8:3:3:8 h3f3d12:3:3:12 h5f2d12:5:2:12)
if [[ -n "${FINDERNET_SWEEP_SETTINGS:-}" ]]; then read -r -a settings <<<"$FINDERNET_SWEEP_SETTINGS"; fi
for s in "${settings[@]}"; do
    IFS=: read -r name h steps deg spectral <<<"$s"
    for part in a b; do
        if [[ $part == a ]]; then fr=(--frames 1700 --split 1500); else fr=(--frames 2500 --split 2400); fi
        [[ -f "$out/$name.$part/report.json" ]] && continue
        "$bin" eval-bev --images "$data/kitti_bev/00/imgs" --poses "$data/kitti_poses/00.txt" \
            --calib "$data/kitti_calib/Tr_velo_to_cam.txt" --kitti-seq 0 "${fr[@]}" --gap 0 --positive-gap 200 \
            --name "val_$name.$part" --no-ap --no-baselines --yaw-hypotheses "$h" \
            --yaw-fan-steps "$steps" --yaw-fan-deg "$deg" --yaw-spectral-peaks "${spectral:-0}" \
            --out "$out/$name.$part" >"$out/$name.$part.log" 2>&1
    done
done
python3 scripts/bev_sweep_summary.py "$out" "$summary"
python3 scripts/tables.py
