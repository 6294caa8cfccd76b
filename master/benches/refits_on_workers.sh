#!/usr/bin/env bash
# What `serve --refits-on-workers` takes off the master: its CPU time for the same three
# autoencoder experiments (poms, dde, poms-no-jacobian on 2D-Striker, 8,000 evaluations,
# loops of 10 × 200, `fast` refits: 9 refits in all) on two one-thread workers, refits
# trained by the master, then by the workers; the archives must be byte-identical.
#
#   cargo build --release -p poms-master -p poms-worker && bash master/benches/refits_on_workers.sh
#
# Prints one line per mode: wall time, the master process's CPU seconds (user + system,
# from /proc), refits the workers trained, and each experiment's archive digest.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin="${CARGO_TARGET_DIR:-target}/release"
[ -x "$bin/poms-master" ] && [ -x "$bin/poms-worker" ] || {
    echo "build first: cargo build --release -p poms-master -p poms-worker" >&2; exit 1; }
scratch=$(mktemp -d)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$scratch"' EXIT

wait_for() { # file, pattern, count
    for _ in $(seq 1 300); do
        local n; n=$(grep -c "$2" "$1" 2>/dev/null || true)
        [ "${n:-0}" -ge "$3" ] && return 0; sleep 0.1
    done
    echo "timed out waiting for '$2' in $1" >&2; exit 1
}

measure() { # label, serve flags...
    local label=$1; shift
    local dir="$scratch/${label// /-}"; mkdir -p "$dir"
    "$bin/poms-master" serve --listen 127.0.0.1:0 --results "$dir/results" "$@" \
        > "$dir/master.out" 2> "$dir/master.log" &
    local master=$!
    wait_for "$dir/master.out" 'listening on' 1
    local url="http://$(grep 'listening on' "$dir/master.out" | awk '{print $NF}')"
    for w in 0 1; do
        "$bin/poms-worker" --master "$url" --id "w$w" --threads 1 > "$dir/w$w.out" 2> "$dir/w$w.log" &
    done
    wait_for "$dir/w0.out" 'connected to' 1; wait_for "$dir/w1.out" 'connected to' 1
    local start ids=()
    start=$(date +%s.%N)
    for algo in poms dde poms-no-jacobian; do
        ids+=("$("$bin/poms-master" submit --master "$url" --env striker2d --algo "$algo" \
            --evals 8000 --seed 1 --iterations-per-loop 10 --ae-schedule fast)")
    done
    for id in "${ids[@]}"; do "$bin/poms-master" watch --master "$url" "$id" > /dev/null; done
    local wall cpu digests=""
    wall=$(echo "$(date +%s.%N) - $start" | bc)
    cpu=$(awk -v t="$(getconf CLK_TCK)" '{printf "%.2f", ($14 + $15) / t}' /proc/$master/stat)
    for id in "${ids[@]}"; do digests+="$(md5sum < "$dir/results/$id/archive.csv" | cut -c1-12) "; done
    printf '%-22s wall %6.1f s  master CPU %6s s  refits on workers %s  archives %s\n' \
        "$label" "$wall" "$cpu" "$(cat "$dir"/w*.log | grep -c 'refit done' || true)" "$digests"
    kill "$master"; wait "$master" 2>/dev/null || true
    kill $(jobs -p) 2>/dev/null || true; wait 2>/dev/null || true
}

measure "refits on the master"
measure "refits on workers" --refits-on-workers
