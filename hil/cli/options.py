"""Argument helpers shared by subcommands (bus selection, value parsers)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import signal
import sys
import threading
from collections.abc import Iterator

from can.interfaces.udp_multicast import UdpMulticastBus

from hil.canbus.factory import DEFAULT_CHANNEL

UDP_MULTICAST_GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4


def positive_seconds(text: str) -> float:
    """Parse '10', '10s', '2.5s' or '500ms' into seconds."""
    raw = text.strip().lower()
    scale = 1.0
    if raw.endswith("ms"):
        raw, scale = raw[:-2], 1e-3
    elif raw.endswith("s"):
        raw = raw[:-1]
    try:
        value = float(raw) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a duration: {text!r} (try 10, 10s or 500ms)"
        ) from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"duration must be positive, got {text!r}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text!r}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def add_bus_arguments(parser: argparse.ArgumentParser, *, default_interface: str) -> None:
    group = parser.add_argument_group("CAN bus")
    group.add_argument("--interface", default=default_interface, metavar="NAME",
                       help="python-can interface: socketcan for a real or virtual SocketCAN "
                       "device, virtual for an in-process bus (default: %(default)s)")
    group.add_argument("--iface", "--channel", dest="channel", default=None, metavar="CHANNEL",
                       help=f"channel, e.g. vcan0 or can0 (default: {DEFAULT_CHANNEL} for "
                       "socketcan, an in-process channel for virtual, python-can's group "
                       f"{UDP_MULTICAST_GROUP} for udp_multicast); naming a SocketCAN device "
                       "implies --interface socketcan")
    group.add_argument("--dbc", default=None, metavar="FILE",
                       help="CAN database (default: the bundled dbc/pigcnn_bus.dbc)")


def resolve_bus(args: argparse.Namespace, virtual_channel: str) -> tuple[str, str]:
    """Interface and channel from the shared arguments. A SocketCAN device name given with
    a host-only software bus (``virtual``, ``udp_multicast``: the usual defaults) means
    SocketCAN, as no such bus has channels by that name."""
    interface, channel = args.interface, args.channel
    if (channel is not None and interface in ("virtual", "udp_multicast")
            and _looks_like_socketcan(channel)):
        interface = "socketcan"
    if channel is None:
        channel = {"virtual": virtual_channel,
                   "udp_multicast": UDP_MULTICAST_GROUP}.get(interface, DEFAULT_CHANNEL)
    return interface, channel


def _looks_like_socketcan(channel: str) -> bool:
    return channel.rstrip("0123456789") in ("can", "vcan", "vxcan", "slcan")


@contextlib.contextmanager
def node_session(logger_name: str, prefix: str, *, log_lines: bool = True
                 ) -> Iterator[threading.Event]:
    """For a node's command (``hil run``, ``hil ecu``, ``hil loop --realtime``): its logger's
    lines on stderr as ``PREFIX: message`` (unless ``log_lines`` is False) and SIGINT/SIGTERM
    setting the returned stop event; both undone on leaving."""
    logger = logging.getLogger(logger_name)  # ours only: python-can's INFO lines stay quiet
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prefix}: %(message)s"))
    if log_lines:
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler_before in previous.items():
            signal.signal(sig, handler_before)
        logger.removeHandler(handler)


def fault_argument(times: str):  # type: ignore[no-untyped-def]
    """An argparse type for ``--inject``: the faults one text names (:mod:`hil.faults`), or
    one error line naming it and why; ``times`` says what START counts from."""
    def parse(text: str):  # type: ignore[no-untyped-def]
        from hil.canbus.contract import load_contract
        from hil.faults.spec import FaultSpecError, parse_faults

        try:
            return parse_faults(text, load_contract())
        except FaultSpecError as exc:
            raise argparse.ArgumentTypeError(
                f"not a fault: {exc.text!r}: {exc.why} (KIND:TARGET[=ARG]@START[+DURATION], "
                f"START in seconds {times}, e.g. drop:ImuAccel@10+0.2)") from None

    return parse


def cpu_list(text: str) -> tuple[int, ...]:
    from hil.scheduling import parse_cpus

    try:
        return parse_cpus(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def rt_priority(text: str) -> int:
    from hil.scheduling import RT_PRIORITY_RANGE

    lo, hi = RT_PRIORITY_RANGE
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"{text!r} is not a SCHED_FIFO priority ({lo}..{hi})")
    return value


def add_scheduling_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("scheduling (Linux)")
    group.add_argument("--cpu", type=cpu_list, default=None, metavar="LIST",
                       help="run the whole process on these CPUs, e.g. 1 or 0,1 or 0-3 "
                       "(default: wherever the kernel likes)")
    group.add_argument("--rt-priority", type=rt_priority, default=None, metavar="1-99",
                       help="run the cycle's thread under SCHED_FIFO at this priority (the "
                       "API and other threads stay normal); where the kernel refuses (no "
                       "root, CAP_SYS_NICE or RLIMIT_RTPRIO) a one-line warning and normal "
                       "priority. It helps a cycle that fits its period keep it on a busy "
                       "machine; it does not make a cycle that does not fit any faster")


def pin_from_args(args: argparse.Namespace, prefix: str) -> None:
    """``--cpu``: the process pinned now (threads started later inherit it)."""
    from hil.scheduling import pin_process

    if getattr(args, "cpu", None) is not None:
        warning = pin_process(args.cpu)
        print(f"{prefix}: warning: {warning}" if warning else
              f"{prefix}: pinned to CPU {','.join(map(str, args.cpu))}", file=sys.stderr)


def realtime_from_args(args: argparse.Namespace, prefix: str) -> None:
    """``--rt-priority``: the calling thread (the cycle's, once the API threads run) under
    SCHED_FIFO."""
    from hil.scheduling import make_this_thread_realtime

    if getattr(args, "rt_priority", None) is not None:
        warning = make_this_thread_realtime(args.rt_priority)
        print(f"{prefix}: warning: {warning}" if warning else
              f"{prefix}: the cycle runs under SCHED_FIFO {args.rt_priority}", file=sys.stderr)


def add_fanout_arguments(parser: argparse.ArgumentParser, *, results_default: str,
                         what: str = "case", only_for: str | None = None) -> None:
    """--jobs, --ray-address, --results-dir and --fresh: where the independent cases run
    and where each finished one is kept (hil.fanout); ``only_for``: the one positional
    choice of a shared parser they apply to (hil bench faults)."""
    import textwrap

    # Filled here for a parser with a raw description formatter (hil eval); argparse fills
    # it again for the others.
    g = parser.add_argument_group(
        "fan-out (Ray)" + (f", '{only_for}' only" if only_for else ""), textwrap.fill(
            (f"For '{only_for}' (the other cases ignore these). " if only_for else "")
            + f"Each {what} is an independent task. --jobs 1 runs them in this "
            "process; more start a local Ray on this machine (no dashboard, quiet logs); "
            "--ray-address joins a cluster (docs/scale.md). Every finished "
            f"{what} is kept at once, so the same command, interrupted, resumes where it "
            "stopped; a change to the code starts afresh. The numbers do not depend on where "
            "they ran.", width=78, break_on_hyphens=False))
    g.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="workers on this machine (default: $HIL_JOBS, else one per CPU "
                   "where Ray is installed, else 1; 1 = in this process)")
    g.add_argument("--ray-address", default=None, metavar="ADDR",
                   help="join the Ray cluster whose head is at HOST:PORT (or auto: the one "
                   "on this machine); default: $RAY_ADDRESS, else no cluster")
    g.add_argument("--results-dir", default=None, metavar="DIR",
                   help=f"where each finished {what} is kept (default: {results_default})")
    g.add_argument("--fresh", action="store_true",
                   help=f"run every {what} again, ignoring the kept results")


def default_jobs() -> int:
    """$HIL_JOBS where set, else one per CPU where Ray is installed, else 1."""
    import importlib.util
    import os

    text = os.environ.get("HIL_JOBS", "").strip()
    if text:
        try:
            return positive_int(text)
        except argparse.ArgumentTypeError as exc:
            from hil.errors import HilError

            raise HilError(f"HIL_JOBS={text!r}: {exc}") from None
    return (os.cpu_count() or 1) if importlib.util.find_spec("ray") else 1


def fanout_from_args(args: argparse.Namespace, results_dir: str | None):  # type: ignore[no-untyped-def]
    """The :class:`hil.fanout.FanoutOptions` the arguments ask for."""
    import os
    from pathlib import Path

    from hil.fanout import FanoutOptions, check_address

    address = args.ray_address or os.environ.get("RAY_ADDRESS")
    if address:
        check_address(address)  # before any work: a wrong address is one line at once
    jobs = args.jobs or default_jobs()
    folder = args.results_dir or results_dir
    return FanoutOptions(jobs=jobs, ray_address=args.ray_address,
                         store=Path(folder) if folder else None, fresh=args.fresh)


def report_resumed(prefix: str, count: int, store, what: str = "cases") -> None:  # type: ignore[no-untyped-def]
    """The line saying how many results a fanned-out command took from its store."""
    if count:
        print(f"{prefix}: {count} {what} taken from {store} (--fresh runs them again)",
              file=sys.stderr)


def report_failures(prefix: str, failures) -> int:  # type: ignore[no-untyped-def]
    """A FAILED line per failed task; the command's exit status (1 when any failed)."""
    for failure in failures:
        print(f"{prefix}: FAILED {failure}", file=sys.stderr)
    return 1 if failures else 0
