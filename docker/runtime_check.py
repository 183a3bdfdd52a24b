"""Run inside the image's build: the runtime is there, without the training stack.

Imports what ``hil run``, ``hil ecu``, ``hil replay``, ``hil record`` and ``hil dbc`` import
(so their byte code is compiled into the image, and only theirs), runs the bundled model
once on ONNX Runtime, and fails if torch, matplotlib or asammdf can be imported.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from importlib.resources import files

RUNTIME = ("hil.cli", "hil.cli.run", "hil.cli.ecu", "hil.cli.replay", "hil.cli.record",
           "hil.cli.dbc", "service.daemon", "service.api.app", "sim_ecu.node",
           "hil.trace.player", "hil.trace.recorder", "uvicorn.main", "uvicorn.lifespan.on",
           "uvicorn.protocols.http.h11_impl", "uvicorn.loops.asyncio",
           "can.interfaces.udp_multicast", "can.interfaces.socketcan")
LEFT_OUT = ("torch", "matplotlib", "asammdf")


def main() -> int:
    present = [name for name in LEFT_OUT if importlib.util.find_spec(name) is not None]
    if present:
        print(f"runtime_check: the image has {', '.join(present)}", file=sys.stderr)
        return 1
    for name in RUNTIME:
        importlib.import_module(name)
    import numpy as np
    import onnxruntime as ort

    session = ort.InferenceSession(str(files("hil.model.bundled") / "model.onnx"),
                                   providers=["CPUExecutionProvider"])
    feeds = {i.name: np.zeros([d if isinstance(d, int) else 1 for d in i.shape], np.float32)
             for i in session.get_inputs()}
    outputs = session.run(None, feeds)
    print("runtime_check: runtime imported, the bundled model ran "
          f"({', '.join(str(o.shape) for o in outputs)}); no {', '.join(LEFT_OUT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
