#!/usr/bin/env bash
# Puts the refit cache of long PoMS runs into git while they run, so that a run longer
# than the machine lasts can be remade from its start by the next one (docs/results.md,
# "What is left to run"). Usage, from anywhere:
#
#   docs/results/refits/commit-refits.sh [CACHE_DIR] [HOURS]
#
# Every 5 minutes, for HOURS (default 24), it commits what is new or changed in
# CACHE_DIR (default docs/results/refits/bipedal-kicker). A finished refit holds no
# optimiser state and is the small file (< 3 MB): it goes in at once. A refit still
# training is a snapshot that the next one supersedes: it goes in only once it holds
# 25 minutes of training past its last commit, so git does not fill with snapshots of a
# few minutes' work. Only the cache's files are committed (`git commit -- paths`),
# whatever else is staged. A log line per commit goes to stderr.
set -euo pipefail
cd "$(dirname "$0")/../../.."

cache_dir=${1:-docs/results/refits/bipedal-kicker}
hours=${2:-24}
finished_below=3000000
snapshot_every=1500

declare -A pending_since
rounds=$((hours * 12))
for ((round = 0; round < rounds; round++)); do
    sleep 300
    now=$(date +%s)
    todo=()
    while IFS= read -r file; do
        [[ $file == *.pb ]] || continue
        [ -f "$file" ] || continue
        if [ "$(stat -c %s "$file")" -lt "$finished_below" ]; then
            todo+=("$file")
        else
            : "${pending_since[$file]:=$now}"
            if ((now - pending_since[$file] >= snapshot_every)); then
                todo+=("$file")
                pending_since[$file]=$now
            fi
        fi
    done < <(git ls-files --others --exclude-standard -- "$cache_dir"; git diff --name-only -- "$cache_dir")
    [ ${#todo[@]} -gt 0 ] || continue
    count=$(find "$cache_dir" -name 'refit-*.pb' | wc -l)
    if git add -- "${todo[@]}" &&
        git commit -q -m "results: refit cache for the kicker runs ($count refits, the newest perhaps still training)" -- "${todo[@]}"; then
        echo "$(date -u +%FT%TZ) committed ${todo[*]}" >&2
    else
        echo "$(date -u +%FT%TZ) commit failed (index busy?); trying again in 5 minutes" >&2
    fi
done
