"""numba on demand: imported, and its kernels compiled or loaded, at their first call.

``import numba`` costs ~0.25 s and loading the cached kinematics kernels as much
again: more than a command on a few poses takes in numpy. So nothing here imports
numba until a kernel is called (issue 13, cold start):

- :func:`kernel` marks a scalar function of :mod:`hipcal.chain` that the compiled
  loops may inline (``numba.extending.register_jitable``); the registration is
  made when numba is first loaded.
- :class:`Kernels` is the ``njit`` decorator of one module: the decorated
  functions stay :class:`LazyKernel` placeholders until one of them is called;
  then numba is imported, every kernel of the module is compiled with the options
  given (``cache=True``: loaded from ``__pycache__`` when it is fresh), and the
  module's names are rebound to the numba dispatchers, so the kernels call each
  other compiled and later calls go straight to numba.

Where the cache is cold (first run after install or after an edit of the module),
one line goes to stderr before compiling (:data:`COMPILE_NOTE`), when stderr is a
terminal, like every progress line of hipcal (logged at INFO otherwise).
``python -m hipcal.jit`` compiles the kinematics kernels ahead of time.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
from collections.abc import Callable
from typing import Any

__all__ = ["available", "kernel", "Kernels", "LazyKernel", "COMPILE_NOTE", "is_cached",
           "note_if_cold", "warm", "kernel_array"]

log = logging.getLogger(__name__)

#: Said before a kernel whose cache is cold is compiled.
COMPILE_NOTE = "hipcal: compiling the kinematics kernels once, ~20 s"

# Scalar kernels waiting for numba.extending.register_jitable (hipcal.chain's, in order),
# with the compiled twin that numba should run instead (None: the function itself).
_JITABLE: list[tuple[Callable, bool, Callable | None]] = []


@functools.cache
def available() -> bool:
    """True when numba is installed (found, not imported)."""
    return importlib.util.find_spec("numba") is not None


def kernel(f: Callable | None = None, *, inline: bool = False,
           compiled: Callable | None = None) -> Any:
    """Mark ``f`` as a scalar kernel the compiled loops may call; ``f`` is returned as it
    is (numpy calls it on arrays) and registered with numba when numba is first loaded.

    ``@kernel(inline=True)`` inlines it at numba-IR level into every caller: for the
    few large kernels returning nested tuples (frames, Jacobian blocks: ~80 floats),
    which otherwise go through memory at every call and cost more than their
    arithmetic. Small helpers stay calls: LLVM inlines those, and inlining them at IR
    level multiplies the compile time.

    ``@kernel(compiled=g)``: the compiled loops run ``g`` (same signature, scalars)
    where numpy runs ``f``: a scalar formula that beats the library call ``f`` wraps
    (:func:`hipcal.chain.atan2`).
    """
    if f is None:
        return functools.partial(kernel, inline=inline, compiled=compiled)
    _JITABLE.append((f, inline, compiled))
    return f


#: The two scipy extension modules numba looks for when it loads its first kernel.
_SCIPY_CYTHON = ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack")


def kernel_array(a: Any) -> Any:
    """``a`` as the compiled kernels take their arrays: float64, C-ordered, writeable.

    A strided or read-only array is another numba type: the kernel would be compiled
    again (~20 s) at a user's first call, for a signature :func:`warm` did not cache.
    """
    import numpy as np

    return np.require(a, np.float64, ["C", "W"])


def _preload_scipy_cython() -> bool:
    """Load scipy's ``cython_blas`` and ``cython_lapack`` without ``scipy.linalg``.

    numba checks at the load of its first kernel that BLAS and LAPACK are there by
    importing ``scipy.linalg.cython_blas`` and ``cython_lapack``, which runs all of
    ``scipy.linalg`` (~0.15 s, a third of numba's start; issue 13) though the kernels only
    take function pointers from these two extension modules. Loaded from their files
    first, they are what numba finds; ``scipy.linalg`` itself is then imported only by
    code that uses it. Returns True if both were loaded here; False (numba then imports
    scipy.linalg as usual) if scipy.linalg is already imported or anything differs.
    """
    if "scipy.linalg" in sys.modules or any(n in sys.modules for n in _SCIPY_CYTHON):
        return False
    try:
        spec = importlib.util.find_spec("scipy")
        if spec is None or not spec.submodule_search_locations:
            return False
        paths = []
        for name in _SCIPY_CYTHON:
            leaf = name.rsplit(".", 1)[1]
            found = [os.path.join(d, "linalg", leaf + suffix)
                     for d in spec.submodule_search_locations
                     for suffix in importlib.machinery.EXTENSION_SUFFIXES]
            found = [f for f in found if os.path.isfile(f)]
            if not found:
                return False
            paths.append(found[0])
        for name, path in zip(_SCIPY_CYTHON, paths, strict=True):
            loader = importlib.machinery.ExtensionFileLoader(name, path)
            mod_spec = importlib.util.spec_from_file_location(name, path, loader=loader)
            module = importlib.util.module_from_spec(mod_spec)
            loader.exec_module(module)
            sys.modules[name] = module
    except Exception:  # noqa: BLE001 - any scipy layout change: numba imports it itself
        for name in _SCIPY_CYTHON:
            sys.modules.pop(name, None)
        return False
    return True


def _load_cached_without_refresh(dispatcher: Any) -> None:
    """Make ``dispatcher`` load its cached machine code without refreshing numba's target.

    numba's ``Cache.load_overload`` refreshes the CPU target context before it reads the
    cache: it imports and installs every typing and lowering registry of numba (numpy,
    unicode, typed containers, ...), 0.08-0.1 s of a command's first kernel on this
    machine (issue 13), though the cached code is already compiled and needs only
    numba's runtime (NRT) for its allocations. Here the load initialises the NRT and
    reads the cache; a cache miss compiles as usual (numba's compiler refreshes the
    context itself), and any change of numba's private layout (``_load_overload``,
    ``rtsys``) falls back to numba's own load.
    """
    cache = getattr(dispatcher, "_cache", None)
    if cache is None or not hasattr(cache, "_load_overload"):
        return
    numba_load = cache.load_overload

    def load_overload(sig: Any, target_context: Any) -> Any:
        try:
            from numba.core.runtime import rtsys

            rtsys.initialize(target_context)
            return cache._load_overload(sig, target_context)
        except Exception:  # noqa: BLE001 - numba changed: its own (slower) load
            return numba_load(sig, target_context)

    cache.load_overload = load_overload


def _sources_digest(modules: tuple[str, ...]) -> bytes | None:
    """sha256 of the source of ``modules`` (imported module names), in order, read
    through their loaders (a zip import too); None where a source cannot be read (a
    frozen or source-less install): the cache keeps numba's own key."""
    h = hashlib.sha256()
    for name in modules:
        try:
            source = sys.modules[name].__loader__.get_source(name)
        except Exception:  # noqa: BLE001 - no loader or no source: numba's key alone
            return None
        if source is None:
            return None
        h.update(source.encode("utf-8"))
    return h.digest()


def _key_with_sources(dispatcher: Any, sources: bytes | None) -> None:
    """Make ``dispatcher``'s cache stale when the ``sources`` digest changes.

    numba keys a cached kernel on its own module's source file only (its content, or its
    mtime and size before numba 0.68), not on the functions it inlines from other
    modules: after an edit of chain.py alone, or an upgrade of hipcal that changes only
    chain.py, the cache would load the old machine code. The digest joins the source
    stamp numba compares with its index (numba's private layout; unchanged when it
    differs, as numba's own behaviour).
    """
    cache_file = getattr(getattr(dispatcher, "_cache", None), "_cache_file", None)
    if sources is not None and cache_file is not None and hasattr(cache_file, "_source_stamp"):
        cache_file._source_stamp = (cache_file._source_stamp, sources)


def _register_jitables() -> None:
    from numba.extending import overload, register_jitable

    while _JITABLE:
        f, inline, compiled = _JITABLE.pop(0)
        if compiled is None:
            register_jitable(inline="always" if inline else "never")(f)
        else:
            # not inlined at numba-IR level: its branches would be (numba warns that
            # its IR assumptions fail); LLVM inlines it, as fast (measured)
            overload(f)(_typing_function(compiled))


def _typing_function(compiled: Callable) -> Callable:
    # numba's overload typer: the implementation ``compiled`` for scalar arguments (None,
    # numba's "no match", for others: a typing error that names the call). It must have
    # compiled's signature: functools.wraps gives it (numba reads it with
    # inspect.signature, which follows __wrapped__).
    from numba.core import types

    def typer(*args: Any) -> Callable | None:
        return compiled if all(isinstance(a, types.Number) for a in args) else None

    return functools.wraps(compiled)(typer)


def is_cached(dispatcher: Any) -> bool:
    """True when numba's cache holds a fresh compiled version of ``dispatcher``.

    Reads the cache index only (numba's private layout, numba 0.5x-0.6x); True when it
    cannot tell, so that a change of numba never prints a false note.
    """
    try:
        return bool(dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - any numba layout change: say nothing
        return True


class LazyKernel:
    """The placeholder of one kernel until its module's kernels are loaded.

    Calling it loads them (:meth:`Kernels.load`) and calls the numba dispatcher.
    """

    def __init__(self, group: Kernels, py_func: Callable) -> None:
        self.group = group
        self.py_func = py_func
        functools.update_wrapper(self, py_func)

    def __call__(self, *args: Any) -> Any:
        return self.group.load(self.py_func.__name__)(*args)

    def __repr__(self) -> str:
        return f"<lazy numba kernel {self.py_func.__qualname__}>"


class Kernels:
    """``numba.njit(**options)`` for the kernels of one module, applied at first call.

    Parameters
    ----------
    namespace : dict
        The module's ``globals()``: the decorated names are rebound there to the
        numba dispatchers when they are loaded.
    depends : tuple of str
        The (imported) modules whose code or constants the kernels compile in, e.g. the
        :func:`kernel` functions of :mod:`hipcal.chain`: their source is part of the
        cache's key (:func:`_key_with_sources`).
    **options
        Passed to ``numba.njit`` (``cache=True``, ``nogil=True``, ...).
    """

    def __init__(self, namespace: dict[str, Any], *, depends: tuple[str, ...] = (),
                 **options: Any) -> None:
        self.namespace = namespace
        self.depends = depends
        self.options = options
        self._functions: list[tuple[Callable, dict[str, Any]]] = []
        self._dispatchers: dict[str, Any] = {}

    def __call__(self, f: Callable, **extra: Any) -> LazyKernel:
        self._functions.append((f, extra))
        return LazyKernel(self, f)

    def with_options(self, **extra: Any) -> Callable[[Callable], LazyKernel]:
        """A decorator adding ``extra`` njit options (e.g. ``inline="always"``) for some
        kernels of this group; they load with the others, so kernels may call them."""
        return lambda f: self(f, **extra)

    @property
    def loaded(self) -> bool:
        """True once numba has been imported for these kernels."""
        return bool(self._dispatchers)

    def load(self, name: str | None = None) -> Any:
        """Import numba, make every kernel a dispatcher, rebind the module's names.

        Returns the dispatcher of kernel ``name`` (None: of none); logs
        :data:`COMPILE_NOTE` when that kernel's cache is cold.
        """
        if not self._dispatchers:
            _preload_scipy_cython()
            import numba

            _register_jitables()
            sources = _sources_digest((__name__, *self.depends))   # how they register too
            for f, extra in self._functions:
                d = numba.njit(**{**self.options, **extra})(f)
                _key_with_sources(d, sources)
                _load_cached_without_refresh(d)
                self._dispatchers[f.__name__] = d
            # The kernels find each other (and numba.prange) in the module's namespace
            # when numba types them.
            self.namespace.update(self._dispatchers)
            if self.namespace.get("numba") is None:
                self.namespace["numba"] = numba
        if name is None:
            return None
        d = self._dispatchers[name]
        if self.options.get("cache"):
            note_if_cold(d)
        return d


def note_if_cold(dispatcher: Any) -> bool:
    """Say :data:`COMPILE_NOTE` (stderr if a terminal, else the INFO log) when
    ``dispatcher`` is not compiled in this process and not in the cache; True if so."""
    if getattr(dispatcher, "signatures", None) or is_cached(dispatcher):
        return False
    if sys.stderr.isatty():
        print(COMPILE_NOTE, file=sys.stderr, flush=True)
    else:
        log.info(COMPILE_NOTE)
    return True


def warm() -> None:
    """Compile (or load) the kernels the large-batch commands run: IK and both FK schemes,
    FK's start from home's model and the other platform's, the limit check's per-pose
    pass and the CSV number formatter and parser."""
    import numpy as np

    from hipcal import kinematics, kinematics_numba
    from hipcal.chain import leg_constants
    from hipcal.machine import default_machine
    from hipcal.params import ErrorParameters

    m = default_machine()
    errors = ErrorParameters.zeros(m.n_platforms)
    K3 = leg_constants(m, errors, 1)
    # The kernels' argument types as the library passes them: leg constants read-only
    # (kinematics' cached home constants), the rest C-ordered and writeable.
    K3_read_only = kinematics._home(K3, "numba").constants
    att = np.zeros((1, 3))
    ik = kinematics.inverse_kinematics(m, errors, att, backend="numba", jacobian=True)
    kinematics.forward_kinematics(m, errors, ik.modules, backend="numba")   # its start too
    kinematics.other_platform_guess(m, errors, att, ik.legs, backend="numba")
    # The nested FK scheme runs only for poses the joint scheme misses: compile it too.
    sliders = ik.modules - m.slider_offset(1)
    theta = np.zeros((1, 3))
    kinematics_numba._fk_numba(K3_read_only, np.ascontiguousarray(sliders), theta,
                                   np.zeros(1, np.int64),
                                   np.zeros(1, np.int64), np.full((1, 3, 6), np.nan), np.zeros(1),
                                   kinematics.MAX_ITER_FK, np.empty((1, 3, 6)))
    # The types hipcal.limits._usage and hipcal.csvio._format_compiled pass.
    from hipcal import csvio_numba, limits_numba

    legs = [np.empty((1, 3)) for _ in range(5)]
    limits_numba.leg_usage(kernel_array(K3), att, np.ascontiguousarray(ik.q),
                           np.ones((1, 3), np.bool_), np.eye(3), np.eye(3),
                           np.empty((0, 3, 6)), *legs, np.empty((1, 1)), 0)
    csvio_numba.format_block(np.empty(0, np.uint8), np.zeros((1, 1)),
                             np.empty(csvio_numba.upper_bound(0, 1, 1), np.uint8))
    csvio_numba.parse_rows(np.frombuffer(b"0\n", np.uint8), np.array([0, 2]), np.empty((1, 1)))


if __name__ == "__main__":  # pragma: no cover - python -m hipcal.jit
    logging.basicConfig(format="%(message)s", level=logging.INFO)
    warm()
    print("hipcal: kinematics kernels compiled and cached", file=sys.stderr)
