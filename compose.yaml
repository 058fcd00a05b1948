# nats-server, one egonorm server publishing to it, and two relays serving its clients
# (docs/operations.md, "Relays"). Every service runs the image of the Dockerfile beside this
# file and has a health check (the image's HEALTHCHECK reads EGONORM_PORT; nats-server's
# monitoring /healthz for nats).
#
#   EGONORM_TOKEN="$(openssl rand -hex 16)" docker compose up --build
#
# Viewers connect to a relay (ws://HOST:8766/ws?token=..., or :8767); the server's own port
# 8765 serves the viewer too. The server replays the demo clip (configs/default.toml);
# point it at a live source by mounting another configuration.
x-egonorm: &egonorm
  image: egonorm
  environment: &env
    EGONORM_TOKEN: ${EGONORM_TOKEN:?set EGONORM_TOKEN to at least 16 characters}
  restart: unless-stopped

services:
  nats:
    <<: *egonorm
    build: .
    environment: {}
    command: ["nats-server", "-a", "0.0.0.0", "-p", "4222", "-m", "8222"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8222/healthz', timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 5s

  server:
    <<: *egonorm
    environment:
      <<: *env
      EGONORM_PORT: "8765"
      EGONORM_NATS: nats://nats:4222
    command: ["egonorm", "serve", "--config", "/app/configs/default.toml"]
    ports: ["8765:8765"]
    depends_on:
      nats: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ['EGONORM_PORT'], timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s

  relay1:
    <<: *egonorm
    environment:
      <<: *env
      EGONORM_PORT: "8766"
    command: ["egonorm", "relay", "--nats", "nats://nats:4222"]
    ports: ["8766:8766"]
    depends_on:
      nats: {condition: service_healthy}
    healthcheck: &relay_health
      test: ["CMD", "python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:%s/healthz' % os.environ['EGONORM_PORT'], timeout=4)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 20s

  relay2:
    <<: *egonorm
    environment:
      <<: *env
      EGONORM_PORT: "8767"
    command: ["egonorm", "relay", "--nats", "nats://nats:4222"]
    ports: ["8767:8767"]
    depends_on:
      nats: {condition: service_healthy}
    healthcheck: *relay_health
