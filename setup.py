"""The plant's compiled kernel (hil/sim/_plant_kernel.c) as an optional build step of a wheel
and of ``pip install -e .``: where no C compiler is there the build goes on without it and
the plant runs on numpy (hil/sim/kernel.py says so). Everything else is in pyproject.toml.

The library is loaded with ctypes, not imported: it is a plain shared library that embeds
the SHA-256 of its source, so hil/sim/kernel.py never runs a stale build.
"""

import hashlib
from pathlib import Path

from setuptools import Extension, setup

SOURCE = "hil/sim/_plant_kernel.c"
SHA256 = hashlib.sha256((Path(__file__).parent / SOURCE).read_bytes()).hexdigest()

setup(ext_modules=[Extension(
    "hil.sim._plant_kernel", [SOURCE],
    define_macros=[("HIL_KERNEL_SHA256", f'"{SHA256}"')],
    # As hil.sim.kernel.CFLAGS: no -march (one binary for the VM and containers), no
    # fused multiply-add (numpy rounds each product).
    extra_compile_args=["-O2", "-ffp-contract=off"],
    libraries=["m"],
    optional=True,
)])
