#!/usr/bin/env bash
# Choose the place search's settings on the validation split, never on a test query: KITTI
# 00 queries 1500-1699 against frames 0-1499, and 2400-2499 against 0-2399, the two parts
# train-bev held out (docs/MODEL.md). Each setting runs `findernet eval-bev` on both parts,
# plain and rotated, without the pairs' registration; the summary (Recall@1, the key's,
# the candidates' ceiling and the query times) goes to docs/results/bev_val_search.json and
# its table into docs/EVALUATION.md (scripts/tables.py).
#
#   scripts/bev_search_sweep.sh [OUT_DIR [SUMMARY.json]]   (about 2 minutes per setting here)
#
# FINDERNET_SEARCH_SETTINGS replaces the settings below (name:flag=value[,flag=value...]);
# FINDERNET_SWEEP_FLAGS replaces the flags every setting shares (default: no registration of
# the positive pairs, `--pair-step 0`), e.g. '--pair-step 4 --positive-radius 8' to compare
# registrations on the validation pairs up to 8 m apart.
set -euo pipefail
cd "$(dirname "$0")/.."
data="${FINDERNET_REAL_DATA:-../shared/data/real}"
bin=./target/release/findernet
out="${1:-runs/bev_val_search}"
summary="${2:-docs/results/bev_val_search.json}"
mkdir -p "$out"
settings=(vh1:--verify-yaw-hypotheses=1 vh2:--verify-yaw-hypotheses=2 vh3:--verify-yaw-hypotheses=3
    kt2:--key-turns=2 kt3:--key-turns=3)
if [[ -n "${FINDERNET_SEARCH_SETTINGS:-}" ]]; then read -r -a settings <<<"$FINDERNET_SEARCH_SETTINGS"; fi
read -r -a shared <<<"${FINDERNET_SWEEP_FLAGS:---pair-step 0}"
for s in "${settings[@]}"; do
    name="${s%%:*}"
    IFS=, read -r -a flags <<<"${s#*:}"
    printf '%s\n' "${flags[@]}" >"$out/$name.flags"
    for part in a b; do
        if [[ $part == a ]]; then fr=(--frames 1700 --split 1500); else fr=(--frames 2500 --split 2400); fi
        [[ -f "$out/$name.$part/report.json" ]] && continue
        "$bin" eval-bev --images "$data/kitti_bev/00/imgs" --poses "$data/kitti_poses/00.txt" \
            --calib "$data/kitti_calib/Tr_velo_to_cam.txt" --kitti-seq 0 "${fr[@]}" --gap 0 --positive-gap 200 \
            --name "val_$name.$part" --no-ap --no-baselines "${shared[@]}" "${flags[@]}" \
            --out "$out/$name.$part" >"$out/$name.$part.log" 2>&1
    done
done
python3 scripts/bev_search_summary.py "$out" "$summary"
python3 scripts/tables.py
