"""Schemathesis against the API's own OpenAPI schema: generated requests to every endpoint
(but the endless /stream), with and without the token, and no response is a 5xx (but
/health's documented 503, "not ready").

Schemathesis' pytest integration (``from_fixture``) does not run under pytest 9, so the
operations' Hypothesis strategies are driven here directly."""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from service.api.app import create_app
from service.config import DaemonConfig
from service.daemon import Daemon, open_runner

TOKEN = "schema-token"


@pytest.fixture(scope="module")
def api_schema(tmp_path_factory):
    config = DaemonConfig(interface="virtual", channel="api-schema", status_every_s=0)
    daemon = Daemon(config, open_runner(config))  # not started: every view must cope
    daemon.models.store_dir = tmp_path_factory.mktemp("models")
    schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(daemon, token=TOKEN))
    return schema.exclude(path="/stream")


def _operations(schema) -> list:  # type: ignore[no-untyped-def]
    return [result.ok() for result in schema.get_all_operations()]


@pytest.mark.slow
@pytest.mark.parametrize("with_token", [False, True])
def test_no_generated_request_gets_a_server_error(api_schema, with_token):
    headers = {"Authorization": f"Bearer {TOKEN}"} if with_token else None
    operations = _operations(api_schema)
    paths = {op.path for op in operations}
    assert {"/health", "/stats", "/metrics", "/model", "/model/rollback"} <= paths
    assert "/stream" not in paths
    calls = []
    for operation in operations:
        @settings(max_examples=25, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(case=operation.as_strategy())
        def check(case):  # type: ignore[no-untyped-def]
            if case.path == "/health":  # 503 is its documented "not ready" (not started here)
                response = case.call(headers=headers)
                assert response.status_code in (200, 503)
            else:
                response = case.call_and_validate(headers=headers,
                                                  checks=[not_a_server_error])
            calls.append((case.method, case.path, response.status_code))

        check()
    assert len(calls) >= len(operations)
    assert all(code < 500 for _, path, code in calls if path != "/health")
    # The mutating endpoints answered as the token says: refused without it.
    posts = {code for method, path, code in calls if method == "POST"}
    assert posts <= ({400, 409, 413, 422, 202} if with_token else {401, 403, 422})
