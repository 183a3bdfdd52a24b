# The daemon, the damper ECU and the replay tool in one image (the entry point is `hil`).
#   docker build -f docker/Dockerfile -t pigcnn-hil .
#   whole loop on the host's vcan0:  docker compose -f docker/compose.yaml up
#   one part:                        docker run --rm --network host pigcnn-hil run --iface vcan0
#   the whole demo, no CAN at all:   docker run --rm --network host pigcnn-hil demo
# SocketCAN interfaces belong to the host's network namespace: create vcan0 on the host
# (docs/docker.md) and run with the host's network.
FROM python:3.11-slim-bookworm

# can-utils: candump/cansend for looking at the bus from inside the container.
# Not pinned: Debian stable's point releases only carry security and bug fixes.
# hadolint ignore=DL3008
RUN apt-get update \
 && apt-get install -y --no-install-recommends can-utils iproute2 \
 && rm -rf /var/lib/apt/lists/*

# torch is pinned in pyproject.toml; take the CPU build from PyTorch's CPU wheel index
# instead of the default multi-GB CUDA build. ONNX Runtime's PyPI wheel is CPU-only.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
WORKDIR /opt/hil
COPY pyproject.toml README.md ./
COPY hil ./hil
COPY dbc ./dbc
COPY service ./service
COPY sim_ecu ./sim_ecu
COPY configs ./configs
RUN pip install --no-cache-dir torch==2.13.0 --index-url "$TORCH_INDEX" \
 && pip install --no-cache-dir . \
 && useradd --uid 10001 --create-home --shell /usr/sbin/nologin hil \
 && mkdir -p /data/runs /data/traces \
 && chown -R 10001:10001 /data

USER 10001
WORKDIR /data
EXPOSE 8080
# The daemon's readiness (bus open, inputs fresh, model loaded, cycle on time): /health
# answers 503 while any check fails. Containers without the API (ECU, replay) turn it off.
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8080/health', timeout=2).status != 200)"]
ENTRYPOINT ["hil"]
CMD ["demo"]
