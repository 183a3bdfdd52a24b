# hil in a container: `docker build -f docker/Dockerfile -t pigcnn-hil .`
#   demo on the in-process bus:  docker run --rm pigcnn-hil demo
#   on the host's vcan0:         docker run --rm --network host pigcnn-hil demo --iface vcan0
# (SocketCAN interfaces belong to the host's network namespace; create vcan0 on the host.)
FROM python:3.11-slim-bookworm

RUN apt-get update \
 && apt-get install -y --no-install-recommends can-utils iproute2 \
 && rm -rf /var/lib/apt/lists/*

# torch is pinned in pyproject.toml; take the CPU build from PyTorch's CPU wheel index
# instead of the default multi-GB CUDA build.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
RUN pip install --no-cache-dir torch==2.13.0 --index-url "$TORCH_INDEX"

WORKDIR /opt/hil
COPY pyproject.toml README.md ./
COPY hil ./hil
COPY dbc ./dbc
COPY service ./service
COPY sim_ecu ./sim_ecu
RUN pip install --no-cache-dir .

RUN useradd --create-home hil
USER hil
ENTRYPOINT ["hil"]
CMD ["demo"]
