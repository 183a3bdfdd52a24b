"""An ASGI app served by uvicorn on a thread of this process, at a lower OS priority, that
starts or says in one line why it cannot."""

from __future__ import annotations

import threading
from typing import Any

import uvicorn

from hil.errors import HilError
from hil.niceness import lower_this_thread

LOOPBACK = ("127.0.0.1", "::1", "localhost")


class ServerThread:
    def __init__(self, app: Any, host: str, port: int, *, nice: int = 10,
                 name: str = "hil-http", what: str = "the API") -> None:
        self.server = uvicorn.Server(uvicorn.Config(
            app, host=host, port=port, log_level="warning", access_log=False,
            lifespan="off"))
        self.host, self.port, self.nice, self.what = host, port, nice, what
        self.thread = threading.Thread(target=self._serve, name=name, daemon=True)

    def _serve(self) -> None:
        # The request handlers' worker threads are created from this one and inherit it.
        lower_this_thread(self.nice)
        self.server.run()

    def start(self, timeout_s: float = 10.0) -> None:
        self.thread.start()
        for _ in range(int(timeout_s / 0.05)):
            if self.server.started:
                return
            if not self.thread.is_alive():
                raise HilError(f"{self.what} could not listen on {self.host}:{self.port} "
                               "(in use?)")
            threading.Event().wait(0.05)
        self.stop()
        raise HilError(f"{self.what} did not start on {self.host}:{self.port} within "
                       f"{timeout_s:g} s")

    @property
    def bound_port(self) -> int:
        for srv in getattr(self.server, "servers", None) or []:
            for sock in srv.sockets:
                return int(sock.getsockname()[1])
        return self.port

    def stop(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5)
