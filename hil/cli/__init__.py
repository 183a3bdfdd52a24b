"""The ``hil`` command line: one entry point, one module per subcommand.

Each subcommand module exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed namespace and returning an exit status. Errors that
are the user's (:class:`~hil.errors.HilError`, bad arguments) end in one line on stderr and a
non-zero exit; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from hil import __version__
from hil.errors import HilError

#: Packages the runtime install leaves out, and the extra that brings each (pyproject.toml).
OPTIONAL_PACKAGES = {"torch": "train", "matplotlib": "train", "asammdf": "mf4", "ray": "ray"}

# Subcommands in the order ``hil --help`` lists them; later issues add theirs here.
SUBCOMMANDS = ("run", "ecu", "loop", "tune", "replay", "record", "convert", "bench", "demo",
               "dbc", "sim", "dataset", "pvs", "train", "export", "eval")


class OneLineErrorParser(argparse.ArgumentParser):
    """argparse prints the whole usage block on a bad argument; we print one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="hil",
        description="PI-GCNN hardware-in-the-loop service for predictive semi-active suspension "
        "control on a CAN bus.",
        epilog="Run 'hil COMMAND --help' for the options of one command.",
    )
    parser.add_argument("--version", action="version", version=f"hil {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show full tracebacks instead of one-line errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND",
                                       parser_class=OneLineErrorParser)
    for name in SUBCOMMANDS:
        importlib.import_module(f"hil.cli.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a reader that went away shows here, not at the exit
        return rc
    except BrokenPipeError:
        # `hil dbc | head`: the rest has nowhere to go. Stop quietly, as a Unix tool does
        # (128 + SIGPIPE), with stdout on /dev/null so the exit's own flush cannot raise.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except HilError as exc:
        if args.debug:
            raise
        print(f"hil {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as exc:
        extra = OPTIONAL_PACKAGES.get((exc.name or "").partition(".")[0])
        if extra is None or args.debug:
            raise
        print(f"hil {args.command}: error: this needs {exc.name}, which the runtime install "
              f"leaves out (pip install 'pigcnn-hil[{extra}]')", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
