#!/usr/bin/env bash
# ROS 2 bags against the reference Python tools (not part of CI: it needs PyPI):
# 1. a bag written by `mcap` + `mcap-ros2-support` from KITTI scans is listed by
#    `findernet inspect`, one of its scans read back, and replayed by an agent into a broker;
# 2. a bag written by `findernet-sim generate --format mcap`, and the broker's map.mcap of
#    step 1, are read by the Python reader with every schema and message decoded.
#   cargo build --release --workspace && scripts/mcap/interop.sh [OUT_DIR]
# FINDERNET_MCAP_VENV overrides the venv's place (default target/mcap-venv), FINDERNET_BIN_DIR
# the binaries' folder (default target/release).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$here/../.."
bin="${FINDERNET_BIN_DIR:-$root/target/release}"
out="${1:-$root/runs/mcap_interop}"
venv="${FINDERNET_MCAP_VENV:-$root/target/mcap-venv}"
real="${FINDERNET_REAL_DATA:-$root/../shared/data/real}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q -r "$here/requirements.txt"
fi
mkdir -p "$out"
scans=("$real"/kitti00_samples/*.bin)
"$venv/bin/python" "$here/make_ros2_bag.py" "$out/python.mcap" "${scans[@]}"
"$bin/findernet" inspect "$out/python.mcap"
"$bin/findernet" inspect "$out/python.mcap" --frame 0
prefix="fnmcap_$$_"
rm -rf "$out/places.redb" "$out/map"
"$bin/findernet-broker" --prefix "$prefix" --db "$out/places.redb" --stats "$out/broker.json" --map-out "$out/map" \
    > "$out/broker.log" 2>&1 &
broker=$!
trap 'kill $broker 2>/dev/null || true' EXIT
for _ in $(seq 100); do grep -q ready "$out/broker.log" 2>/dev/null && break; sleep 0.2; done
"$bin/findernet-agent" --agent 0 --replay "$out/python.mcap" --topic /velodyne_points \
    --prefix "$prefix" --rate 5 --linger 1 --stats "$out/agent.json"
kill -TERM $broker; wait $broker || true
python3 -c "import json,sys; s=json.load(open(sys.argv[1])); b=json.load(open(sys.argv[2])); print('agent published', s['published'], 'of', sys.argv[3], 'scans; broker stored', b['stored'])" \
    "$out/agent.json" "$out/broker.json" "${#scans[@]}"
"$bin/findernet-sim" generate --seq 4 --frames 5 --format mcap --out "$out/sim"
"$venv/bin/python" "$here/read_back.py" "$out/sim/flight.mcap"
"$venv/bin/python" "$here/read_back.py" "$out/map/map.mcap"
