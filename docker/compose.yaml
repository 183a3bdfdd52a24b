# The HIL loop against the host's vcan0: the predictor daemon, the damper ECU, and a
# recorded drive replayed as the sensors. Create vcan0 on the host first (docs/docker.md),
# convert a drive into ./traces (e.g. hil convert pvs "data/PVS 9" --out traces/pvs9.blf),
# build the image (docker/Dockerfile), then:
#   HIL_API_TOKEN=... docker compose -f docker/compose.yaml up
# Dashboard and API: http://127.0.0.1:8080/ on the host (host network). The bus, the API
# port and the drive come from the environment, defaults in brackets: HIL_INTERFACE
# (socketcan), HIL_CHANNEL (vcan0), HIL_API_PORT (8080), HIL_TRACES (../traces, beside
# this folder), HIL_TRACE (pvs9.blf). The suite brings it up on python-can's host-local
# udp_multicast bus: HIL_INTERFACE=udp_multicast HIL_CHANNEL=239.74.1.2.

x-hil: &hil
  image: pigcnn-hil
  build:
    context: ..
    dockerfile: docker/Dockerfile
  # SocketCAN devices live in the host's network namespace.
  network_mode: host
  restart: unless-stopped
  init: true

services:
  daemon:
    <<: *hil
    command: ["run", "--interface", "${HIL_INTERFACE:-socketcan}",
              "--iface", "${HIL_CHANNEL:-vcan0}", "--api-port", "${HIL_API_PORT:-8080}"]
    environment:
      # Model uploads and rollbacks are refused unless a token is set.
      HIL_API_TOKEN: ${HIL_API_TOKEN:-}
      # The port the image's health check asks.
      HIL_API_PORT: ${HIL_API_PORT:-8080}
    volumes:
      - models:/data/runs/models

  ecu:
    <<: *hil
    command: ["ecu", "--interface", "${HIL_INTERFACE:-socketcan}",
              "--iface", "${HIL_CHANNEL:-vcan0}", "--mode", "preview"]
    healthcheck:
      disable: true
    depends_on:
      daemon:
        condition: service_started

  replay:
    <<: *hil
    command: ["replay", "/data/traces/${HIL_TRACE:-pvs9.blf}",
              "--interface", "${HIL_INTERFACE:-socketcan}", "--iface", "${HIL_CHANNEL:-vcan0}",
              "--loop", "--inputs-only"]
    healthcheck:
      disable: true
    restart: "no"
    volumes:
      - ${HIL_TRACES:-../traces}:/data/traces:ro
    depends_on:
      # Started, not healthy: the daemon is ready only once these inputs arrive.
      daemon:
        condition: service_started

volumes:
  models:
