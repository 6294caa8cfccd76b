# Host networking for docker-compose.yml, for one machine; deploy/e2e.sh brings it up.
#
# Every container shares the host's network namespace, so the master listens on the host's
# loopback (127.0.0.1:${POMS_PORT}, default 50051) and workers and clients dial it there: the
# gRPC traffic never leaves 127.0.0.1 and no bridge network (172.x addresses) carries it.
#
# The base file's published port (`ports:`) is void under host networking, and Debian's
# docker-compose 1.29 refuses the pair ("host" network_mode is incompatible with
# port_bindings) while an override can only add to a list; so render both files and drop it,
# as deploy/e2e.sh does:
#
#   docker-compose -f docker-compose.yml -f docker-compose.hostnet.yml config \
#       | awk 'skip && (/^    - / || /^     /) {next} {skip=0} /^    ports:$/ {skip=1; next} {print}' \
#       > /tmp/poms-hostnet.yml          # holds the env file's token: keep it private
#   docker-compose -p poms -f /tmp/poms-hostnet.yml up -d --scale worker=3
#
# Clients: `docker run --rm --network host --env-file deploy/poms.env poms:latest poms-master
# submit --master http://127.0.0.1:50051 ...` (docker-compose 1.29's `run master` links the
# one-off container to the running master, which the engine refuses on host networking).
# All workers carry the host's hostname, so their default names (HOSTNAME-PID) repeat in the
# master's log; the master tells them apart by their streams.

services:
  master:
    network_mode: host
    command: ["poms-master", "serve", "--listen", "127.0.0.1:${POMS_PORT:-50051}", "--results", "/results"]
    healthcheck:
      test: ["CMD", "poms-master", "health", "--master", "http://127.0.0.1:${POMS_PORT:-50051}"]

  worker:
    network_mode: host
    command: ["poms-worker", "--master", "http://127.0.0.1:${POMS_PORT:-50051}"]
