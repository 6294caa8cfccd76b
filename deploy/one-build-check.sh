#!/usr/bin/env bash
# Checks that the README's two set-up commands share one build:
#   cargo run --release -p poms-master -- ...     and     cargo test --release --workspace
# Asks cargo for each command's unit graph (what it would compile, with every dependency's
# features; nothing is compiled, ~2 s) and fails if the first needs a unit the second does
# not build: then the two resolve some dependency's features differently, and running one
# after the other recompiles everything above that dependency (burn, rapier, ...).
# The fix is in the root Cargo.toml ("One build for both README commands").
# `--unit-graph` is unstable; RUSTC_BOOTSTRAP=1 lets the stable cargo print it.
set -euo pipefail
cd "$(dirname "$0")/.."
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
graph() { RUSTC_BOOTSTRAP=1 cargo "$@" --release --locked --unit-graph -Z unstable-options; }
graph build -p poms-master > "$scratch/run.json"
graph test --workspace --no-run > "$scratch/test.json"
python3 - "$scratch/run.json" "$scratch/test.json" <<'EOF'
import hashlib, json, sys

def units(path):
    graph = json.load(open(path))["units"]
    memo = {}
    def key(i):
        # A unit's identity: package, target, mode, features, profile, and its dependencies'.
        if i not in memo:
            u = graph[i]
            deps = sorted(key(d["index"]) for d in u["dependencies"])
            text = json.dumps([u["pkg_id"], u["target"]["name"], u["target"]["kind"], u["mode"],
                               sorted(u["features"]), u["profile"], u["platform"], deps])
            memo[i] = hashlib.sha1(text.encode()).hexdigest()
        return memo[i]
    return {key(i): graph[i] for i in range(len(graph))}

run, test = units(sys.argv[1]), units(sys.argv[2])
extra = [u for k, u in run.items() if k not in test]
for u in sorted(extra, key=lambda u: u["pkg_id"]):
    name = u["pkg_id"].split("#")[-1].split("/")[-1]
    print(f"  only for `cargo run`: {name} {u['target']['name']} [{','.join(sorted(u['features']))}]")
print(f"cargo run -p poms-master: {len(run)} units; cargo test --workspace: {len(test)} units; "
      f"{len(extra)} of the first not in the second")
sys.exit(1 if extra else 0)
EOF
echo "one build serves both README commands"
