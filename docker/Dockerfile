# The runtime nodes in one torch-free image (the entry point is `hil`): the daemon
# (hil run), the damper ECU (hil ecu), hil replay, hil record and hil dbc.
#   docker build --network host -f docker/Dockerfile -t pigcnn-hil .
#   where no image registry or no PyPI is reachable: scripts/docker_base.sh first (a Debian
#   base made from Debian's archive, and a wheelhouse in docker/wheels), then
#   docker build --network host --build-arg BASE=pigcnn-hil-base:bookworm -f docker/Dockerfile -t pigcnn-hil .
#   one node:      docker run --rm --network host pigcnn-hil run --iface vcan0
#   the whole loop on the host's vcan0:  docker compose -f docker/compose.yaml up
# SocketCAN interfaces belong to the host's network namespace: create vcan0 on the host
# (docs/docker.md) and run with the host's network.
ARG BASE=python:3.11-slim-bookworm

FROM ${BASE} AS build
# A wheelhouse in docker/wheels (scripts/docker_base.sh makes one; only its README is in
# git) is installed from alone, with no index; without one pip takes PyPI.
COPY docker/wheels/ /wheels/
WORKDIR /src
COPY pyproject.toml README.md ./
COPY dbc ./dbc
COPY hil ./hil
COPY service ./service
COPY sim_ecu ./sim_ecu
COPY docker/runtime_check.py /tmp/
# Only the runtime dependencies (no extras: no torch, no matplotlib, no asammdf), and no
# byte code at install: the runtime commands are imported and run once below instead, which
# compiles what they import and nothing else (some 60 MB less than compiling every module).
# Left out as well: pip, the libraries' own test suites, ONNX Runtime's model tools and its
# C library (for programs that link its C API; its Python module has the runtime built in):
# docker/runtime_check.py then runs the bundled model on what is left.
WORKDIR /tmp
RUN set -eu; \
    set --; \
    if ls /wheels/*.whl >/dev/null 2>&1; then set -- --no-index; fi; \
    python3 -m venv /opt/hil; \
    /opt/hil/bin/pip install --no-cache-dir --no-compile --disable-pip-version-check \
        "$@" --find-links /wheels /src; \
    /opt/hil/bin/pip uninstall -y -q pip setuptools; \
    site="$(/opt/hil/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"; \
    find "$site/numpy" "$site/scipy" "$site/pywt" -type d -name tests -prune -exec rm -rf {} +; \
    rm -rf "$site/onnx/backend/test" "$site/onnxruntime/transformers" \
        "$site/onnxruntime/quantization" "$site/onnxruntime/tools" \
        "$site"/onnxruntime/capi/libonnxruntime.so*; \
    /opt/hil/bin/python /tmp/runtime_check.py; \
    /opt/hil/bin/hil dbc >/dev/null; \
    /opt/hil/bin/hil run --interface virtual --no-api --duration 1s --quiet >/dev/null; \
    /opt/hil/bin/hil ecu --interface virtual --duration 1s --quiet >/dev/null

FROM ${BASE}
# can-utils (candump/cansend) for looking at a SocketCAN bus from inside the container; the
# debootstrap base has them already. Not pinned: Debian stable's point releases only carry
# security and bug fixes.
# hadolint ignore=DL3008
RUN if ! command -v candump >/dev/null; then \
      apt-get update \
      && apt-get install -y --no-install-recommends can-utils iproute2 \
      && rm -rf /var/lib/apt/lists/*; \
    fi \
 && useradd --uid 10001 --create-home --shell /usr/sbin/nologin hil \
 && mkdir -p /data/runs /data/traces \
 && chown -R 10001:10001 /data
COPY --from=build /opt/hil /opt/hil
COPY configs /opt/hil/configs
ENV PATH=/opt/hil/bin:$PATH

USER 10001
WORKDIR /data
EXPOSE 8080
# The daemon's readiness (bus open, inputs fresh, model loaded, cycle on time): /health
# answers 503 while any check fails. It asks port HIL_API_PORT (default 8080): set it to
# the daemon's --api-port. Containers without the API (ECU, replay) turn it off.
HEALTHCHECK --interval=5s --timeout=3s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:%s/health' % os.environ.get('HIL_API_PORT', '8080'), timeout=2).status != 200)"]
ENTRYPOINT ["hil"]
CMD ["run"]
