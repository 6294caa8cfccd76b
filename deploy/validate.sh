#!/usr/bin/env bash
# Offline checks of the deployment files (no container engine or cluster needed):
#   1. docker-compose.yml: `docker compose config` (or Debian's `docker-compose config`);
#   2. deploy/k8s/*.yaml: kubernetes-validate --strict against the schemas it bundles, for
#      the oldest and the newest Kubernetes we claim (native gRPC probes are GA in 1.27);
#      and the `kubectl kustomize` rendering too, when kubectl is installed;
#   3. deploy/Dockerfile's dependency layer: the dummy sources deploy/dummy-sources.sh
#      makes from the manifests alone satisfy `cargo metadata --locked`.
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

step "deployment files: all checks passed"
