# syntax=docker/dockerfile:1
#
# One image, both roles: `poms-master` and `poms-worker` in /usr/local/bin.
#
#   docker build -f deploy/Dockerfile -t poms:latest .      (from the repository root)
#
# Stage 1 builds the dependencies against dummy sources of our crates, so that layer is
# cached until Cargo.toml/Cargo.lock change; stage 2 compiles the real sources; the runtime
# stage is debian:bookworm-slim with a non-root user.

ARG RUST_VERSION=1.95

FROM rust:${RUST_VERSION}-bookworm AS build
WORKDIR /src
ENV CARGO_TERM_COLOR=never

# --- dependency layer: manifests + dummy sources -------------------------------------
COPY Cargo.toml Cargo.lock ./
COPY proto/Cargo.toml proto/Cargo.toml
COPY envs/Cargo.toml envs/Cargo.toml
COPY manifold/Cargo.toml manifold/Cargo.toml
COPY master/Cargo.toml master/Cargo.toml
COPY worker/Cargo.toml worker/Cargo.toml
COPY tests/Cargo.toml tests/Cargo.toml
COPY deploy/dummy-sources.sh /usr/local/bin/poms-dummy-sources
RUN set -eux; \
    poms-dummy-sources; \
    cargo build --release --locked -p poms-master -p poms-worker; \
    rm -rf proto envs manifold master worker tests

# --- the real sources -----------------------------------------------------------------
COPY proto proto
COPY envs envs
COPY manifold manifold
COPY master master
COPY worker worker
COPY tests tests
# The presets `run --preset` embeds (include_str! in master/src/presets.rs).
COPY deploy/experiments deploy/experiments
# COPY keeps the build context's mtimes, which can be older than the dummy build above:
# touch our sources so cargo rebuilds our crates (and only them).
RUN set -eux; \
    find proto envs manifold master worker tests -type f -exec touch {} +; \
    cargo build --release --locked -p poms-master -p poms-worker; \
    mkdir -p /out; \
    cp target/release/poms-master target/release/poms-worker /out/; \
    /out/poms-master --version; /out/poms-worker --version

# --- runtime ---------------------------------------------------------------------------
FROM debian:bookworm-slim AS runtime
RUN set -eux; \
    apt-get update; \
    apt-get install -y --no-install-recommends ca-certificates; \
    rm -rf /var/lib/apt/lists/*; \
    groupadd --system --gid 10001 poms; \
    useradd --system --uid 10001 --gid poms --home-dir /home/poms --create-home \
        --shell /usr/sbin/nologin poms; \
    mkdir -p /results; chown poms:poms /results
COPY --from=build /out/poms-master /out/poms-worker /usr/local/bin/
USER 10001:10001
WORKDIR /home/poms
# `serve` writes each experiment's folder under /results (mount a volume there).
ENV POMS_RESULTS=/results
EXPOSE 50051
# Compose and Kubernetes give the full command (`poms-master serve ...` or `poms-worker ...`).
CMD ["poms-master", "--help"]
