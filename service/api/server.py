"""uvicorn on its own thread of the daemon's process. The cycle thread never waits for it;
the interpreter's switch interval is shortened so a request the API is serving holds the
GIL for at most half a millisecond before the cycle gets it back, and the API's threads run
at a lower OS priority (``nice``, default +10) so the work they do outside the interpreter
(validating a model in ONNX Runtime) yields the core to the cycle."""

from __future__ import annotations

import logging
import os
import sys
import threading

import uvicorn

from hil.niceness import lower_this_thread
from service.api.app import create_app

log = logging.getLogger("hil.run")

SWITCH_INTERVAL_S = 0.0005
LOOPBACK = ("127.0.0.1", "::1", "localhost")


class ApiServer:
    def __init__(self, daemon, host: str, port: int, token: str | None,  # type: ignore[no-untyped-def]
                 stream_hz: float = 20.0, nice: int = 10) -> None:
        self.token = token if token is not None else os.environ.get("HIL_API_TOKEN") or None
        self.app = create_app(daemon, token=self.token, stream_hz=stream_hz)
        self.server = uvicorn.Server(uvicorn.Config(
            self.app, host=host, port=port, log_level="warning", access_log=False,
            lifespan="off"))
        self.host, self.port = host, port
        self.nice = nice
        self.thread = threading.Thread(target=self._serve, name="hil-api", daemon=True)

    def _serve(self) -> None:
        # The request handlers' worker threads are created from this one and inherit it.
        lower_this_thread(self.nice)
        self.server.run()

    def start(self, timeout_s: float = 10.0) -> None:
        if self.host not in LOOPBACK:
            log.warning("the API listens on %s, not loopback: anyone who reaches that "
                        "address can read it%s", self.host,
                        "" if self.token else " (model changes stay refused without a token)")
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.thread.start()
        from hil.errors import HilError

        for _ in range(int(timeout_s / 0.05)):
            if self.server.started:
                break
            if not self.thread.is_alive():
                raise HilError(f"the API could not listen on {self.host}:{self.port} (in use? "
                               "set api_port, or 0 for no API)")
            threading.Event().wait(0.05)
        else:
            self.stop()
            raise HilError(f"the API did not start on {self.host}:{self.port} within "
                           f"{timeout_s:g} s")
        log.info("API and dashboard on http://%s:%d/ (docs at /docs)%s", self.host,
                 self.bound_port, "" if self.token else "; model changes refused: no token")

    @property
    def bound_port(self) -> int:
        servers = getattr(self.server, "servers", None) or []
        for srv in servers:
            for sock in srv.sockets:
                return int(sock.getsockname()[1])
        return self.port

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)
