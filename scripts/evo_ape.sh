#!/usr/bin/env bash
# Score a swarm map's trajectories with evo (Grupp, https://github.com/MichaelGrupp/evo), the
# tool the literature reports ATE with: the TUM and KITTI files that the broker's map
# (`[map] out`, `findernet-sim swarm --out DIR` -> DIR/map) and `findernet-sim swarm-map
# --out DIR` write, each against the truth beside it. Prints evo's aligned ATE RMSE per
# agent for the odometry and the optimised trajectory, in both formats, next to the
# figures of the run's report.json when there is one. Not part of CI (it needs PyPI).
#
# Usage: scripts/evo_ape.sh MAP_DIR [VENV]
#   MAP_DIR  a folder with agent_<a>.tum, agent_<a>_odometry.tum, agent_<a>_truth.tum and
#            their *_kitti.txt twins
#   VENV     where evo is installed (default $EVO_VENV or ~/.cache/findernet/evo-venv)
set -euo pipefail

map=${1:?usage: scripts/evo_ape.sh MAP_DIR [VENV]}
venv=${2:-${EVO_VENV:-$HOME/.cache/findernet/evo-venv}}
EVO_VERSION=1.31.1

if [ ! -x "$venv/bin/evo_ape" ]; then
    echo "installing evo $EVO_VERSION into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet "evo==$EVO_VERSION"
fi

# evo's RMSE line of one comparison.
rmse() {
    "$venv/bin/evo_ape" "$@" --align --no_warnings | awk '$1 == "rmse" { print $2 }'
}

report="$map/../report.json"
printf '%-6s %-10s %10s %10s %10s\n' agent trajectory "evo tum" "evo kitti" "report"
for truth in "$map"/agent_*_truth.tum; do
    a=$(basename "$truth" | sed -E 's/agent_([0-9]+)_truth.tum/\1/')
    for kind in odometry optimised; do
        suffix=$([ "$kind" = odometry ] && echo _odometry || echo "")
        tum=$(rmse tum "$truth" "$map/agent_${a}${suffix}.tum")
        kitti=$(rmse kitti "$map/agent_${a}_truth_kitti.txt" "$map/agent_${a}${suffix}_kitti.txt")
        ours=-
        if [ -f "$report" ]; then
            field=$([ "$kind" = odometry ] && echo ate_odometry_m || echo ate_optimised_m)
            ours=$(python3 -c "import json,sys; t=[x for x in json.load(open(sys.argv[1])).get('trajectories', []) if x['agent']==int(sys.argv[2])]; print(f\"{t[0][sys.argv[3]]:.6f}\" if t else '-')" "$report" "$a" "$field")
        fi
        printf '%-6s %-10s %10s %10s %10s\n' "$a" "$kind" "$tum" "$kitti" "$ours"
    done
done
