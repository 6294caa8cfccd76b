#!/usr/bin/env bash
# Offline checks of the deployment files (no container engine or cluster needed):
#   1. docker-compose.yml: `docker compose config` (or Debian's `docker-compose config`),
#      alone and with the host-networking override docker-compose.hostnet.yml;
#   2. deploy/k8s/*.yaml: kubernetes-validate --strict against the schemas it bundles, for
#      the oldest and the newest Kubernetes we claim (native gRPC probes are GA in 1.27);
#      and the `kubectl kustomize` rendering too, when kubectl is installed;
#   3. deploy/Dockerfile's dependency layer: the dummy sources deploy/dummy-sources.sh
#      makes from the manifests alone satisfy `cargo metadata --locked`;
#   4. every file the crates' sources name in include_str!/include_bytes! (the presets in
#      deploy/experiments/, say) is copied into the build stage and not .dockerignore'd.
# Installs its tools when missing (idempotent; POMS_VALIDATE_INSTALL=0 skips that):
# Debian's docker-compose and PyPI's kubernetes-validate.
set -euo pipefail
cd "$(dirname "$0")/.."

KUBERNETES_VALIDATE_VERSION=1.37.0
K8S_VERSIONS=(1.27.0 1.37.0)

step() { printf '\n== %s\n' "$*"; }

# --- tools --------------------------------------------------------------------------------
compose=()
find_compose() {
    if docker compose version >/dev/null 2>&1; then
        compose=(docker compose)
    elif command -v docker-compose >/dev/null 2>&1; then
        compose=(docker-compose)
    fi
}
find_compose
if [ ${#compose[@]} -eq 0 ] && [ "${POMS_VALIDATE_INSTALL:-1}" != 0 ]; then
    step "installing docker-compose (Debian)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -qq --no-install-recommends docker-compose >/dev/null 2>&1 || {
        apt-get update -qq
        apt-get install -y -qq --no-install-recommends docker-compose >/dev/null
    }
    find_compose
fi
[ ${#compose[@]} -gt 0 ] || { echo "no docker compose / docker-compose" >&2; exit 1; }

if ! python3 -m kubernetes_validate --version >/dev/null 2>&1 && [ "${POMS_VALIDATE_INSTALL:-1}" != 0 ]; then
    step "installing kubernetes-validate ${KUBERNETES_VALIDATE_VERSION} (PyPI)"
    if ! python3 -m pip --version >/dev/null 2>&1; then
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends python3-pip >/dev/null
    fi
    # PIP_BREAK_SYSTEM_PACKAGES: in case python3 is Debian's own (PEP 668); harmless otherwise.
    PIP_BREAK_SYSTEM_PACKAGES=1 python3 -m pip install --quiet --disable-pip-version-check \
        --root-user-action=ignore "kubernetes-validate==${KUBERNETES_VALIDATE_VERSION}"
fi
kubernetes_validate=(python3 -m kubernetes_validate)

# --- 1. docker-compose.yml ------------------------------------------------------------------
step "docker-compose.yml: ${compose[*]} config ($("${compose[@]}" version --short 2>/dev/null || echo '?'))"
# The env file is git-ignored (it holds the token); stand in with the example if absent.
scratch=$(mktemp -d)
made_env=""
cleanup() {
    rm -rf "$scratch"
    [ -z "$made_env" ] || rm -f "$made_env"
}
trap cleanup EXIT
if [ ! -e deploy/poms.env ]; then
    cp deploy/poms.env.example deploy/poms.env
    made_env=deploy/poms.env
fi
"${compose[@]}" -f docker-compose.yml config --quiet
echo "services: $("${compose[@]}" -f docker-compose.yml config --services | tr '\n' ' ')"
echo "docker-compose.yml: valid"
# The host-networking override deploy/e2e.sh uses, merged onto it.
"${compose[@]}" -f docker-compose.yml -f docker-compose.hostnet.yml config --quiet
echo "docker-compose.yml + docker-compose.hostnet.yml: valid"

# --- 2. Kubernetes manifests ----------------------------------------------------------------
mapfile -t manifests < <(find deploy/k8s -maxdepth 1 -name '*.yaml' ! -name kustomization.yaml | sort)
for version in "${K8S_VERSIONS[@]}"; do
    step "deploy/k8s: kubernetes-validate --strict -k ${version} (${#manifests[@]} files)"
    "${kubernetes_validate[@]}" --strict -k "$version" "${manifests[@]}"
done
if command -v kubectl >/dev/null 2>&1; then
    step "deploy/k8s: kubectl kustomize, rendered output validated"
    rendered="$scratch/kustomized.yaml"
    kubectl kustomize deploy/k8s > "$rendered"
    "${kubernetes_validate[@]}" --strict "$rendered"
else
    step "deploy/k8s: kubectl not installed, kustomize rendering not checked (the Rust test deploy_flags checks the resource list)"
fi

# --- 3. the Dockerfile's dependency layer -----------------------------------------------------
step "deploy/Dockerfile: dependency layer from manifests + deploy/dummy-sources.sh"
workspace="$scratch/workspace"
mkdir -p "$workspace"
cp Cargo.toml Cargo.lock "$workspace/"
members=$(sed -n 's/^members *= *\[\(.*\)\].*/\1/p' Cargo.toml | tr -d '" ' | tr ',' ' ')
for member in $members; do
    grep -qx "COPY $member/Cargo.toml $member/Cargo.toml" deploy/Dockerfile ||
        { echo "deploy/Dockerfile does not copy $member/Cargo.toml" >&2; exit 1; }
    mkdir -p "$workspace/$member"
    cp "$member/Cargo.toml" "$workspace/$member/"
done
sh deploy/dummy-sources.sh "$workspace"
(cd "$workspace" && cargo metadata --locked --format-version 1 >/dev/null)
echo "dummy workspace ($members): cargo metadata --locked ok"

# --- 4. what the sources include from outside their crate is in the image's build -------------
step "deploy/Dockerfile: every file an include_str!/include_bytes! names is copied into the build"
python3 - <<'PY'
import fnmatch, os, re, sys

# Sources of the build stages' COPY lines (not COPY --from): files or whole folders.
copied = []
for line in open("deploy/Dockerfile"):
    fields = line.split()
    if len(fields) >= 3 and fields[0] == "COPY" and not fields[1].startswith("--"):
        copied += [os.path.normpath(f) for f in fields[1:-1]]
patterns = [l.strip() for l in open(".dockerignore") if l.strip() and not l.startswith("#")]

def ignored(path):
    # Docker's rules, as far as this file uses them: a pattern matches a path or one of its
    # parents; `*` stays within one path component; `**/` matches any number of them.
    parts = path.split("/")
    for n in range(1, len(parts) + 1):
        prefix = parts[:n]
        for pattern in patterns:
            pp = pattern.split("/")
            if pp[0] == "**":
                tail = pp[1:]
                if any(len(prefix[i:]) == len(tail) and all(fnmatch.fnmatchcase(a, b) for a, b in zip(prefix[i:], tail))
                       for i in range(len(prefix))):
                    return pattern
            elif len(pp) == len(prefix) and all(fnmatch.fnmatchcase(a, b) for a, b in zip(prefix, pp)):
                return pattern
    return None

include = re.compile(r'include_(?:str|bytes)!\(\s*"([^"]+)"\s*\)')
problems, count = [], 0
for crate in ("proto", "envs", "master", "worker"):
    for folder, _, files in os.walk(crate):
        for name in files:
            if not name.endswith(".rs"):
                continue
            source = os.path.join(folder, name)
            for target in include.findall(open(source, encoding="utf-8").read()):
                count += 1
                path = os.path.normpath(os.path.join(folder, target))
                if not any(path == c or path.startswith(c + "/") for c in copied):
                    problems.append(f"{source}: {target} ({path}) is not under any COPY of deploy/Dockerfile")
                elif ignored(path):
                    problems.append(f"{source}: {target} ({path}) is excluded by .dockerignore ({ignored(path)})")
for problem in problems:
    print(problem, file=sys.stderr)
if problems:
    sys.exit(1)
print(f"{count} included files, all copied into the build stage")
PY

step "deployment files: all checks passed"
