#!/usr/bin/env bash
# Test hosts on one machine: a broker network namespace and N agent namespaces, each agent
# joined by a veth pair to a bridge in the broker's namespace (10.77.0.0/24; the broker is
# 10.77.0.1, agent i is 10.77.0.(10+i)). Needs root and iproute2.
#
#   scripts/netns.sh up N HOSTS.json   make them, check each agent reaches the broker, and
#                                      describe them in HOSTS.json (read by findernet-sim)
#   scripts/netns.sh down              remove them
#
# FINDERNET_NETNS_PREFIX (default "fn") names them, so runs can keep apart.
set -euo pipefail
pfx=${FINDERNET_NETNS_PREFIX:-fn}
broker="${pfx}-broker"

down() {
    local ns
    # Only the names `up` makes: another prefix's hosts (another run's) are left alone.
    for ns in $(ip netns list 2>/dev/null | awk '{print $1}' | grep -E "^${pfx}-(broker|agent[0-9]+)\$" || true); do
        ip netns del "$ns"
    done
}

up() {
    local n=$1 out=$2 i ns
    down
    ip netns add "$broker"
    ip -n "$broker" link set lo up
    ip -n "$broker" link add br0 type bridge forward_delay 0
    ip -n "$broker" addr add 10.77.0.1/24 dev br0
    ip -n "$broker" link set br0 up
    for i in $(seq 1 "$n"); do
        ns="${pfx}-agent${i}"
        ip netns add "$ns"
        ip -n "$ns" link set lo up
        ip link add eth0 netns "$ns" type veth peer name "veth${i}" netns "$broker"
        ip -n "$ns" addr add "10.77.0.$((10 + i))/24" dev eth0
        ip -n "$ns" link set eth0 up
        ip -n "$broker" link set "veth${i}" master br0
        ip -n "$broker" link set "veth${i}" up
    done
    # Reachability without ping: a TCP connection to a closed port of the broker is refused
    # at once when the path works, and times out when it does not.
    for i in $(seq 1 "$n"); do
        ns="${pfx}-agent${i}"
        local tries=0 said
        until said=$(ip netns exec "$ns" timeout 2 bash -c 'exec 3<>/dev/tcp/10.77.0.1/9' 2>&1 || true)
            [[ $said == *refused* ]]; do
            tries=$((tries + 1))
            if [ "$tries" -ge 20 ]; then
                echo "agent host $ns does not reach the broker host" >&2
                return 1
            fi
            sleep 0.25
        done
    done
    {
        printf '{\n  "broker": {"ns": "%s", "addr": "10.77.0.1"},\n  "agents": [\n' "$broker"
        for i in $(seq 1 "$n"); do
            printf '    {"ns": "%s-agent%d", "dev": "eth0", "addr": "10.77.0.%d"}%s\n' "$pfx" "$i" $((10 + i)) \
                "$([ "$i" -lt "$n" ] && echo , || true)"
        done
        printf '  ]\n}\n'
    } > "$out"
}

case "${1:-}" in
    up) up "${2:?number of agent hosts}" "${3:?hosts file to write}" ;;
    down) down ;;
    *) echo "usage: $0 up N HOSTS.json | down" >&2; exit 2 ;;
esac
