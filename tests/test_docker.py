"""docker/, read: the Dockerfile passes hadolint, what it copies exists, it installs no torch,
and every command the compose file runs (with its defaults) is one ``hil`` accepts.
tests/test_docker_run.py builds the image and runs its containers."""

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
    ignored = (ROOT / ".dockerignore").read_text().splitlines()
    for src in re.findall(r"^COPY (?!--from)(.+) \S+$", text, flags=re.M):
        for name in src.split():
            assert (ROOT / name).exists(), f"COPY {name}: not in the repository"
            # the build context is an allow-list: what is copied must be let in
            assert any(line.lstrip("!").rstrip("/") == name.rstrip("/") or
                       name.startswith(line.lstrip("!").rstrip("/") + "/")
                       for line in ignored if line.startswith("!")), f"{name}: .dockerignore"
    assert re.search(r"^USER 10001$", text, flags=re.M)  # numeric, not root
    assert "HEALTHCHECK" in text and "127.0.0.1:%s/health" in text and "HIL_API_PORT" in text
    assert re.search(r"^ARG BASE=python:3\.11-slim-bookworm$", text, flags=re.M)
    assert text.count("FROM ${BASE}") == 2  # the build stage and the runtime stage
    assert not re.search(r"^[^#]*(torch|\[train|\[mf4)", text, flags=re.M)  # no extras
    assert "--find-links /wheels /src;" in text  # the package alone: no [extras]


def _with_defaults(argv: list[str]) -> list[str]:
    """A compose command with each ``${VAR:-default}`` as its default."""
    return [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", a) for a in argv]


def test_the_compose_file_runs_commands_hil_accepts_on_the_host_network():
    compose = yaml.safe_load(COMPOSE.read_text())
    services = compose["services"]
    assert set(services) == {"daemon", "ecu", "replay"}
    parser = build_parser()
    for name, svc in services.items():
        assert svc["network_mode"] == "host", name  # SocketCAN is in the host's namespace
        assert svc["build"]["dockerfile"] == "docker/Dockerfile"
        assert (COMPOSE.parent / svc["build"]["context"] / "docker" / "Dockerfile").exists()
        command = _with_defaults(svc["command"])
        args = parser.parse_args(command)  # a stale flag exits here
        assert args.command == command[0]
        assert "vcan0" in command and "socketcan" in command, name
    daemon = services["daemon"]
    port = daemon["command"][daemon["command"].index("--api-port") + 1]
    # the image's HEALTHCHECK asks HIL_API_PORT: the same as the daemon's port
    assert port == daemon["environment"]["HIL_API_PORT"] == "${HIL_API_PORT:-8080}"
    assert "healthcheck" not in daemon  # the image's own
    for name in ("ecu", "replay"):
        assert services[name]["healthcheck"] == {"disable": True}  # no API there
    assert "HIL_API_TOKEN" in daemon["environment"]
