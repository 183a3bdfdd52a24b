"""What a ``hil`` process leaves out of its start-up.

python-can imports its MF4 trace support when it is imported, and that imports asammdf,
which imports sympy and pandas: 0.7-0.8 s of every ``hil`` process's start on this machine
(of the 1.2 s ``hil run`` took, of the 3.4 s of a one-epoch ``hil train`` of 256 samples),
and many seconds in the emulated vcan VM, though most never read or write an MF4 file.
The subcommands that cannot touch one, or name every trace file they touch on the command
line with none of them an MF4, mark asammdf absent before python-can loads, and python-can
then leaves its MF4 support out (as where asammdf is not installed). Every other
subcommand, and any command line naming an ``.mf4`` file, loads it as before.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

#: Subcommands that never read or write a trace file, or name every trace file they touch
#: on the command line (replay's TRACE, record's --out, eval's --trace, bench trace's
#: --trace-file): an .mf4 there brings MF4 back. Not ``convert``, the trace tool, whose
#: help says which formats this install can write.
NO_TRACE_FILES = frozenset({"run", "ecu", "loop", "tune", "sim", "dbc", "demo", "replay",
                            "record", "bench", "dataset", "pvs", "train", "export", "eval"})


def leave_out_mf4(argv: Sequence[str]) -> bool:
    """True when the command line ``argv`` (without the program name) cannot need MF4."""
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in NO_TRACE_FILES or any(a.lower().endswith(".mf4") for a in argv):
        return False
    return not (command == "demo" and "--record" in argv)  # the bus demo can record one


def prune(argv: Sequence[str]) -> None:
    """Before anything imports python-can: mark asammdf absent where ``argv`` cannot need
    it (an import of it then raises ImportError, which python-can expects)."""
    if leave_out_mf4(argv) and "asammdf" not in sys.modules:
        sys.modules["asammdf"] = None  # type: ignore[assignment]
