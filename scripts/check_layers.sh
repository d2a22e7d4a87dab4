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
exit $fail
