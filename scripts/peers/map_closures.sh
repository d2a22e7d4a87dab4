#!/usr/bin/env bash
# MapClosures as a peer: a pinned venv (made once), then scripts/peers/mapclosures_peer.py.
#   scripts/peers/map_closures.sh data/luf4 --out runs/mc_luf4.json
#   findernet eval --seq data/luf4 --map-closures runs/mc_luf4.json --json
# Not part of CI (it needs PyPI). FINDERNET_PEERS_VENV overrides the venv's place.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="${FINDERNET_PEERS_VENV:-$here/../../target/peers-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q -r "$here/requirements.txt"
fi
exec "$venv/bin/python" -X faulthandler "$here/mapclosures_peer.py" "$@"
