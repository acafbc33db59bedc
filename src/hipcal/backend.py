"""Which kinematics backend runs a batch: numpy or numba (issue 13).

numba's import and the load of its cached kernels cost ~0.5 s, more than numpy takes
on a few thousand poses; so a command on a few poses never loads numba, and a large
batch, or work made of hundreds of small calls (inside :func:`compiled_kernels`),
runs compiled. The two backends agree to ~1e-12 (tests/test_jit.py).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
from collections.abc import Callable, Iterator
from typing import TypeVar

from hipcal import jit

__all__ = ["NUMBA_MIN_POSES_IK", "NUMBA_MIN_POSES_FK", "default_backend", "resolve",
           "compiled_kernels", "many_small_calls"]

#: Fewest poses for which the default backend of IK / FK is numba. Below, numpy takes
#: less time than importing numba and loading its cached kernels (0.7-1.0 s on the
#: 2-core machine under load), and numba is not even imported (issue 13, cold start).
#: Measured with ``benchmarks/bench_commands.py --threshold``: IK numpy 0.50 s vs numba
#: 1.08 s at 10k poses, 2.2 vs 1.0 s at 30k; FK 0.57 vs 0.70 s at 10k, 2.3 vs 1.2 s at 30k.
NUMBA_MIN_POSES_IK = 15_000
NUMBA_MIN_POSES_FK = 10_000


T = TypeVar("T")

# True inside compiled_kernels(): numba for every batch size.
_COMPILED_FOR_ALL: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "hipcal_compiled_for_all", default=False)


def default_backend(n: int | None = None, min_poses: int | None = None) -> str:
    """The backend for ``n`` poses: numba when installed and ``n >= min_poses`` (default
    :data:`NUMBA_MIN_POSES_IK`; any ``n`` when None, or inside :func:`compiled_kernels`),
    else numpy."""
    if min_poses is None:
        min_poses = NUMBA_MIN_POSES_IK
    if not jit.available():
        return "numpy"
    if _COMPILED_FOR_ALL.get() or n is None or n >= min_poses:
        return "numba"
    return "numpy"


@contextlib.contextmanager
def compiled_kernels() -> Iterator[None]:
    """Within the block, IK and FK take numba for every batch size (when installed).

    For work made of many small IK/FK calls (a calibration makes hundreds, the shim
    solve of ``hipcal adjust`` as many): numba's import and kernel load (~0.5 s) are
    paid once and every call is then 10-30x faster than numpy. Outside, small batches
    stay in numpy so that a command on a few poses never loads numba (issue 13). The
    two backends agree to ~1e-12 (tests/test_jit.py).
    """
    token = _COMPILED_FOR_ALL.set(True)
    try:
        yield
    finally:
        _COMPILED_FOR_ALL.reset(token)


def many_small_calls(f: Callable[..., T]) -> Callable[..., T]:
    """Decorator: ``f`` runs inside :func:`compiled_kernels` (it makes many small IK/FK
    calls: a calibration, an estimate, a shim solve, a Monte-Carlo study)."""
    @functools.wraps(f)
    def wrapper(*args: object, **kwargs: object) -> T:
        with compiled_kernels():
            return f(*args, **kwargs)
    return wrapper


def resolve(backend: str | None, n: int | None = None, min_poses: int | None = None) -> str:
    """``backend`` checked, or the default for ``n`` poses."""
    b = backend or default_backend(n, min_poses)
    if b not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {b!r}")
    if b == "numba" and not jit.available():
        raise ValueError("backend 'numba' requested but numba is not installed")
    return b
