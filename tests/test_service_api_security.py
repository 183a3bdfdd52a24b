"""The API's security (issue 10, "Security of the API"), each promise proven by a test that
fails when it is broken:

- mutating endpoints need the token (missing or wrong: 401, none configured: 403), compared
  by ``hmac.compare_digest``; the token never reaches a log, a stream or a response;
- uploads have a size limit, enforced before the body is read, and are written to a
  temporary folder, validated, then moved; a rejected one leaves nothing behind;
- no path in a request reaches outside the model directory (nor the static folder);
- the default bind is loopback, and another address logs a warning;
- no code runs from a model file (pickles in every upload slot);
- a swap of a corrupt, truncated, wrong-shape, NaN-producing or pickle-bearing file is
  refused with the reason while the old model keeps running and no cycle is missed
  (lockstep, on a recorded bus).

What tests/test_service_api.py and tests/test_service_model_swap.py already prove is named
where it applies, not proven again.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import ipaddress
import itertools
import json
import logging
import pickle
import secrets
from pathlib import Path

import httpx
import numpy as np
import onnx
import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from onnx import TensorProto

import service.api.app as app_module
import service.model_swap as model_swap
from hil.canbus.codec import Decoded
from hil.canbus.drive_frames import sensor_frames
from hil.canbus.factory import kernel_filters
from hil.canbus.replay import ReplayBus
from hil.clock import ManualClock
from service.api.app import create_app
from service.api.middleware import MULTIPART_SLACK_BYTES, UPLOAD_PATHS
from service.api.server import ApiServer
from service.config import DaemonConfig, load_config
from service.daemon import INPUT_MESSAGES, Daemon, model_version
from tests.onnx_models import FileMaker, card_for, constant_model, pickle_payload
from tests.test_service_api import TOKEN, Running
from tests.test_service_model_swap import BUNDLED_ONNX, CODEC, SIM_S, START_S
from tests.test_service_model_swap import runner as runner  # the bundled model (a fixture)

AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def api(tmp_path):
    """A real-time daemon on an idle virtual bus (no sensor traffic: cycles run, predictions
    stay invalid) and the API's test client with the token."""
    r = Running([], tmp_path)
    yield r
    r.close()


def files(graph: bytes, card: bytes | None = None) -> dict[str, tuple[str, bytes]]:
    return {"card": ("model.json", card_for(graph) if card is None else card),
            "onnx": ("model.onnx", graph)}


def mutating_routes(app) -> list[tuple[str, APIRoute]]:  # type: ignore[no-untyped-def]
    """Every (method, route) that is not a read, from the app's own table."""
    return sorted(((m, r) for r in app.routes if isinstance(r, APIRoute)
                   for m in r.methods if m not in ("GET", "HEAD", "OPTIONS")),
                  key=lambda mr: (mr[1].path, mr[0]))


def upload_routes(app) -> list[str]:  # type: ignore[no-untyped-def]
    """The routes that take a file."""
    return sorted(r.path for _, r in mutating_routes(app) if r.body_field is not None)


def stored(tmp_path: Path) -> list[str]:
    """Everything in the model store, temporaries included."""
    root = tmp_path / "models"
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []


def unchanged(r: Running, sha: str) -> None:
    """The model that ran before still runs, and nothing waits to replace it."""
    model = r.client.get("/model").json()
    assert model["active"]["sha256"] == sha and model["active"]["source"] == "start"
    assert model["pending"] is None and model["shadow"] is None and model["swaps"] == 0
    assert r.daemon.models.pending is None and r.daemon.shadow is None


def multipart(parts: list[tuple[str, bytes, bytes]]) -> tuple[bytes, str]:
    """A multipart body written byte by byte (filenames as given, NUL bytes included)."""
    boundary = secrets.token_hex(8).encode()
    body = b"".join(b"--" + boundary + b'\r\nContent-Disposition: form-data; name="' +
                    name.encode() + b'"; filename="' + filename + b'"\r\n'
                    b"Content-Type: application/octet-stream\r\n\r\n" + data + b"\r\n"
                    for name, filename, data in parts) + b"--" + boundary + b"--\r\n"
    return body, f"multipart/form-data; boundary={boundary.decode()}"


def asgi(app, method: str, path: str, headers: dict[str, str], chunks) -> tuple[int, bytes, int]:  # type: ignore[no-untyped-def]
    """Call the ASGI app directly (no client that normalises a path or reads a body ahead):
    the status, the body, and how many of ``chunks`` the app read."""
    chunks = iter(chunks)
    taken = 0
    done = False
    out: dict[str, object] = {"body": b""}

    async def receive():  # type: ignore[no-untyped-def]
        nonlocal taken, done
        if done:  # the client stays connected until the response is sent
            await asyncio.Event().wait()
        chunk = next(chunks, None)
        if chunk is None:
            done = True
            return {"type": "http.request", "body": b"", "more_body": False}
        taken += 1
        return {"type": "http.request", "body": chunk, "more_body": True}

    async def send(message):  # type: ignore[no-untyped-def]
        if message["type"] == "http.response.start":
            out["status"] = message["status"]
        elif message["type"] == "http.response.body":
            out["body"] = out["body"] + message.get("body", b"")  # type: ignore[operator]

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
             "method": method, "scheme": "http", "path": path,
             "raw_path": path.encode("latin-1", "backslashreplace"), "root_path": "",
             "query_string": b"", "server": ("127.0.0.1", 80), "client": ("127.0.0.1", 1),
             "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()]}
    asyncio.run(app(scope, receive, send))
    return int(out["status"]), out["body"], taken  # type: ignore[call-overload, return-value]


# ------------------------------------------------------------- 1. the token
# Also proven in tests/test_service_api.py: POST /model without and with a wrong token
# (test_model_upload_swap_and_rollback_with_the_token), POST /model and /model/rollback
# with no token configured (test_mutations_are_refused_without_a_configured_token).
KNOWN_MUTATIONS = {("POST", "/model"), ("POST", "/model/shadow"),
                   ("DELETE", "/model/shadow"), ("POST", "/model/promote"),
                   ("POST", "/model/rollback")}
WRONG = [None, "", "Bearer", "Bearer ", "Bearer nope", f"Bearer {TOKEN[:-1]}",
         f"Bearer {TOKEN}x", f"Bearer {TOKEN.upper()}", f"Basic {TOKEN}",
         f"Bearer {TOKEN} {TOKEN}", b"Bearer \xfc" + TOKEN.encode()]


def _send(client: TestClient, method: str, route: APIRoute, auth):  # type: ignore[no-untyped-def]
    """The request a client with the right token would send (an upload route gets a valid
    model), with ``auth`` as its Authorization header (None: none)."""
    headers = {} if auth is None else {"Authorization": auth}
    graph = constant_model(2.0)
    body = files(graph) if route.body_field is not None else None
    return client.request(method, route.path, headers=headers, files=body)


def test_every_mutating_route_refuses_a_missing_or_wrong_token(api, tmp_path):
    app = api.client.app
    routes = mutating_routes(app)
    assert {(m, r.path) for m, r in routes} >= KNOWN_MUTATIONS  # the enumeration works
    sha = api.daemon.models.active.sha256
    for method, route in routes:
        for auth in WRONG:
            resp = _send(api.client, method, route, auth)
            assert resp.status_code == 401, (method, route.path, auth, resp.text)
            assert resp.headers["www-authenticate"] == "Bearer"
            assert "missing or wrong bearer token" in resp.json()["detail"]
    unchanged(api, sha)  # none of them did anything
    assert api.daemon.models.rejected == 0 and stored(tmp_path) == []


@pytest.mark.parametrize("token", [None, ""])
def test_every_mutating_route_is_refused_with_no_token_configured(api, tmp_path, token):
    client = TestClient(create_app(api.daemon, token=token))
    sha = api.daemon.models.active.sha256
    for method, route in mutating_routes(client.app):
        for auth in (None, "Bearer ", f"Bearer {TOKEN}", "Bearer None"):
            resp = _send(client, method, route, auth)
            assert resp.status_code == 403, (method, route.path, auth, resp.text)
            assert "no API token is configured" in resp.json()["detail"]
    unchanged(api, sha)
    assert stored(tmp_path) == []


def test_the_token_is_compared_by_hmac_compare_digest(api, monkeypatch):
    """The spy sees every comparison, and its answer alone decides."""
    calls: list[tuple[bytes, bytes]] = []
    real = hmac.compare_digest
    verdict: list[bool | None] = [None]

    def spy(a, b):  # type: ignore[no-untyped-def]
        calls.append((a, b))
        return real(a, b) if verdict[0] is None else verdict[0]

    monkeypatch.setattr(hmac, "compare_digest", spy)
    client = api.client
    assert client.delete("/model/shadow", headers=AUTH).status_code == 202
    assert calls == [(TOKEN.encode(), TOKEN.encode())]
    assert client.delete("/model/shadow",
                         headers={"Authorization": "Bearer guess"}).status_code == 401
    assert calls[-1] == (b"guess", TOKEN.encode())
    verdict[0] = False  # the right token, but the comparison says no
    assert client.delete("/model/shadow", headers=AUTH).status_code == 401
    verdict[0] = True  # a wrong token, but the comparison says yes
    assert client.delete("/model/shadow",
                         headers={"Authorization": "Bearer guess"}).status_code == 202
    assert len(calls) == 4


# --------------------------------------------------- 2. the token in no log, no response
def test_the_token_never_reaches_a_log_the_output_or_a_response(api, capfd):
    """A real uvicorn, every logger at DEBUG with a handler of ours, stdout and stderr
    captured: requests with the right token and with wrong ones, each endpoint read, the
    daemon's summary; neither token string shows anywhere."""
    token = "tok-" + secrets.token_hex(16)
    wrong = "guess-" + secrets.token_hex(16)
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    server = ApiServer(api.daemon, "127.0.0.1", 0, token)  # uvicorn configures its logging
    keep = Keep(logging.DEBUG)
    loggers = [logging.getLogger(), *(logging.getLogger(name) for name in (
        "uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi", "hil", "hil.run",
        "fastapi", "starlette", "httpx", "httpcore", "asyncio"))]
    loggers += [lg for lg in list(logging.root.manager.loggerDict.values())
                if isinstance(lg, logging.Logger) and lg not in loggers]
    levels = {lg: lg.level for lg in loggers}
    for lg in loggers:
        lg.setLevel(logging.DEBUG)
        if lg is logging.getLogger() or not lg.propagate:
            lg.addHandler(keep)
    responses: list[httpx.Response] = []
    try:
        server.start()
        with httpx.Client(base_url=f"http://127.0.0.1:{server.bound_port}",
                          timeout=30) as http:
            def call(method: str, path: str, auth: str | None, **kw) -> httpx.Response:  # type: ignore[no-untyped-def]
                headers = {} if auth is None else {"Authorization": auth}
                resp = http.request(method, path, headers=headers, **kw)
                responses.append(resp)
                return resp

            graph, shadow, nan = constant_model(2.0), constant_model(0.5), \
                constant_model(float("nan"))
            for auth in (f"Bearer {wrong}", wrong, f"Bearer {token[:-1]}", None):
                assert call("POST", "/model", auth, files=files(graph)).status_code == 401
                assert call("POST", "/model/rollback", auth).status_code == 401
            right = f"Bearer {token}"
            assert call("POST", "/model", right, files=files(graph)).status_code == 202
            assert call("POST", "/model", right, files=files(nan)).status_code == 400
            assert call("POST", "/model", right).status_code == 422  # no files: echoes input
            assert call("POST", "/model/shadow", right,
                        files=files(shadow)).status_code == 202
            assert call("POST", "/model/promote", right).status_code == 409
            assert call("DELETE", "/model/shadow", right).status_code == 202
            assert call("POST", "/model/rollback", right).status_code == 202
            for path in ("/health", "/stats", "/model", "/metrics", "/latest",
                         "/openapi.json", "/"):
                assert call("GET", path, right).status_code in (200, 503), path
    finally:
        server.stop()
        for lg, level in levels.items():
            lg.setLevel(level)
            lg.removeHandler(keep)
    out, err = capfd.readouterr()
    logged = "\n".join(logging.Formatter("%(name)s %(message)s").format(r) for r in records)
    # The capture saw what it had to: uvicorn's start line and the daemon's swap line.
    assert "Uvicorn running on" in logged + err and "active" in logged
    text = [logged, out, err, api.daemon.summary(), api.daemon.status_line()]
    text += [resp.text + repr(dict(resp.headers)) for resp in responses]
    for secret in (token, wrong, token[:-1]):
        assert not [t for t in text if secret in t]


def test_the_json_summary_leaves_the_token_out():
    from service.daemon import open_runner
    from service.report import summary_dict

    config = DaemonConfig(interface="virtual", channel="security-summary",
                          api_token=TOKEN, status_every_s=0)
    daemon = Daemon(config, open_runner(config))
    assert TOKEN not in daemon.summary()
    assert TOKEN not in json.dumps(summary_dict(daemon))


# ------------------------------------------------------------- 3. the upload limit
# Also proven in tests/test_service_model_swap.py: the slot's own check ("too_big").
def test_an_upload_over_the_limit_is_a_413_naming_it_and_nothing_is_written(api, tmp_path):
    graph = constant_model(2.0)
    card = card_for(graph)
    exact = len(card) + len(graph)
    api.daemon.models.max_upload_bytes = exact - 1  # one byte short: the endpoint's check
    resp = api.client.post("/model", headers=AUTH, files=files(graph, card))
    assert resp.status_code == 413 and f"limit of {exact - 1} bytes" in resp.json()["detail"]
    big = bytes(4 * 1024 * 1024)  # far over: refused by its Content-Length, unread
    api.daemon.models.max_upload_bytes = 256 * 1024
    for path in UPLOAD_PATHS:
        resp = api.client.post(path, headers=AUTH, files=files(big))
        assert resp.status_code == 413, resp.text
        assert "limit of 262144 bytes" in resp.json()["detail"]
    unchanged(api, api.daemon.models.active.sha256)
    assert stored(tmp_path) == []
    api.daemon.models.max_upload_bytes = exact  # exactly at the limit: accepted
    assert api.client.post("/model", headers=AUTH, files=files(graph, card)).status_code == 202


@pytest.mark.parametrize("path", sorted(UPLOAD_PATHS))
def test_the_limit_is_enforced_before_the_body_is_read(api, tmp_path, path):
    """Driven as ASGI, chunk by chunk: with a Content-Length over the limit no chunk is
    read; without one (chunked) reading stops once the bytes pass the limit, so an endless
    body is neither buffered nor spooled."""
    limit = api.daemon.models.max_upload_bytes = 256 * 1024
    chunk = 64 * 1024
    head = (b'--b\r\nContent-Disposition: form-data; name="onnx"; filename="m.onnx"\r\n'
            b"Content-Type: application/octet-stream\r\n\r\n")
    endless = itertools.chain([head], itertools.repeat(bytes(chunk), 10_000))  # 640 MB
    headers = {**AUTH, "content-type": "multipart/form-data; boundary=b"}
    app = api.client.app
    status, body, taken = asgi(app, "POST", path, {**headers, "content-length": "654311424"},
                               endless)
    assert status == 413 and taken == 0 and b"limit of 262144 bytes" in body
    status, body, taken = asgi(app, "POST", path, headers, endless)
    assert status == 413 and b"limit of 262144 bytes" in body
    assert taken <= (limit + MULTIPART_SLACK_BYTES) // chunk + 2
    assert stored(tmp_path) == [] and api.daemon.models.pending is None


@pytest.mark.parametrize("path", sorted(UPLOAD_PATHS))
def test_an_upload_without_the_token_is_refused_before_its_body_is_read(api, tmp_path, path):
    """The token is checked before the body: a client without it gets its 401 (403 with no
    token configured) without the server reading, or spooling, a byte of the upload."""
    head = (b'--b\r\nContent-Disposition: form-data; name="onnx"; filename="m.onnx"\r\n'
            b"Content-Type: application/octet-stream\r\n\r\n")
    endless = itertools.chain([head], itertools.repeat(bytes(64 * 1024), 10_000))
    app = api.client.app
    for auth in ({}, {"Authorization": "Bearer guess"}):
        status, body, taken = asgi(app, "POST", path, {
            **auth, "content-type": "multipart/form-data; boundary=b"}, endless)
        assert status == 401 and taken == 0 and b"missing or wrong bearer token" in body
    assert stored(tmp_path) == []


def test_the_middleware_guards_every_upload_route(api):
    """A new upload route not in UPLOAD_PATHS would read its body unbounded."""
    assert upload_routes(api.client.app) == sorted(UPLOAD_PATHS)


# ------------------------------------ 4. a temporary folder, validated, then moved whole
# Also proven in tests/test_service_model_swap.py: every refusal leaves nothing in the store
# and no temporary (test_bad_uploads_are_refused_with_the_reason_and_the_old_model_stays),
# an accepted upload has exactly its two files (test_a_valid_upload_is_stored_...). The
# lockstep test below checks the store is empty after the refusals through the API.
@pytest.mark.parametrize("path", sorted(UPLOAD_PATHS))
def test_an_upload_is_validated_in_a_temporary_folder_then_moved_whole(
        api, tmp_path, monkeypatch, path):
    root = tmp_path / "models"
    seen: list[dict[str, object]] = []
    real = model_swap.validate_candidate

    def spy(card_path, active, **kw):  # type: ignore[no-untyped-def]
        seen.append({"card": card_path, "store": stored(tmp_path),
                     "files": sorted(p.name for p in card_path.parent.iterdir())})
        return real(card_path, active, **kw)

    monkeypatch.setattr(model_swap, "validate_candidate", spy)
    graph = constant_model(1.5)
    final = root / hashlib.sha256(graph).hexdigest()[:16]
    resp = api.client.post(path, headers=AUTH, files=files(graph))
    assert resp.status_code == 202, resp.text
    (during,) = seen
    tmp = during["card"].parent  # type: ignore[union-attr]
    # While it was checked: complete, in a hidden temporary beside the final name, which
    # did not exist yet (a rename in one folder: the final name appears whole at once).
    assert tmp.parent == root and tmp.name.startswith(".upload-") and tmp != final
    assert during["files"] == ["model.json", "model.onnx"]
    assert not [p for p in during["store"] if p.startswith(final.name)]  # type: ignore[union-attr]
    assert stored(tmp_path) == [final.name, f"{final.name}/model.json",
                                f"{final.name}/model.onnx"]
    assert not tmp.exists()
    answer = resp.json()
    assert Path((answer.get("accepted") or answer["shadow"])["card"]) == final / "model.json"
    # Refused in validation: the temporary goes, the accepted one stays as it was.
    nan = constant_model(float("nan"))
    assert api.client.post(path, headers=AUTH, files=files(nan)).status_code == 400
    assert len(seen) == 2 and not seen[1]["card"].parent.exists()  # type: ignore[union-attr]
    assert stored(tmp_path) == [final.name, f"{final.name}/model.json",
                                f"{final.name}/model.onnx"]


# --------------------------------------------------------- 5. no path leaves its folder
def test_the_request_supplied_names_are_the_ones_tested_here(api):
    """The only path parameter is /static/{name}, the only files are the two upload parts
    (their filenames, and the card's fields): the places the tests below try."""
    app = api.client.app
    with_path = {r.path for r in app.routes if isinstance(r, APIRoute)
                 and r.dependant.path_params}
    assert with_path == {"/static/{name}"}
    for route in (r for r in app.routes if isinstance(r, APIRoute) and r.path in UPLOAD_PATHS
                  and "POST" in r.methods):
        assert {p.name for p in route.dependant.body_params} == {"card", "onnx"}
        assert not route.dependant.query_params and not route.dependant.path_params


def _tree(tmp_path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(tmp_path)): p.read_bytes() for p in tmp_path.rglob("*")
            if p.is_file() and not p.is_relative_to(tmp_path / "models")}


TRAVERSALS = ["../decoy.onnx", "../../decoy.onnx", "sub/../../decoy.onnx", "..\\decoy.onnx",
              "/etc/passwd", "{abs}", "decoy.onnx\x00.json", "\x00", "..", "."]


def test_names_in_the_upload_never_reach_outside_the_store(api, tmp_path):
    """Each traversal as both parts' filenames (written raw, NUL bytes included) and as the
    card's onnx file, weights and a made-up path field: the upload is stored under our
    names, the graph read is the one uploaded (a decoy outside would fail its hash), and
    nothing outside the store is written or changed."""
    decoy = tmp_path / "decoy.onnx"
    decoy.write_bytes(b"not the graph")
    before = _tree(tmp_path)
    for k, name in enumerate(TRAVERSALS):
        name = name.replace("{abs}", str(decoy))
        graph = constant_model(1.0 + 0.01 * k)
        card = json.loads(card_for(graph))
        card["onnx"]["file"] = name
        card["onnx"]["path"] = name
        card["weights"] = name
        body, content_type = multipart([
            ("card", name.encode(), json.dumps(card).encode()),
            ("onnx", name.encode(), graph)])
        resp = api.client.post("/model", headers={**AUTH, "content-type": content_type},
                               content=body)
        assert resp.status_code == 202, (name, resp.text)
        model = resp.json()["accepted"]
        assert model["sha256"] == hashlib.sha256(graph).hexdigest()
        folder = tmp_path / "models" / model["sha256"][:16]
        assert Path(model["card"]) == folder / "model.json"
        assert sorted(p.name for p in folder.iterdir()) == ["model.json", "model.onnx"]
        assert json.loads((folder / "model.json").read_text())["onnx"]["file"] == "model.onnx"
        assert (folder / "model.onnx").read_bytes() == graph
    assert _tree(tmp_path) == before  # the decoy untouched, nothing new beside it
    assert all(len(p) == 16 or "/" in p for p in stored(tmp_path))


def test_a_card_hash_that_looks_like_a_path_is_refused(api, tmp_path):
    graph = constant_model(2.0)
    for sha in ("../../evil", str(tmp_path / "evil"), "a" * 63 + "\x00", ""):
        card = json.loads(card_for(graph))
        card["onnx"]["sha256"] = sha
        resp = api.client.post("/model", headers=AUTH,
                               files=files(graph, json.dumps(card).encode()))
        assert resp.status_code == 400 and "is not the card's" in resp.json()["detail"]
    assert stored(tmp_path) == [] and not (tmp_path / "evil").exists()


def _external(graph: bytes, location: str) -> bytes:
    """``graph`` with its constant's data moved to an external file at ``location``."""
    model = onnx.load_from_string(graph)
    (level,) = [t for t in model.graph.initializer if t.name == "level"]
    level.ClearField("raw_data")
    level.ClearField("float_data")
    level.data_location = TensorProto.EXTERNAL
    entry = level.external_data.add()
    entry.key, entry.value = "location", location
    return model.SerializeToString()


def test_external_data_in_the_graph_is_refused_wherever_it_points(api, tmp_path):
    """An ONNX graph can name files of its own (external data, opened by ONNX Runtime beside
    the model or anywhere): refused before ONNX Runtime sees it, whatever the path."""
    secret = tmp_path / "secret.bin"
    np.full((1, 12), 7.0, np.float32).tofile(secret)
    before = secret.read_bytes()
    sha = api.daemon.models.active.sha256
    for location in ("../../secret.bin", str(secret), "sub/../../../secret.bin",
                     "model.json", "secret.bin\x00x", "model.onnx"):
        graph = _external(constant_model(2.0), location)
        resp = api.client.post("/model", headers=AUTH, files=files(graph))
        assert resp.status_code == 400, (location, resp.text)
        assert "tensor data in other files" in resp.json()["detail"]
    unchanged(api, sha)
    assert stored(tmp_path) == [] and secret.read_bytes() == before


def test_static_names_never_leave_the_static_folder(api, tmp_path, monkeypatch):
    """Raw ASGI paths (no client normalising them), encoded ones, and a symlink inside the
    folder pointing out of it: all 404, never a file from outside, never a 500."""
    static = tmp_path / "static"
    static.mkdir()
    (static / "ok.js").write_text("ok")
    (tmp_path / "secret.txt").write_text("secret")
    (static / "leak.txt").symlink_to(tmp_path / "secret.txt")
    monkeypatch.setattr(app_module, "STATIC", static)
    app = create_app(api.daemon, token=TOKEN)
    assert asgi(app, "GET", "/static/ok.js", {}, [])[:2] == (200, b"ok")  # it serves
    for name in ("..", "../secret.txt", "..%2Fsecret.txt", "%2e%2e", "leak.txt",
                 "\x00", "ok.js\x00", "..\x00", "/etc/passwd", "a" * 300, "~", "."):
        status, body, _ = asgi(app, "GET", f"/static/{name}", {}, [])
        assert status == 404 and b"secret" not in body, (name, status)
    client = TestClient(app)
    for name in ("%2e%2e%2fsecret.txt", "..%2f..%2fpyproject.toml", "%00", "leak.txt"):
        resp = client.get(f"/static/{name}")
        assert resp.status_code == 404 and "secret" not in resp.text, name


# ------------------------------------------------------------------- 6. the bind
def test_the_default_bind_is_loopback():
    assert ipaddress.ip_address(DaemonConfig().api_host).is_loopback
    shipped = load_config(ROOT / "configs" / "daemon.toml")
    assert ipaddress.ip_address(shipped.api_host).is_loopback


@pytest.mark.parametrize("host, token, warned", [
    ("0.0.0.0", TOKEN, True), ("0.0.0.0", None, True), ("127.0.0.1", TOKEN, False)])
def test_binding_beyond_loopback_logs_a_warning(api, caplog, monkeypatch, host, token,
                                                 warned):
    monkeypatch.delenv("HIL_API_TOKEN", raising=False)
    server = ApiServer(api.daemon, host, 0, token)
    caplog.set_level(logging.INFO, logger="hil.run")
    server.start()
    try:
        (sock,) = [s for srv in server.server.servers for s in srv.sockets]
        assert sock.getsockname()[0] == host
        resp = httpx.get(f"http://127.0.0.1:{server.bound_port}/health", timeout=10)
        assert resp.status_code in (200, 503)
    finally:
        server.stop()
    warnings = [r.getMessage() for r in caplog.records
                if r.name == "hil.run" and r.levelno == logging.WARNING]
    if warned:
        assert len(warnings) == 1 and host in warnings[0] and "not loopback" in warnings[0]
        assert ("stay refused without a token" in warnings[0]) == (token is None)
    else:
        assert warnings == []
    assert not server.thread.is_alive()


# ----------------------------------------------------------- 7. no code from a file
# Also proven: tests/test_service_api.py::test_a_pickle_upload_is_refused_and_never_runs
# (POST /model, the graph slot, protocol 2) and tests/test_service_model_swap.py (the slot,
# and that the payload is real). Here: every upload route, both slots, every pickle kind.
def _payloads(tmp_path: Path) -> dict[str, tuple[bytes, str]]:
    """Pickles that create a file when loaded, and the reason a graph slot gives."""
    import torch

    out: dict[str, tuple[bytes, str]] = {}
    for protocol in (0, 2, 4, 5):
        out[f"pickle{protocol}"] = (pickle.dumps(FileMaker(str(tmp_path / "marker")),
                                                 protocol=protocol),
                                    "that is a pickle" if protocol >= 2 else "does not load")
    pt = tmp_path / "weights.pt"
    torch.save(FileMaker(str(tmp_path / "marker")), pt)
    out["torch_pt"] = (pt.read_bytes(), "that is a pickle")
    pt.unlink()
    return out


def test_the_payloads_are_real(tmp_path):
    """Each payload does create the file when loaded: the refusals below are of a threat."""
    import torch

    for name, (payload, _) in _payloads(tmp_path).items():
        marker = tmp_path / "marker"
        if name == "torch_pt":
            (tmp_path / "w.pt").write_bytes(payload)
            torch.load(tmp_path / "w.pt", weights_only=False)
        else:
            pickle.loads(payload)
        assert marker.exists(), name
        marker.unlink()


def test_no_pickle_runs_from_any_upload_slot(api, tmp_path):
    marker = tmp_path / "marker"
    sha = api.daemon.models.active.sha256
    graph = constant_model(2.0)
    tried = 0
    for path in upload_routes(api.client.app):
        for name, (payload, reason) in _payloads(tmp_path).items():
            for slot in ("onnx", "card"):
                body = files(payload) if slot == "onnx" else files(graph, card=payload)
                resp = api.client.post(path, headers=AUTH, files=body)
                want = reason if slot == "onnx" else "not JSON"
                assert resp.status_code == 400, (path, name, slot, resp.text)
                assert want in resp.json()["detail"], (path, name, slot, resp.text)
                assert not marker.exists(), (path, name, slot)
                tried += 1
    assert tried == 2 * 5 * 2
    unchanged(api, sha)
    assert api.daemon.models.rejected == tried and stored(tmp_path) == []


# ------------------------------------------- 8. bad swaps in lockstep: no cycle missed
class _PostAt(ReplayBus):
    """A recorded bus that calls each action once its clock passes the action's time (the
    API's requests, here inline on the cycle's thread so the run is deterministic)."""

    def __init__(self, frames, clock, actions, **kw) -> None:  # type: ignore[no-untyped-def]
        super().__init__(frames, clock, **kw)
        self.actions = list(actions)  # (at_s, action), in time order
        self.fired_at: list[float] = []

    def recv(self, timeout=None):  # type: ignore[no-untyped-def]
        while self.actions and self.clock.now() >= self.actions[0][0]:
            self.fired_at.append(self.clock.now())
            self.actions.pop(0)[1]()
        return super().recv(timeout)


def _bad_files(tmp_path: Path) -> dict[str, tuple[bytes, str]]:
    truncated = BUNDLED_ONNX[: len(BUNDLED_ONNX) // 2]
    corrupt = bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8))
    return {"corrupt": (corrupt, "does not load"),
            "truncated": (truncated, "does not load"),
            "wrong_shape": (constant_model(1.0, n_columns=16), "input maps are"),
            "nan": (constant_model(float("nan")), "non-finite"),
            "inf": (constant_model(float("inf")), "non-finite"),
            "pickle": (pickle_payload(str(tmp_path / "marker")), "that is a pickle")}


@pytest.mark.slow
def test_bad_swaps_are_refused_while_the_old_model_runs_and_no_cycle_is_missed(
        runner, tmp_path):
    from hil.sim.run import simulate
    from hil.sim.scenario import load_scenario

    record = simulate(load_scenario("track_b").with_overrides(
        speed_kmh=60, total_mass_kg=5500, duration_s=SIM_S))
    frames = list(sensor_frames(record, CODEC, start_s=START_S))
    clock = ManualClock(START_S - 0.005)
    cfg = DaemonConfig(interface="virtual", duration_s=SIM_S, status_every_s=0)
    holder: dict[str, object] = {}
    answers: list[tuple[str, str, int, str, str]] = []
    bad = _bad_files(tmp_path)

    def post(path: str, name: str):  # type: ignore[no-untyped-def]
        def action() -> None:
            client: TestClient = holder["client"]  # type: ignore[assignment]
            resp = client.post(path, headers=AUTH, files=files(bad[name][0]))
            active = client.get("/model").json()["active"]["sha256"]
            answers.append((path, name, resp.status_code, resp.json()["detail"], active))
        return action

    jobs = [("/model", name) for name in bad] + [("/model/shadow", "pickle"),
                                                  ("/model/shadow", "nan")]
    # After the first full window: valid predictions on both sides of every refusal.
    actions = [(START_S + 2.5 + 0.1 * k, post(*job)) for k, job in enumerate(jobs)]
    bus = _PostAt(frames, clock, actions,
                  can_filters=kernel_filters(CODEC.contract, INPUT_MESSAGES))
    daemon = Daemon(cfg, runner, open_bus=lambda: bus, clock=clock, wall=clock.now)
    daemon.models.store_dir = tmp_path / "models"
    holder["client"] = TestClient(create_app(daemon, token=TOKEN))
    start_sha = daemon.models.active.sha256
    assert daemon.run() == 0
    assert len(answers) == len(jobs) and not bus.actions
    for path, name, status, detail, active in answers:
        assert status == 400 and bad[name][1] in detail, (path, name, status, detail)
        assert active == start_sha, (path, name)  # the old model, in /model, each time
    assert daemon.models.swaps == 0 and daemon.swap_log == [] and daemon.shadow is None
    assert daemon.models.rejected == len(jobs) and daemon.runner is runner
    assert daemon.keeper.missed_total == 0  # no deadline missed
    assert stored(tmp_path) == [] and not (tmp_path / "marker").exists()
    # Every cycle sent its frames (and the final one), the alive counter stepping by one,
    # all with the old model's version, valid across the refusals.
    cycles = daemon.predictor.counters.cycles
    assert cycles >= round(SIM_S / cfg.cycle_s)  # the whole grid ran
    status = [d for d in map(CODEC.decode, bus.sent)
              if isinstance(d, Decoded) and d.name == "PredStatus"]
    heave = [d for d in map(CODEC.decode, bus.sent)
             if isinstance(d, Decoded) and d.name == "PredHeave"]
    assert len(status) == len(heave) == cycles + 1
    assert all((b.counter - a.counter) % 16 == 1 for a, b in itertools.pairwise(status))
    assert {int(s.values["ModelVersion"]) for s in status[:-1]} == {model_version(runner)}
    sent_s = [m.timestamp for m in bus.sent if m.arbitration_id == 0x203]
    around = [k for k, t in enumerate(sent_s[:-1]) if bus.fired_at[0] - 0.05 <= t
              <= bus.fired_at[-1] + 0.05]
    assert around and all(status[k].values["PredValid"] == 1 for k in around)
