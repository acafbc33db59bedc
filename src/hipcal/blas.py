"""One BLAS thread for hipcal's small dense algebra (issue 13).

The calibration solves 123 x 123 systems and SVDs of a few hundred rows: on a
machine with few cores two OpenBLAS threads contend more than they help (one
thread measured 2.5x faster for the whole ``calibrate`` command). The limit
applies only where the user has not chosen a thread count themselves.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

__all__ = ["THREAD_VARIABLES", "small_algebra"]

#: Environment variables through which a user sets the BLAS thread count.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                    "BLIS_NUM_THREADS")


@contextlib.contextmanager
def small_algebra() -> Iterator[None]:
    """Run the block with BLAS on one thread, unless one of :data:`THREAD_VARIABLES`
    is set (then the user's choice stands) or ``threadpoolctl`` is missing."""
    if any(os.environ.get(v) for v in THREAD_VARIABLES):
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:         # an optional speed-up, never a failure
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield
