# The HIL loop against the host's vcan0: the predictor daemon, the damper ECU, and a
# recorded drive replayed as the sensors. Create vcan0 on the host first (docs/docker.md),
# convert a drive into ./traces (e.g. hil convert pvs "data/PVS 9" --out traces/pvs9.blf),
# then:  HIL_API_TOKEN=... docker compose -f docker/compose.yaml up
# Dashboard and API: http://127.0.0.1:8080/ on the host (host network).
name: pigcnn-hil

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
    command: ["run", "--iface", "vcan0", "--api-port", "8080"]
    environment:
      # Model uploads and rollbacks are refused unless a token is set.
      HIL_API_TOKEN: ${HIL_API_TOKEN:-}
    volumes:
      - models:/data/runs/models

  ecu:
    <<: *hil
    command: ["ecu", "--iface", "vcan0", "--mode", "preview"]
    healthcheck:
      disable: true
    depends_on:
      daemon:
        condition: service_started

  replay:
    <<: *hil
    command: ["replay", "/data/traces/pvs9.blf", "--iface", "vcan0", "--loop",
              "--inputs-only"]
    healthcheck:
      disable: true
    restart: "no"
    volumes:
      - ../traces:/data/traces:ro
    depends_on:
      # Started, not healthy: the daemon is ready only once these inputs arrive.
      daemon:
        condition: service_started

volumes:
  models:
