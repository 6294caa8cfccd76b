# One master and any number of workers:
#
#   cp deploy/poms.env.example deploy/poms.env     # then put a real token in it
#   docker compose up --build --scale worker=4
#
# Workers dial in to the master at http://master:50051; the master keeps every
# experiment's results folder on the named volume `results` (mounted at /results).
# See README.md, "Distributed: docker-compose and Kubernetes".

services:
  master:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: poms:latest
    command: ["poms-master", "serve", "--listen", "0.0.0.0:50051", "--results", "/results"]
    env_file: deploy/poms.env
    ports:
      - "50051:50051"
    volumes:
      - results:/results
    healthcheck:
      test: ["CMD", "poms-master", "health", "--master", "http://127.0.0.1:50051"]
      interval: 5s
      timeout: 5s
      retries: 6
      start_period: 5s
    restart: unless-stopped

  worker:
    build:
      context: .
      dockerfile: deploy/Dockerfile
    image: poms:latest
    command: ["poms-worker", "--master", "http://master:50051"]
    env_file: deploy/poms.env
    depends_on:
      master:
        condition: service_healthy
    restart: unless-stopped

volumes:
  results:
