"""The API's OpenAPI document against its routes: every operation documents its success
response (a JSON schema with properties, or the media type it really sends), has a unique
snake_case operationId, and every ``$ref`` resolves; and the response models carry the
views' payloads unchanged (no key dropped, none added)."""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from pydantic import BaseModel

from hil.clock import ManualClock
from hil.jsonsafe import json_safe
from service.api import schemas, views
from service.api.app import create_app
from service.api.metrics import CONTENT_TYPE
from service.api.routes.models import get_model
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner
from tests.cli_run import run_cli
from tests.onnx_models import card_for, constant_model

JSON = "application/json"
SNAKE = re.compile(r"[a-z]+(_[a-z0-9]+)+")
#: The routes that answer something other than JSON, and the media type each declares.
NOT_JSON = {"/metrics": CONTENT_TYPE, "/stream": "text/event-stream", "/": "text/html",
            "/static/{name}": "text/javascript"}


def resolve(document: dict[str, Any], ref: str) -> dict[str, Any] | None:
    node: Any = document
    for part in ref.removeprefix("#/").split("/"):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def refs(node: Any) -> list[str]:
    if isinstance(node, dict):
        found = [node["$ref"]] if isinstance(node.get("$ref"), str) else []
        return found + [r for v in node.values() for r in refs(v)]
    if isinstance(node, list):
        return [r for v in node for r in refs(v)]
    return []


def schema_problems(document: dict[str, Any]) -> list[str]:
    """What the document leaves undocumented: per operation, a success response without a
    description, a JSON one whose schema has no properties (inline or behind a $ref to a
    component), a non-JSON one without a media type and schema; an operationId missing,
    repeated or not snake_case (verb_noun); a $ref that resolves to nothing."""
    problems: list[str] = []
    seen: dict[str, str] = {}
    for path, operations in document["paths"].items():
        for method, op in operations.items():
            where = f"{method.upper()} {path}"
            op_id = op.get("operationId")
            if not isinstance(op_id, str) or not SNAKE.fullmatch(op_id):
                problems.append(f"{where}: operationId {op_id!r} is not snake_case verb_noun")
            elif op_id in seen:
                problems.append(f"{where}: operationId {op_id!r} also names {seen[op_id]}")
            else:
                seen[op_id] = where
            success = {code: r for code, r in op.get("responses", {}).items()
                       if code.startswith("2")}
            if not success:
                problems.append(f"{where}: no success response")
            for code, response in success.items():
                if not response.get("description"):
                    problems.append(f"{where} {code}: no description")
                content = response.get("content") or {}
                if not content:
                    problems.append(f"{where} {code}: no media type")
                for media, entry in content.items():
                    schema = entry.get("schema") or {}
                    if media == JSON:
                        target = resolve(document, schema["$ref"]) if "$ref" in schema \
                            else schema
                        if not (target or {}).get("properties"):
                            problems.append(f"{where} {code}: a JSON schema without "
                                            f"properties: {schema}")
                    elif not (schema or entry.get("itemSchema")):
                        problems.append(f"{where} {code}: {media} without a schema")
    problems += [f"$ref {ref} resolves to nothing" for ref in sorted(set(refs(document)))
                 if resolve(document, ref) is None]
    return problems


def unchanged(model: type[BaseModel], payload: dict[str, Any]) -> bool:
    """Whether the response model passes ``payload`` through as it is (the JSON the route
    answered before it had one)."""
    return model.model_validate(payload).model_dump(mode="json", exclude_unset=True) == payload


@pytest.fixture(scope="module")
def app() -> FastAPI:
    config = DaemonConfig(interface="virtual", channel="api-routes", status_every_s=0)
    return create_app(Daemon(config, open_runner(config)), token="t")


def test_every_operation_documents_its_success_response_and_a_unique_id(app):
    document = TestClient(app).get("/openapi.json").json()
    assert schema_problems(document) == []
    operations = {(m.upper(), p): op for p, ops in document["paths"].items()
                  for m, op in ops.items()}
    # Every route the app serves is in the document (the dashboard and its files too).
    served = {(m, r.path) for r in app.routes if isinstance(r, APIRoute) for m in r.methods}
    assert served == set(operations)
    assert len(operations) == 13
    for path, media in NOT_JSON.items():
        content = operations[("GET", path)]["responses"]["200"]["content"]
        assert media in content and JSON not in content, path
    # Each JSON route validates its answer against its model (what the schema shows).
    for route in (r for r in app.routes if isinstance(r, APIRoute)):
        if route.path not in NOT_JSON:
            assert route.response_model is not None, route.path
            assert route.response_model.model_json_schema()["properties"], route.path
    # A stream event is a Latest, and the token routes name the bearer scheme.
    stream = operations[("GET", "/stream")]["responses"]["200"]["content"]
    item = stream["text/event-stream"]["itemSchema"]["properties"]["data"]
    assert item["contentSchema"] == {"$ref": "#/components/schemas/Latest"}
    assert document["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    secured = {key for key, op in operations.items() if op.get("security")}
    assert secured == {("POST", "/model"), ("POST", "/model/rollback"),
                       ("POST", "/model/shadow"), ("DELETE", "/model/shadow"),
                       ("POST", "/model/promote")}


def test_the_check_finds_what_is_missing():
    """A route without a response model, a JSON answer with no properties, a repeated or
    camelCase operationId, a non-JSON route without its media type, a dangling $ref: each
    is reported."""
    bare = FastAPI()

    @bare.get("/a", operation_id="getA")
    def a() -> dict[str, Any]:
        return {}

    @bare.get("/b", operation_id="get_b")
    def b() -> dict[str, Any]:
        return {}

    @bare.get("/c", operation_id="get_b", response_model=schemas.Problem)
    def c() -> dict[str, Any]:
        return {"detail": ""}

    with pytest.warns(UserWarning, match="Duplicate Operation ID get_b"):
        document = bare.openapi()
    document["paths"]["/d"] = {"get": {"operationId": "get_d", "responses": {"200": {
        "description": "text", "content": {"text/plain": {}}}}}}
    document["paths"]["/e"] = {"get": {"operationId": "get_e", "responses": {"200": {
        "description": "x", "content": {JSON: {"schema": {"$ref": "#/components/x"}}}}}}}
    found = "\n".join(schema_problems(document))
    assert "GET /a: operationId 'getA'" in found
    assert "GET /a 200: a JSON schema without properties" in found
    assert "GET /b 200: a JSON schema without properties" in found
    assert "GET /c: operationId 'get_b' also names GET /b" in found
    assert "GET /c 200" not in found  # its model has properties
    assert "GET /d 200: text/plain without a schema" in found
    assert "$ref #/components/x resolves to nothing" in found


def test_the_declared_media_types_are_the_ones_sent(app):
    client = TestClient(app)
    for path, declared in (("/metrics", CONTENT_TYPE), ("/", "text/html"),
                           ("/static/dashboard.js", "text/javascript"),
                           ("/static/dashboard.css", "text/css")):
        resp = client.get(path)
        assert resp.status_code == 200, path
        sent = resp.headers["content-type"]
        assert sent.split(";")[0] == declared.split(";")[0], (path, sent)
    document = client.get("/openapi.json").json()
    static = document["paths"]["/static/{name}"]["get"]["responses"]["200"]["content"]
    assert {"text/javascript", "text/css", "text/html", "text/plain"} <= set(static)


def test_the_response_models_pass_the_views_payloads_through_unchanged(tmp_path):
    """Against a daemon in lockstep (cycles on a manual clock, no sensors): before its first
    cycle, after a few (histogram bins, a cycle in /latest), and with a previous, a waiting
    and a shadow model in /model."""
    config = DaemonConfig(interface="virtual", channel="api-routes-lockstep",
                          status_every_s=0)
    clock = ManualClock(100.0)
    daemon = Daemon(config, open_runner(config), clock=clock, model_dir=tmp_path / "models")
    assert unchanged(schemas.Health, views.health(daemon)[1])
    assert unchanged(schemas.Latest, json_safe(views.latest(daemon)))
    assert "end_to_end_p99_ms" not in views.latest(daemon)  # the optional key, absent
    daemon.start()
    try:
        slot = daemon.models
        slot.install_upload(card_for(constant_model(1.0)), constant_model(1.0))
        for _ in range(3):
            clock.advance(config.cycle_s)
            daemon.cycle()
        shadow = constant_model(0.5)
        daemon.set_shadow(slot.prepare_upload(card_for(shadow), shadow, source="shadow"))
        clock.advance(config.cycle_s)
        daemon.cycle()
        waiting = constant_model(0.25)
        slot.request(slot.prepare_upload(card_for(waiting), waiting))
        model = get_model(daemon)
        assert all(model[k] is not None for k in ("previous", "pending", "shadow"))
        assert unchanged(schemas.ModelState, model)
        assert unchanged(schemas.Health, views.health(daemon)[1])
        latest = json_safe(views.latest(daemon))
        assert latest["t_s"] is not None and "end_to_end_p99_ms" in latest
        assert unchanged(schemas.Latest, latest)
        for histograms in (True, False):
            stats = json_safe(views.stats(daemon, histograms=histograms))
            assert stats["online_score_shadow"] is not None
            assert ("histogram" in stats["latency_since_start"]["feature"]) == histograms
            assert unchanged(schemas.Stats, stats)
        # The check can fail: a key the views add without a field is dropped by a fixed
        # model (and kept by an open one).
        assert not unchanged(schemas.Stats, {**stats, "new_count": 1})
        assert unchanged(schemas.OnlineScore, {**stats["online_score"], "new_count": 1})
    finally:
        daemon.finish()


def test_the_daemon_gets_its_upload_settings_when_it_is_built(capsys, tmp_path, monkeypatch):
    """hil run builds the daemon with the config's store, limit and count (not set on it
    afterwards, and whether the API is on or not); a daemon built without a store keeps
    uploads in a temporary folder, under the config's limits."""
    built: list[Daemon] = []
    monkeypatch.setattr(Daemon, "run", lambda self, stop=None: built.append(self) or 0)
    config = tmp_path / "daemon.toml"
    config.write_text(f'[daemon]\napi_model_dir = "{tmp_path / "store"}"\n'
                      "api_max_upload_mb = 1.5\napi_keep_models = 3\napi_port = 0\n")
    rc, _, err = run_cli(capsys, "run", "--config", str(config), "--interface", "virtual",
                         "--iface", "api-routes-cli", "--quiet")
    assert rc == 0, err
    (daemon,) = built
    slot = daemon.models
    assert (slot.store_dir, slot.max_upload_bytes, slot.keep_uploads) == (
        tmp_path / "store", int(1.5 * 1024 * 1024), 3)
    plain = Daemon(DaemonConfig(interface="virtual", channel="api-routes-plain",
                                api_max_upload_mb=2.0, api_keep_models=0),
                   open_runner(DaemonConfig()))
    assert (plain.models.store_dir, plain.models.max_upload_bytes,
            plain.models.keep_uploads) == (None, 2 * 1024 * 1024, 0)
