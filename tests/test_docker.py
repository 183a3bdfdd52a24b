"""docker/: Docker cannot run on our machines, so the image and the compose file are checked
statically: the Dockerfile passes hadolint, what it copies exists, and every command the
compose file runs is one ``hil`` accepts."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hil.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
COMPOSE = ROOT / "docker" / "compose.yaml"


def _hadolint() -> str:
    exe = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    if not Path(exe).exists():
        pytest.fail("hadolint is missing: it is a dev dependency (pip install -e .[dev])")
    return exe


def test_the_dockerfile_passes_hadolint():
    out = subprocess.run([_hadolint(), "--no-color", "--failure-threshold", "info",
                          str(DOCKERFILE)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_hadolint_does_flag_a_bad_dockerfile(tmp_path):
    bad = tmp_path / "Dockerfile"
    bad.write_text("FROM python:latest\nRUN apt-get install curl\nUSER root\n")
    out = subprocess.run([_hadolint(), "--no-color", str(bad)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode != 0 and "DL3007" in out.stdout  # the linter really runs


def test_the_image_copies_what_exists_runs_as_a_user_and_checks_health():
    text = DOCKERFILE.read_text()
    for src in re.findall(r"^COPY (.+) \S+$", text, flags=re.M):
        for name in src.split():
            assert (ROOT / name).exists(), f"COPY {name}: not in the repository"
    assert re.search(r"^USER 10001$", text, flags=re.M)  # numeric, not root
    assert "HEALTHCHECK" in text and "127.0.0.1:8080/health" in text
    pinned = re.search(r'"torch==([\d.]+)"', (ROOT / "pyproject.toml").read_text())
    assert pinned and f"torch=={pinned.group(1)}" in text  # the CPU build of the same torch
    assert re.search(r"^FROM python:3\.11-slim", text, flags=re.M)


def test_the_compose_file_runs_commands_hil_accepts_on_the_host_network():
    compose = yaml.safe_load(COMPOSE.read_text())
    services = compose["services"]
    assert set(services) == {"daemon", "ecu", "replay"}
    parser = build_parser()
    for name, svc in services.items():
        assert svc["network_mode"] == "host", name  # SocketCAN is in the host's namespace
        assert svc["build"]["dockerfile"] == "docker/Dockerfile"
        assert (COMPOSE.parent / svc["build"]["context"] / "docker" / "Dockerfile").exists()
        args = parser.parse_args(svc["command"])  # a stale flag exits here
        assert args.command == svc["command"][0]
        assert "vcan0" in svc["command"], name
    daemon = services["daemon"]
    port = daemon["command"][daemon["command"].index("--api-port") + 1]
    assert port == "8080"  # the image's HEALTHCHECK asks this port
    assert "healthcheck" not in daemon  # the image's own
    for name in ("ecu", "replay"):
        assert services[name]["healthcheck"] == {"disable": True}  # no API there
    assert "HIL_API_TOKEN" in daemon["environment"]
