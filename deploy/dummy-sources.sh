#!/usr/bin/env sh
# Gives every workspace member whose Cargo.toml is present (and nothing else) the smallest
# sources cargo needs to build it: an empty src/lib.rs, `fn main() {}` for build.rs (when it
# has build-dependencies) and for every [[bin]]/[[bench]]/[[test]]/[[example]] target.
# deploy/Dockerfile runs it to build and cache the dependencies before copying the real
# sources; deploy/validate.sh runs it in a scratch copy to check that trick still works.
set -eu
cd "${1:-.}"
members=$(sed -n 's/^members *= *\[\(.*\)\].*/\1/p' Cargo.toml | tr -d '" ' | tr ',' ' ')
[ -n "$members" ] || { echo "no workspace members in Cargo.toml" >&2; exit 1; }
for member in $members; do
    manifest="$member/Cargo.toml"
    [ -f "$manifest" ] || { echo "missing $manifest" >&2; exit 1; }
    mkdir -p "$member/src"
    [ -f "$member/src/lib.rs" ] || : > "$member/src/lib.rs"
    if grep -q '^\[build-dependencies\]' "$manifest"; then
        echo 'fn main() {}' > "$member/build.rs"
    fi
    # Target files: explicit `path = ...`, else the default for the target's kind and name.
    awk '
        /^\[\[(bin|bench|test|example)\]\]/ { flush(); kind = $0; gsub(/[\[\]]/, "", kind); next }
        /^\[/ { flush(); kind = ""; next }
        kind != "" && /^name *=/ { v = $0; sub(/^[^=]*= *"/, "", v); sub(/".*/, "", v); name = v }
        kind != "" && /^path *=/ { v = $0; sub(/^[^=]*= *"/, "", v); sub(/".*/, "", v); path = v }
        function flush() {
            if (kind == "") return
            if (path == "") {
                dir = (kind == "bin") ? "src/bin" : (kind == "bench") ? "benches" : (kind == "test") ? "tests" : "examples"
                path = dir "/" name ".rs"
            }
            print path; kind = ""; name = ""; path = ""
        }
        END { flush() }
    ' "$manifest" | while read -r target; do
        mkdir -p "$member/$(dirname "$target")"
        echo 'fn main() {}' > "$member/$target"
    done
done
