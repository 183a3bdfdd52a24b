#!/usr/bin/env python3
"""Run the vcan test suite on a real SocketCAN inside a small VM.

For kernels without CAN (containers, WSL, gVisor, our CI): virtme-ng boots a stock Debian
kernel under QEMU with the host's root file system shared read-only, so the host's Python,
virtual environment and checkout are all visible in the guest. The guest loads ``vcan``,
creates ``vcan0`` and runs ``pytest tests/vcan -m vcan`` with ``HIL_REQUIRE_VCAN=1``, so a
missing interface or tool fails instead of skipping. Results come back through a writable
folder (``--out``): the JUnit XML and a timing file.

    scripts/vcan_vm.py [--out DIR] [--kernel /boot/vmlinuz-X] [--timeout 2700] [-- PYTEST_ARGS]

Needs (scripts/setup.sh --vm installs them): qemu-system-x86, a kernel image with its modules
(linux-image-amd64), busybox-static, can-utils, iproute2, kmod, and virtme-ng in the venv.
KVM is not used: guests hang on our hosts with it, and software emulation is fine for I/O.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def find_kernel() -> Path:
    candidates = []
    for image in Path("/boot").glob("vmlinuz-*"):
        version = image.name.removeprefix("vmlinuz-")
        modules = Path("/lib/modules") / version / "kernel/drivers/net/can"
        if list(modules.glob("vcan.ko*")):
            candidates.append(image)
    if not candidates:
        sys.exit("vcan_vm: no /boot/vmlinuz-* with a vcan module under /lib/modules "
                 "(install linux-image-amd64: scripts/setup.sh --vm)")
    return max(candidates, key=lambda p: p.stat().st_mtime)


def find_vng() -> str:
    local = Path(sys.executable).parent / "vng"
    found = str(local) if local.exists() else shutil.which("vng")
    if not found:
        sys.exit("vcan_vm: virtme-ng's vng not found (scripts/setup.sh --vm installs it)")
    return found


def summarize(junit: Path) -> dict[str, int]:
    root = ET.parse(junit).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    keys = ("tests", "failures", "errors", "skipped")
    return {k: sum(int(s.get(k, 0)) for s in suites) for k in keys}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=ROOT / ".vcan-out",
                        help="host folder the guest writes results to (default: .vcan-out)")
    parser.add_argument("--kernel", type=Path, default=None)
    parser.add_argument("--memory", default="2G")
    parser.add_argument("--cpus", default="2")
    parser.add_argument("--timeout", type=float, default=2700.0,
                        help="seconds for the whole VM run")
    parser.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = parser.parse_args()

    kernel = args.kernel or find_kernel()
    vng = find_vng()
    out = args.out.resolve()
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    started_flag = out / "guest-started"
    junit = out / "vcan-junit.xml"
    # Tests too slow for the emulation (the three-process loop) only on request.
    marks = "vcan" if os.environ.get("HIL_VCAN_LOOP") == "1" else "vcan and not vcan_slow"
    # Without python-can's MF4 support (asammdf, pandas, sympy: a minute of the emulated
    # start-up; the vcan suite reads and writes no MF4), as the nodes' own start does.
    pytest_cmd = [sys.executable, "-c", "import sys; sys.modules['asammdf'] = None; "
                  "import pytest; sys.exit(pytest.main(sys.argv[1:]))", "tests/vcan", "-m",
                  marks, "-p", "no:cacheprovider", f"--junitxml={junit}", "-v",
                  "--durations=0", "-o", "junit_logging=system-out", *args.pytest_args]
    # The vcan suite's own switches (HIL_VCAN_LOOP, HIL_VCAN_TIME_SCALE) reach the guest.
    forwarded = " ".join(f"{k}={shlex.quote(v)}" for k, v in sorted(os.environ.items())
                         if k.startswith("HIL_VCAN_"))
    # The guest's home is read-only, so matplotlib would build its font cache afresh in a
    # temporary folder each start (half a minute of emulation in hil demo's report): it
    # reads the one built here, beside the results.
    mpl_dir = out / "matplotlib"
    mpl_dir.mkdir()
    subprocess.run([sys.executable, "-c", "import matplotlib.font_manager"],
                   env=dict(os.environ, MPLCONFIGDIR=str(mpl_dir)), check=False,
                   capture_output=True)
    # No third-party pytest plugins (schemathesis, hypothesis, anyio, xdist: the vcan suite
    # uses none): loading them is 2.5 of pytest's 3.5 s start on the host, the better part
    # of a minute under the emulation.
    guest = " && ".join([
        f"touch {shlex.quote(str(started_flag))}",
        "modprobe vcan",
        "ip link add dev vcan0 type vcan",
        "ip link set up vcan0",
        f"cd {shlex.quote(str(ROOT))}",
        "export HIL_REQUIRE_VCAN=1 PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 "
        "PYTEST_DISABLE_PLUGIN_AUTOLOAD=1 "
        f"MPLCONFIGDIR={shlex.quote(str(mpl_dir))} {forwarded}"
        .rstrip(),
        " ".join(shlex.quote(a) for a in pytest_cmd),
    ])
    cmd = [vng, "--run", str(kernel), "--disable-kvm", "--force-9p", "--memory", args.memory,
           "--cpus", args.cpus, "--rwdir", str(out), "--exec", guest]
    env = dict(os.environ, PATH=f"{Path(vng).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    print(f"vcan_vm: booting {kernel.name} under QEMU (software emulation)", flush=True)
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, env=env)  # vng needs a stdin
    boot_s = None
    while proc.poll() is None:
        if boot_s is None and started_flag.exists():
            boot_s = time.monotonic() - t0
        if time.monotonic() - t0 > args.timeout:
            proc.kill()
            proc.wait()
            print(f"vcan_vm: timed out after {args.timeout:.0f} s", file=sys.stderr)
            return 124
        time.sleep(0.2)
    total_s = time.monotonic() - t0
    rc = proc.returncode
    if not junit.exists():
        print(f"vcan_vm: the guest produced no test report (vng exit {rc})", file=sys.stderr)
        return rc or 1
    counts = summarize(junit)
    # The guest console can lose its last lines at power-off; the report is complete.
    for case in ET.parse(junit).getroot().iter("testcase"):
        outcome = next((c.tag for c in case if c.tag in ("failure", "error", "skipped")), "passed")
        print(f"vcan_vm:   {case.get('classname')}::{case.get('name')} {outcome.upper()}")
    tests_s = float(ET.parse(junit).getroot().iter("testsuite").__next__().get("time", 0.0))
    timing = {"vm_boot_s": round(boot_s or 0.0, 1), "vcan_tests_s": round(tests_s, 1),
              "vm_total_s": round(total_s, 1), "kernel": kernel.name, **counts}
    (out / "vcan-timing.json").write_text(json.dumps(timing, indent=2))
    passed = counts["tests"] - counts["failures"] - counts["errors"] - counts["skipped"]
    print(f"vcan_vm: {counts['tests']} vcan tests ran inside the VM ({kernel.name}): "
          f"{passed} passed, {counts['failures']} failed, {counts['errors']} errors, "
          f"{counts['skipped']} skipped; boot {timing['vm_boot_s']} s, tests "
          f"{timing['vcan_tests_s']} s, VM total {timing['vm_total_s']} s", flush=True)
    if counts["tests"] == 0 or counts["skipped"]:
        print("vcan_vm: a vcan run with no tests or with skips does not count", file=sys.stderr)
        return 1
    return 0 if rc == 0 and passed == counts["tests"] else 1


if __name__ == "__main__":
    sys.exit(main())
