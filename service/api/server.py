"""uvicorn on its own thread of the daemon's process. The cycle thread never waits for it;
the interpreter's switch interval is shortened so a request the API is serving holds the
GIL for at most half a millisecond before the cycle gets it back, and the API's threads run
at a lower OS priority (``nice``, default +10) so the work they do outside the interpreter
(validating a model in ONNX Runtime) yields the core to the cycle."""

from __future__ import annotations

import logging
import os
import sys

from hil.errors import HilError
from hil.server_thread import LOOPBACK, ServerThread
from service.api.app import create_app

log = logging.getLogger("hil.run")

SWITCH_INTERVAL_S = 0.0005


class ApiServer:
    def __init__(self, daemon, host: str, port: int, token: str | None,  # type: ignore[no-untyped-def]
                 stream_hz: float = 20.0, nice: int = 10) -> None:
        self.token = token if token is not None else os.environ.get("HIL_API_TOKEN") or None
        self.app = create_app(daemon, token=self.token, stream_hz=stream_hz)
        self.host, self.port = host, port
        self._thread = ServerThread(self.app, host, port, nice=nice, name="hil-api",
                                    what="the API")
        self.server = self._thread.server

    def start(self, timeout_s: float = 10.0) -> None:
        if self.host not in LOOPBACK:
            log.warning("the API listens on %s, not loopback: anyone who reaches that "
                        "address can read it%s", self.host,
                        "" if self.token else " (model changes stay refused without a token)")
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            self._thread.start(timeout_s)
        except HilError as exc:
            raise HilError(f"{exc} (set api_port, or 0 for no API)") from None
        log.info("API and dashboard on http://%s:%d/ (docs at /docs)%s", self.host,
                 self.bound_port, "" if self.token else "; model changes refused: no token")

    @property
    def bound_port(self) -> int:
        return self._thread.bound_port

    @property
    def thread(self):  # type: ignore[no-untyped-def]
        return self._thread.thread

    def stop(self) -> None:
        self._thread.stop()
