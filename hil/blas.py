"""One BLAS thread while a real-time loop runs.

The cycle's matrix products are small (the incremental CWT's: a few samples by the filter
bank). OpenBLAS's default, a thread per core, splits a product once it is large enough (a
late cycle catching up 16 or more samples) and then spins its threads against the cycle's
own: on two loaded cores one such product took up to 113 ms (83 ms of CPU) against 1.4 ms
on one thread (found by tests/test_fuzz_ingest.py).
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """Limit every BLAS in the process to one thread; ``.restore_original_limits()`` undoes
    it (the object is also a context manager)."""
    return threadpool_limits(limits=1, user_api="blas")
