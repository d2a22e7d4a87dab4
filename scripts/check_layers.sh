#!/usr/bin/env bash
# The layering the compiler keeps honest (docs/ARCHITECTURE.md, "Crates"): the science crate
# `findernet` depends on no transport (iceoryx2, zenoh, tokio), and the transport crate
# `findernet-link` knows nothing of the science (no findernet, no burn). Fails naming the
# dependency that breaks it.
set -euo pipefail
cd "$(dirname "$0")/.."
fail=0
check() { # crate, forbidden-pattern, what
    local found
    found=$(cargo tree -p "$1" -e normal,build --prefix none --locked | grep -E "^($2) v" | sort -u || true)
    if [[ -n $found ]]; then
        echo "LAYERING BROKEN: $1 depends on $3:"; echo "$found"; fail=1
    else
        echo "ok: $1 depends on no $3"
    fi
}
check findernet 'iceoryx2[a-z0-9_-]*|zenoh[a-z0-9_-]*|tokio[a-z0-9_-]*' "transport (iceoryx2, zenoh, tokio)"
check findernet-link 'findernet|burn[a-z0-9_-]*' "science (findernet, burn)"
# Inside the science crate, a module imports only from its layer or below (ARCHITECTURE.md,
# "Module layers"): geometry < codec, index < model < keynet, register, pipeline < baseline
# < eval. Test code is not checked (a test may read a real model or evaluate).
uses() { # module files, forbidden modules, what
    local found
    found=$(grep -rnE "crate::($2)\b" $1 --include=*.rs | grep -vE '^[^:]*tests?(\.rs|/)|//' || true)
    if [[ -n $found ]]; then
        echo "LAYERING BROKEN: $3:"; echo "$found"; fail=1
    else
        echo "ok: $3"
    fi
}
src=common/src
uses "$src/cloud $src/geom.rs $src/canon.rs $src/dem.rs $src/dataset.rs $src/demcache.rs $src/bev $src/graph" \
    'model|keynet|register|index|codec|pipeline|baseline|eval' "geometry imports nothing above it"
uses "$src/codec $src/index" 'model|keynet|register|pipeline|baseline|eval' \
    "the wire format and the retrieval index import no network"
uses "$src/model" 'keynet|register|pipeline|baseline|eval' "the networks import nothing above them"
uses "$src/keynet $src/register $src/pipeline.rs" 'baseline|eval' \
    "keypoints, registration and the pipeline import neither baselines nor evaluation"
uses "$src/chart.rs $src/progress.rs $src/logging.rs" \
    'cloud|geom|canon|dem|dataset|demcache|bev|model|keynet|register|index|codec|pipeline|baseline|eval' \
    "chart, progress and logging import no science"
exit $fail
