#!/usr/bin/env bash
# The container deployment end to end, on one machine with a Docker engine:
#
#   1. local base images: `debian:bookworm-slim` and `rust:${RUST_VERSION}-bookworm` (the
#      names deploy/Dockerfile's FROM lines use), made with debootstrap when absent (no
#      registry of images is needed: the Rust one carries this machine's toolchain, both the
#      host's CA bundle); skipped when the tags exist;
#   2. the image `poms:latest` from deploy/Dockerfile, unchanged (classic builder);
#   3. docker-compose.yml with docker-compose.hostnet.yml: 1 master and 3 workers, all on the
#      host's network, so every gRPC byte stays on 127.0.0.1;
#   4. an experiment submitted from a client container, the workers scaled to 5 while it
#      runs, one worker container stopped, the experiment watched to `done`;
#   5. its results folder copied out and compared byte for byte with the embedded run
#      (`poms-master run` in the same image) of the same spec; then `docker-compose down -v`.
#
# Every wait is bounded; a step that overruns stops the script with its name and limit.
# Settings (environment): POMS_E2E_EVALS (20000), POMS_E2E_SEED (1), POMS_PORT (50051),
# POMS_E2E_OUT (a new folder under /tmp), POMS_E2E_NO_CACHE=1 (build without the layer
# cache), POMS_E2E_BUILD=0 (use the poms:latest there is), POMS_E2E_KEEP=1 (leave the
# compose project up), POMS_E2E_INSTALL=0 (install nothing: by default Debian's docker.io,
# docker-compose and debootstrap are installed when missing, and dockerd is started when no
# engine answers and we are root).
# Docs: docs/deployment.md, "The image and the topology, for real".
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

EVALS=${POMS_E2E_EVALS:-20000}
SEED=${POMS_E2E_SEED:-1}
export POMS_PORT=${POMS_PORT:-50051}
PROJECT=poms-e2e
IMAGE=poms:latest
SUITE=bookworm
MIRROR=http://deb.debian.org/debian
OUT=${POMS_E2E_OUT:-$(mktemp -d /tmp/poms-e2e.XXXXXX)}
mkdir -p "$OUT"

START=$(date +%s)
now() { date +%s; }
say() { printf '[e2e %4ss] %s\n' "$(( $(now) - START ))" "$*"; }
die() { printf '[e2e %4ss] FAILED: %s\n' "$(( $(now) - START ))" "$*" >&2; exit 1; }
# bounded SECONDS WHAT COMMAND...: runs COMMAND, fails the script if it overruns or fails.
bounded() {
    local limit=$1 what=$2 rc=0
    shift 2
    timeout --kill-after=10 "$limit" "$@" || rc=$?
    [ "$rc" -ne 124 ] && [ "$rc" -ne 137 ] || die "$what: no answer within ${limit} s"
    [ "$rc" -eq 0 ] || die "$what: exit code $rc"
}
# bounded_log SECONDS WHAT LOG COMMAND...: the same with COMMAND's output in LOG (its tail
# shown on failure).
bounded_log() {
    local limit=$1 what=$2 log=$3 rc=0
    shift 3
    timeout --kill-after=10 "$limit" "$@" > "$log" 2>&1 || rc=$?
    [ "$rc" -eq 0 ] || tail -20 "$log" >&2
    [ "$rc" -ne 124 ] && [ "$rc" -ne 137 ] || die "$what: no answer within ${limit} s (log: $log)"
    [ "$rc" -eq 0 ] || die "$what: exit code $rc (log: $log)"
}
# wait_for SECONDS WHAT COMMAND...: polls COMMAND every second until it succeeds.
wait_for() {
    local limit=$1 what=$2 deadline
    shift 2
    deadline=$(( $(now) + limit ))
    until "$@" >/dev/null 2>&1; do
        [ "$(now)" -lt "$deadline" ] || die "$what: not within ${limit} s"
        sleep 1
    done
}

# --- 0. tools and the engine ---------------------------------------------------------------
install_missing() {
    local missing=()
    command -v dockerd >/dev/null 2>&1 || missing+=(docker.io)
    command -v debootstrap >/dev/null 2>&1 || missing+=(debootstrap)
    if ! docker compose version >/dev/null 2>&1 && ! command -v docker-compose >/dev/null 2>&1; then
        missing+=(docker-compose)
    fi
    [ ${#missing[@]} -gt 0 ] || return 0
    [ "${POMS_E2E_INSTALL:-1}" != 0 ] || die "missing: ${missing[*]} (POMS_E2E_INSTALL=0)"
    say "installing ${missing[*]} (Debian)"
    export DEBIAN_FRONTEND=noninteractive
    bounded 900 "apt-get install ${missing[*]}" sh -c \
        "apt-get install -y -qq ${missing[*]} >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq ${missing[*]} >/dev/null; }"
}
install_missing

if ! docker info >/dev/null 2>&1; then
    [ "${POMS_E2E_INSTALL:-1}" != 0 ] && [ "$(id -u)" = 0 ] && command -v dockerd >/dev/null ||
        die "no Docker engine answers (start dockerd, or run as root to have this script start it)"
    say "starting dockerd (log: $OUT/dockerd.log)"
    nohup dockerd > "$OUT/dockerd.log" 2>&1 &
    wait_for 60 "dockerd answering docker info" docker info
fi
if docker compose version >/dev/null 2>&1; then
    compose_cmd=(docker compose)
else
    compose_cmd=(docker-compose)
fi
say "engine $(docker version --format '{{.Server.Version}}'), ${compose_cmd[*]} $("${compose_cmd[@]}" version --short 2>/dev/null || echo '?'), results in $OUT"

compose=()
rendered=""
base_dir=""
made_env=""
watch_pid=""
cleanup() {
    local rc=$?
    if [ ${#compose[@]} -eq 0 ]; then
        :
    elif [ "${POMS_E2E_KEEP:-0}" = 1 ]; then
        say "POMS_E2E_KEEP=1: compose project $PROJECT left up"
    else
        timeout 120 "${compose[@]}" down -v --remove-orphans >/dev/null 2>&1 || true
    fi
    docker rm -f "$PROJECT-embedded" >/dev/null 2>&1 || true
    [ -z "$made_env" ] || rm -f "$made_env"
    [ -z "$rendered" ] || rm -f "$rendered"
    [ -z "$base_dir" ] || rm -rf "$base_dir"
    [ -z "$watch_pid" ] || kill "$watch_pid" 2>/dev/null || true
    exit "$rc"
}
trap cleanup EXIT

# The env file is git-ignored (it holds the token): make one with a random token if absent.
if [ ! -e deploy/poms.env ]; then
    token=$(od -An -N32 -tx1 /dev/urandom | tr -d ' \n')
    sed "s/^POMS_TOKEN=.*/POMS_TOKEN=$token/" deploy/poms.env.example > deploy/poms.env
    made_env=deploy/poms.env
fi

# docker-compose.yml with docker-compose.hostnet.yml, rendered by `config`, less the master's
# `ports:`: under host networking a published port is void, and docker-compose 1.29 refuses
# the pair outright ("host" network_mode is incompatible with port_bindings), while an
# override can add to a list but not remove from it. The rendering holds the env file's
# token, so it is private to this run and removed at the end.
rendered=$OUT/compose.rendered.yml
(
    umask 077
    "${compose_cmd[@]}" -p "$PROJECT" -f docker-compose.yml -f docker-compose.hostnet.yml config \
        > "$rendered.full" || die "docker-compose config on docker-compose.yml + docker-compose.hostnet.yml"
    awk 'skip && (/^    - / || /^     /) { next } { skip = 0 } /^    ports:$/ { skip = 1; next } { print }' \
        "$rendered.full" > "$rendered"
    rm -f "$rendered.full"
)
[ "$(grep -c '^    network_mode: host$' "$rendered")" = 2 ] && ! grep -q '^    ports:' "$rendered" ||
    die "the rendered compose file ($rendered) is not two services on host networking without ports"
compose=("${compose_cmd[@]}" -p "$PROJECT" -f "$rendered")


if (exec 3<>"/dev/tcp/127.0.0.1/$POMS_PORT") 2>/dev/null; then
    die "127.0.0.1:$POMS_PORT is already in use (set POMS_PORT to a free port)"
fi

# --- 1. local base images --------------------------------------------------------------------
RUST_VERSION=$(sed -n 's/^ARG RUST_VERSION=//p' deploy/Dockerfile)
RUST_BASE=rust:${RUST_VERSION}-${SUITE}
DEBIAN_BASE=debian:${SUITE}-slim
grep -q "^FROM rust:\${RUST_VERSION}-${SUITE} " deploy/Dockerfile &&
    grep -q "^FROM ${DEBIAN_BASE} " deploy/Dockerfile ||
    die "deploy/Dockerfile's FROM lines are not rust:\${RUST_VERSION}-${SUITE} and ${DEBIAN_BASE}"

# make_base TAG [PACKAGES]: a minbase bookworm tree (plus PACKAGES), the host's CA bundle.
make_base() {
    local tag=$1 include=${2:-} dir t0
    if docker image inspect "$tag" >/dev/null 2>&1; then
        say "base $tag: present, skipped"
        return
    fi
    t0=$(now)
    dir=$(mktemp -d /var/tmp/poms-base.XXXXXX)
    base_dir=$dir
    bounded_log 1200 "debootstrap for $tag" "$OUT/debootstrap-${tag//[:\/]/_}.log" \
        debootstrap --variant=minbase ${include:+--include=$include} "$SUITE" "$dir" "$MIRROR"
    mkdir -p "$dir/etc/ssl/certs"
    cp /etc/ssl/certs/ca-certificates.crt "$dir/etc/ssl/certs/ca-certificates.crt"
    rm -rf "$dir"/var/cache/apt/archives/*.deb "$dir"/var/lib/apt/lists/*
    local changes=(--change 'CMD ["bash"]')
    if [ "$tag" = "$DEBIAN_BASE" ]; then
        # What makes the official image "slim": no docs (copyrights kept), man pages or
        # translations, now or from later installs, and apt keeping no caches in the layer.
        find "$dir/usr/share/doc" -mindepth 1 ! -type d ! -name copyright -delete
        rm -rf "$dir"/usr/share/man/* "$dir"/usr/share/locale/* "$dir"/usr/share/info/*
        cat > "$dir/etc/dpkg/dpkg.cfg.d/docker-slim" <<'CFG'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/locale/*
path-exclude /usr/share/info/*
CFG
        cat > "$dir/etc/apt/apt.conf.d/docker-clean" <<'CFG'
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
APT::Update::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb /var/cache/apt/*.bin || true"; };
Dir::Cache::pkgcache "";
Dir::Cache::srcpkgcache "";
Acquire::Languages "none";
Acquire::GzipIndexes "true";
CFG
        rm -f "$dir"/var/cache/apt/*.bin
    fi
    if [ "$tag" = "$RUST_BASE" ]; then
        # This machine's toolchain (rustc, cargo, std), without its docs and sources.
        local sysroot
        sysroot=$(rustc --print sysroot)
        local version
        version=$(rustc --version | awk '{print $2}')
        case "$version" in "$RUST_VERSION" | "$RUST_VERSION".*) ;; *)
            die "the host's rustc is $version, deploy/Dockerfile wants $RUST_VERSION" ;;
        esac
        mkdir -p "$dir/usr/local/rust" "$dir/usr/local/cargo/bin"
        cp -a "$sysroot/bin" "$sysroot/lib" "$dir/usr/local/rust/"
        [ ! -d "$sysroot/libexec" ] || cp -a "$sysroot/libexec" "$dir/usr/local/rust/"
        rm -rf "$dir/usr/local/rust/lib/rustlib/src" "$dir/usr/local/rust/lib/rustlib/rustc-src"
        changes+=(--change 'ENV CARGO_HOME=/usr/local/cargo'
            --change 'ENV PATH=/usr/local/cargo/bin:/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin')
    fi
    tar -C "$dir" -c . | bounded 600 "docker import $tag" docker import "${changes[@]}" - "$tag" >/dev/null
    rm -rf "$dir"
    base_dir=""
    say "base $tag: made in $(( $(now) - t0 )) s ($(docker image inspect -f '{{.Size}}' "$tag" | awk '{printf "%.0f MB", $1/1e6}'))"
}
make_base "$DEBIAN_BASE"
make_base "$RUST_BASE" gcc,libc6-dev
bounded 60 "the Rust base's cargo" docker run --rm --network none "$RUST_BASE" cargo --version > "$OUT/base-cargo.txt"
say "base $RUST_BASE: $(cat "$OUT/base-cargo.txt")"

# --- 2. the image ------------------------------------------------------------------------------
t0=$(now)
if [ "${POMS_E2E_BUILD:-1}" = 0 ]; then
    docker image inspect "$IMAGE" >/dev/null 2>&1 || die "POMS_E2E_BUILD=0 but no image $IMAGE"
    say "POMS_E2E_BUILD=0: using the existing $IMAGE"
    : > "$OUT/build.log"
else
    say "building $IMAGE from deploy/Dockerfile (log: $OUT/build.log)"
    # --force-rm: a failed step leaves no stopped container behind.
    build_flags=(--network host --force-rm -f deploy/Dockerfile -t "$IMAGE")
    [ "${POMS_E2E_NO_CACHE:-0}" != 1 ] || build_flags+=(--no-cache)
    bounded_log 5400 "docker build" "$OUT/build.log" env DOCKER_BUILDKIT=0 docker build "${build_flags[@]}" .
fi
BUILD_SECONDS=$(( $(now) - t0 ))
IMAGE_MB=$(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.1f", $1/1e6}')
say "image $IMAGE: ${IMAGE_MB} MB, built in ${BUILD_SECONDS} s ($(grep -c 'Using cache' "$OUT/build.log" || true) cached steps)"
bounded 30 "the image's binaries" docker run --rm --network none "$IMAGE" sh -c \
    'poms-master --version && poms-worker --version' > "$OUT/versions.txt"
say "binaries: $(tr '\n' ' ' < "$OUT/versions.txt")"

# --- 3. one master, 3 workers ------------------------------------------------------------------
t_e2e=$(now)
bounded_log 300 "docker-compose up (master healthy, 3 workers)" "$OUT/compose-up.log" \
    "${compose[@]}" up -d --no-build --scale worker=3
master_id=$("${compose[@]}" ps -q master)
[ -n "$master_id" ] || die "no master container"
master_healthy() { [ "$(docker inspect -f '{{.State.Health.Status}}' "$master_id")" = healthy ]; }
wait_for 120 "master healthy" master_healthy
workers() { "${compose[@]}" ps -q worker; }
# connected N: N running worker containers, each of which has logged its connection.
connected() {
    local n=0 c
    for c in $(workers); do
        [ "$(docker inspect -f '{{.State.Running}}' "$c")" = true ] || continue
        # grep -c reads to the end: with pipefail, grep -q's early exit would fail docker logs.
        [ "$(docker logs "$c" 2>&1 | grep -c 'connected to')" -gt 0 ] && n=$((n + 1))
    done
    [ "$n" -ge "$1" ]
}
wait_for 120 "3 workers connected" connected 3
say "up: master healthy, $(workers | wc -l) workers connected"

# --- 4. an experiment from a client container ---------------------------------------------------
URL=http://127.0.0.1:$POMS_PORT
# A client is a one-off container of the image, with the env file (so the token) and the
# host's network. Not `docker-compose run master ...`: docker-compose 1.29 links a one-off
# container to its service's running ones, and the engine refuses links on host networking.
client=(docker run --rm --network host --env-file deploy/poms.env "$IMAGE" poms-master)
SPEC=(--env striker2d --algo mape-iso --evals "$EVALS" --seed "$SEED")
id=$(bounded 120 "submit" "${client[@]}" submit --master "$URL" "${SPEC[@]}" 2> "$OUT/submit.err" | tail -1) || true
[ -n "$id" ] || die "submit printed no experiment id ($(cat "$OUT/submit.err"))"
say "submitted $id (${SPEC[*]}) from a client container"
timeout 1800 "${client[@]}" watch --master "$URL" "$id" > "$OUT/watch.log" 2>&1 &
watch_pid=$!

status() { timeout 60 "${client[@]}" status --master "$URL" "$id" 2>/dev/null | tail -1; }
evaluations() { status | sed -n 's/.* · \([0-9]*\)\/[0-9]* evals .*/\1/p'; }
state() { status | awk '{print $2}'; }
started() { [ "$(evaluations)" -gt 0 ] 2>/dev/null; }
wait_for 300 "the experiment's first evaluations" started

# --- 5. scale to 5 while it runs, stop one ----------------------------------------------------------
line=$(status) || true
bounded_log 300 "scale to 5 workers" "$OUT/compose-scale.log" \
    "${compose[@]}" up -d --no-build --no-recreate --scale worker=5
wait_for 120 "5 workers connected" connected 5
say "scaled to 5 workers at: ${line#* }"
running_before_stop=$(state) || true
victim=$(workers | sed -n 1p)
line=$(status) || true
bounded 60 "docker stop (one worker)" docker stop -t 30 "$victim" >/dev/null
say "stopped worker $(docker inspect -f '{{.Name}}' "$victim" | tr -d /) (exit code $(docker inspect -f '{{.State.ExitCode}}' "$victim")) at: ${line#* }"
left() { docker logs "$master_id" 2>&1 | grep 'worker left' | tail -1; }
noticed() { [ -n "$(left)" ]; }
wait_for 60 "the master noticing the stopped worker" noticed
say "master log: $(left | sed -e 's/\x1b\[[0-9;]*m//g' -e 's/^.*\(worker left\)/\1/')"
[ "$running_before_stop" = running ] ||
    die "the experiment was already $running_before_stop when the worker was stopped: raise POMS_E2E_EVALS"
connected 4 || die "fewer than 4 workers still connected"

# --- 6. done -----------------------------------------------------------------------------------------
rc=0
wait "$watch_pid" || rc=$?
watch_pid=""
[ "$rc" -ne 124 ] || die "watch: the experiment did not end within 1800 s"
final=$(status) || true
[ "$rc" -eq 0 ] && [ "$(state || true)" = done ] || die "the experiment did not end done (watch exit $rc): $final"
E2E_SECONDS=$(( $(now) - t_e2e ))
say "done: ${final#* }"

# --- 7. results out, embedded run, byte for byte -----------------------------------------------------
rm -rf "$OUT/compose" "$OUT/embedded"
bounded 120 "docker cp of the results" docker cp "$master_id:/results/$id" "$OUT/compose"
t0=$(now)
docker rm -f "$PROJECT-embedded" >/dev/null 2>&1 || true
bounded_log 1800 "the embedded run" "$OUT/embedded.log" docker run --name "$PROJECT-embedded" \
    --network none "$IMAGE" poms-master run "${SPEC[@]}" --out /home/poms/embedded
bounded 120 "docker cp of the embedded run" docker cp "$PROJECT-embedded:/home/poms/embedded" "$OUT/embedded"
docker rm -f "$PROJECT-embedded" >/dev/null
say "embedded run (poms-master run in $IMAGE): $(( $(now) - t0 )) s; $(grep -o 'done: .*' "$OUT/embedded.log" | tail -1)"

same=1
# The files docs/formats.md calls a pure function of the spec (tests/src/lib.rs RUN_FILES).
for file in spec.toml coverage.csv archive.csv archive_params.f32; do
    [ -s "$OUT/compose/$file" ] || { say "  $file: missing or empty in the compose run"; same=0; continue; }
    if cmp -s "$OUT/compose/$file" "$OUT/embedded/$file"; then
        say "  $file: identical ($(stat -c %s "$OUT/compose/$file") bytes, sha256 $(sha256sum "$OUT/compose/$file" | cut -c1-16))"
    else
        say "  $file: DIFFERS"
        same=0
    fi
done
leftovers=$(cd "$OUT/compose" && ls -A | grep -v -x -E 'spec.toml|coverage.csv|archive.csv|archive_params.f32|log.mcap|\.lock' || true)
[ -z "$leftovers" ] || { say "  unexpected files in the compose results: $leftovers"; same=0; }
[ "$same" = 1 ] || die "the compose run and the embedded run differ (folders: $OUT/compose, $OUT/embedded)"
# log.mcap records wall-clock times, so it is no pure function of the spec: instead, replay
# must rebuild the run's files from it byte for byte and re-run 5 logged elites exactly.
bounded_log 600 "replay of the compose run's log.mcap" "$OUT/replay.log" docker run --rm --network none \
    -v "$OUT/compose:/run:ro" "$IMAGE" poms-master replay /run/log.mcap --out /tmp/replay --verify-cells 5
grep -q '^verdict: replay reproduces the run' "$OUT/replay.log" ||
    die "replay of the compose run's log: $(tail -1 "$OUT/replay.log")"
say "  log.mcap ($(stat -c %s "$OUT/compose/log.mcap") bytes, holds wall-clock times): $(tail -1 "$OUT/replay.log"), 5 elites re-run bit-identical"

# --- 8. down ----------------------------------------------------------------------------------------
if [ "${POMS_E2E_KEEP:-0}" != 1 ]; then
    bounded_log 120 "docker-compose down" "$OUT/compose-down.log" "${compose[@]}" down -v --remove-orphans
    say "docker-compose down -v: project $PROJECT removed"
fi
say "PASSED: image ${IMAGE_MB} MB, build ${BUILD_SECONDS} s, compose up to done ${E2E_SECONDS} s, whole script $(( $(now) - START )) s; results byte-identical to the embedded run"
