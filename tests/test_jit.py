"""jit: numba imported and the kernels compiled only at their first call; the default
backend by batch size (numpy below a threshold, the same results as numba); the
numpy twin of the joint FK scheme (issue 13, cold start)."""

from __future__ import annotations

import io
import logging
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hipcal import backend, jit, kinematics, kinematics_numba
from hipcal.chain import leg_constants
from hipcal.kinematics import (
    NOT_CONVERGED,
    OK,
    UNREACHABLE,
    default_backend,
    forward_kinematics,
    inverse_kinematics,
)
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.params import ErrorParameters

SRC = str(Path(__file__).resolve().parents[1] / "src")
needs_numba = pytest.mark.skipif(not jit.available(), reason="numba not installed")


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def errors(machine):
    z = ErrorParameters.zeros(machine.n_platforms)
    std = np.where(z.is_angle, math.radians(0.2), 0.5)
    return z.with_values(np.random.default_rng(7).normal(0.0, std))


def _python(code: str) -> str:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, check=True).stdout


# ----------------------------------------------------------------------------------------
# Kernels, LazyKernel, kernel


_TOY = """
@kernel
def twice(x):
    return 2.0 * x

@njit
def inner(x):
    return twice(x) + 1.0

@njit
def outer(a):
    s = 0.0
    for v in a:
        s += inner(v)
    return s
"""


@needs_numba
def test_kernels_compile_at_first_call_and_rebind_the_module_names():
    namespace: dict = {"kernel": jit.kernel}
    group = jit.Kernels(namespace, cache=False)
    namespace["njit"] = group
    exec(_TOY, namespace)            # a toy module: its functions' globals are `namespace`
    lazy = namespace["outer"]
    assert isinstance(lazy, jit.LazyKernel) and not group.loaded
    assert "lazy numba kernel" in repr(lazy) and lazy.__name__ == "outer"
    assert namespace["twice"](1.5) == 3.0           # a kernel stays a Python function
    assert lazy(np.array([1.0, 2.0])) == pytest.approx(8.0)
    assert group.loaded
    assert not isinstance(namespace["outer"], jit.LazyKernel)
    assert namespace["outer"].signatures and namespace["inner"].signatures   # compiled
    assert namespace["numba"] is sys.modules["numba"]
    assert lazy(np.array([3.0])) == pytest.approx(7.0)  # the placeholder still works


def test_kinematics_import_does_not_import_numba():
    out = _python("import sys, hipcal.kinematics, hipcal.limits, hipcal.compensate; "
                  "print('numba' in sys.modules, 'scipy' in sys.modules)")
    assert out.split() == ["False", "False"]


@needs_numba
def test_small_batches_never_import_numba_large_ones_do():
    code = ("import sys, numpy as np\n"
            "from hipcal.kinematics import inverse_kinematics, forward_kinematics, "
            "NUMBA_MIN_POSES_IK\n"
            "from hipcal.machine import default_machine\n"
            "m = default_machine()\n"
            "ik = inverse_kinematics(m, None, np.zeros((100, 3)))\n"
            "forward_kinematics(m, None, ik.modules)\n"
            "print('numba' in sys.modules)\n"
            "inverse_kinematics(m, None, np.zeros((NUMBA_MIN_POSES_IK, 3)))\n"
            "print('numba' in sys.modules)\n")
    assert _python(code).split() == ["False", "True"]


def test_is_cached_and_the_compile_note(monkeypatch, caplog):
    cold = SimpleNamespace(signatures=[], _cache=SimpleNamespace(
        _cache_file=SimpleNamespace(_load_index=lambda: {})))
    warm = SimpleNamespace(signatures=[], _cache=SimpleNamespace(
        _cache_file=SimpleNamespace(_load_index=lambda: {"sig": "file"})))
    assert not jit.is_cached(cold) and jit.is_cached(warm)
    assert jit.is_cached(object())                  # unknown layout: no false note
    compiled = SimpleNamespace(signatures=["f8(f8)"], _cache=cold._cache)
    assert not jit.note_if_cold(compiled) and not jit.note_if_cold(warm)

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert jit.note_if_cold(cold)
    assert term.getvalue() == jit.COMPILE_NOTE + "\n"
    pipe = io.StringIO()                            # not a terminal: the INFO log only
    monkeypatch.setattr(sys, "stderr", pipe)
    with caplog.at_level(logging.INFO, logger="hipcal.jit"):
        assert jit.note_if_cold(cold)
    assert pipe.getvalue() == ""
    assert jit.COMPILE_NOTE in caplog.text


# ----------------------------------------------------------------------------------------
# the default backend by batch size


def test_default_backend_by_size(monkeypatch):
    if not jit.available():
        assert default_backend(10**9) == "numpy"
        return
    assert default_backend() == "numba"
    assert default_backend(kinematics.NUMBA_MIN_POSES_IK - 1) == "numpy"
    assert default_backend(kinematics.NUMBA_MIN_POSES_IK) == "numba"
    assert default_backend(50, min_poses=50) == "numba"
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_IK", 10)
    assert default_backend(10) == "numba" and default_backend(9) == "numpy"
    monkeypatch.setattr(jit, "available", lambda: False)
    assert default_backend(10**9) == "numpy"
    with pytest.raises(ValueError, match="not installed"):
        inverse_kinematics(default_machine(), None, np.zeros((1, 3)), backend="numba")


@needs_numba
@pytest.mark.parametrize("platform", (1, 2))
def test_small_and_large_batches_agree(machine, errors, platform, monkeypatch):
    """Below the thresholds numpy, at them numba: the same modules and attitudes (to the
    last bits), statuses and iterations, failures included."""
    att = random_attitudes(400, seed=11)
    att[7] = (0.0, 0.0, math.radians(170.0))        # out of reach
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_IK", 100)
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_FK", 100)
    large = inverse_kinematics(machine, errors, att, platform=platform)
    assert kinematics._backend(None, att.shape[0]) == "numba"
    parts = [inverse_kinematics(machine, errors, att[i:i + 50], platform=platform)
             for i in range(0, 400, 50)]
    small_modules = np.concatenate([p.modules for p in parts])
    np.testing.assert_array_equal(np.concatenate([p.status for p in parts]), large.status)
    assert large.status[7] == UNREACHABLE
    np.testing.assert_allclose(small_modules, large.modules, rtol=0, atol=1e-11)
    ok = large.status == OK
    mods = large.modules[ok]
    guess = att[ok] + 0.02                          # a guess off the solution
    fk_large = forward_kinematics(machine, errors, mods, platform=platform, guess=guess)
    fk_parts = [forward_kinematics(machine, errors, mods[i:i + 50], platform=platform,
                                   guess=guess[i:i + 50]) for i in range(0, mods.shape[0], 50)]
    theta = np.concatenate([f.attitudes for f in fk_parts])
    np.testing.assert_array_equal(np.concatenate([f.status for f in fk_parts]),
                                  fk_large.status)
    np.testing.assert_array_equal(np.concatenate([f.iterations for f in fk_parts]),
                                  fk_large.iterations)
    np.testing.assert_allclose(theta, fk_large.attitudes, rtol=0, atol=1e-13)
    np.testing.assert_allclose(theta, att[ok], rtol=0, atol=1e-10)


# ----------------------------------------------------------------------------------------
# the numpy twin of the joint FK scheme


@needs_numba
@pytest.mark.parametrize("platform", (1, 2))
def test_fk_joint_numpy_is_the_numba_scheme(machine, errors, platform):
    att = random_attitudes(300, seed=5)
    ik = inverse_kinematics(machine, errors, att, platform=platform, backend="numba")
    sliders = np.ascontiguousarray(ik.modules[ik.status == OK] - machine.slider_offset(platform))
    sliders[3] = (-400.0, -400.0, -400.0)           # no attitude gives these
    sliders[4] += (60.0, -60.0, 0.0)                # far from home: may need the retry
    n = sliders.shape[0]
    guess = np.zeros((n, 3))
    guess[5] = (0.3, 0.3, 0.3)
    guess[6] = (0.0, 0.0, math.radians(170.0))      # a start out of reach
    K3 = leg_constants(machine, errors, platform)
    K3.setflags(write=False)    # as the library passes it: the signature jit.warm() caches
    for max_iter in (40, 3):                        # 3: many poses stop NOT_CONVERGED
        theta, status = guess.copy(), np.zeros(n, dtype=np.int64)
        iters, q = np.zeros(n, dtype=np.int64), np.full((n, 3, 6), np.nan)
        det, legs = np.zeros(n), np.full((n, 3, 6), np.nan)
        kinematics_numba._fk_joint_numba(K3, sliders, theta, status, iters, q, det,
                                         max_iter, legs)
        t2, s2, i2, q2, d2, legs2 = kinematics._fk_joint_numpy(K3, sliders, guess, max_iter)
        ok = status == OK
        # dL/dtheta rows (mm/rad) and levers at the solution, NaN where not OK, both
        np.testing.assert_allclose(legs2[..., :3], legs[..., :3], rtol=0, atol=1e-9)
        np.testing.assert_allclose(legs2[..., 3:], legs[..., 3:], rtol=0, atol=1e-12)
        # the assembly test: numba takes det at its last step, numpy at the solution
        np.testing.assert_array_equal(np.sign(d2[ok]), np.sign(det[ok]))
        np.testing.assert_array_equal(s2, status)
        np.testing.assert_array_equal(i2, iters)
        np.testing.assert_allclose(t2, theta, rtol=0, atol=1e-13)
        np.testing.assert_allclose(q2, q, rtol=0, atol=1e-10)   # NaN where not OK, both
        assert status[3] != OK and status[6] == UNREACHABLE
        if max_iter == 3:
            assert (status == NOT_CONVERGED).any()
        else:
            assert (status == OK).mean() > 0.9


@needs_numba
def test_both_platforms_command_converges_on_small_batches(machine, errors, monkeypatch):
    """The least-squares command of both platforms needs FK to 1e-10 mm steps: the numpy
    FK of small batches gives it (the nested scheme alone did not), as numba does."""
    from hipcal.compensate import command_modules

    att = random_attitudes(8, seed=3) * 0.5
    small = command_modules(machine, errors, att, platform="both").modules
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_IK", 1)
    monkeypatch.setattr(backend, "NUMBA_MIN_POSES_FK", 1)
    assert kinematics._backend(None, 8) == "numba"
    big = command_modules(machine, errors, att, platform="both").modules
    np.testing.assert_allclose(small, big, rtol=0, atol=1e-9)


@needs_numba
def test_warm_compiles_every_kinematics_kernel():
    """``python -m hipcal.jit`` (what an install script can run): IK, both FK schemes and
    the other platform's FK start compiled (or loaded from the cache) for the signatures
    the commands use."""
    jit.warm()
    for name in ("_ik_numba", "_fk_joint_numba", "_fk_numba", "_other_start_numba",
                 "_predicted_start_numba"):
        assert getattr(kinematics_numba, name).signatures, name


@needs_numba
def test_compiled_kernels_is_scoped_and_nests():
    """Inside compiled_kernels() every batch size takes numba; the choice is restored
    on leaving, nested blocks included; many_small_calls applies it to a function."""
    assert backend.default_backend(10) == "numpy"
    with backend.compiled_kernels():
        assert backend.default_backend(10) == "numba"
        with backend.compiled_kernels():
            assert backend.default_backend(1) == "numba"
        assert backend.default_backend(10) == "numba"
    assert backend.default_backend(10) == "numpy"
    assert backend.many_small_calls(lambda: backend.default_backend(10))() == "numba"
    assert backend.default_backend(10) == "numpy"


_SCIPY_CODE = """
import sys
import numpy as np
from hipcal import jit, kinematics
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.simulate import random_errors
m = default_machine()
e = random_errors(m, seed=3)
att = random_attitudes(50, seed=4)
ik = kinematics.inverse_kinematics(m, e, att, backend="numba")
fk = kinematics.forward_kinematics(m, e, ik.modules, platform=2, backend="numba")
print("scipy.linalg" in sys.modules, "scipy.linalg.cython_lapack" in sys.modules)
ref = kinematics.inverse_kinematics(m, e, att, backend="numpy")
assert np.allclose(ik.modules, ref.modules, rtol=0, atol=1e-9)
ref_fk = kinematics.forward_kinematics(m, e, ik.modules, platform=2, backend="numpy")
assert np.allclose(fk.attitudes, ref_fk.attitudes, rtol=0, atol=1e-12)
import numba
# LAPACK inside a freshly compiled kernel (det: LAPACK's getrf, through the preloaded
# cython_lapack as np.linalg.solve's gesv; a third of its compile time), then
# scipy.linalg itself: both still work
@numba.njit
def det(a):
    return np.linalg.det(a)
print(round(det(np.diag([2.0, 4.0, 8.0])), 9))
import scipy.linalg
print(scipy.linalg.solve(np.diag([2.0, 4.0]), np.ones(2)).tolist())
"""


@needs_numba
def test_numba_load_does_not_import_scipy_linalg():
    """numba's first kernel wants scipy's cython_blas/cython_lapack: they are loaded from
    their files, not through ``scipy.linalg`` (~0.15 s of the command), and LAPACK inside
    kernels and scipy.linalg afterwards work as before (issue 13)."""
    env = {**os.environ, "PYTHONPATH": SRC}
    out = subprocess.run([sys.executable, "-c", _SCIPY_CODE], capture_output=True, text=True,
                         env=env, check=True).stdout.splitlines()
    assert out == ["False True", "64.0", "[0.5, 0.25]"]


_NO_REFRESH_CODE = """
import sys
import numpy as np
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.simulate import random_errors
m = default_machine()
e = random_errors(m, seed=5)
att = random_attitudes(300, seed=6)
ik = inverse_kinematics(m, e, att, backend="numba")
fk = forward_kinematics(m, e, ik.modules, backend="numba")
# numba's registries, installed only by a refresh of its target context
registries = ("numba.typed.dictimpl", "numba.np.arraymath", "numba.cpython.setobj")
print(any(r in sys.modules for r in registries))
ref = inverse_kinematics(m, e, att, backend="numpy")
print(np.abs(ik.modules - ref.modules).max() < 1e-9, np.abs(fk.attitudes - att).max() < 1e-9)
import numba
@numba.njit
def twice_sum(a):
    return np.sum(a * 2.0)
print(twice_sum(np.ones(3)), all(r in sys.modules for r in registries))
again = inverse_kinematics(m, e, att, backend="numba")
print(np.array_equal(again.modules, ik.modules))
"""


@needs_numba
def test_cached_kernels_load_without_numbas_registries():
    """The cached kernels load without numba's target refresh (~0.1 s of every large
    command, issue 13): in a fresh process IK and FK load and agree with numpy without
    numba's typing/lowering registries; a function compiled afterwards in the same
    process (numba refreshes then) works, and so do the kernels after it."""
    jit.warm()                        # the cache warm (here: loaded already, or compiled)
    out = subprocess.run([sys.executable, "-c", _NO_REFRESH_CODE], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": SRC},
                         check=True).stdout.splitlines()
    assert out == ["False", "True True", "6.0 True", "True"], out


def test_cached_load_falls_back_to_numbas_own(monkeypatch):
    """A numba whose private cache layout differs: the load is numba's own."""
    calls = []

    class Cache:
        def load_overload(self, sig, ctx):
            calls.append(("numba", sig))
            return "numba's"

        def _load_overload(self, sig, ctx):
            raise AttributeError("layout changed")

    d = SimpleNamespace(_cache=Cache())
    jit._load_cached_without_refresh(d)
    assert d._cache.load_overload("sig", object()) == "numba's"
    assert calls == [("numba", "sig")]
    jit._load_cached_without_refresh(SimpleNamespace())      # no cache: nothing to do


def test_scipy_preload_steps_aside_when_scipy_linalg_is_there(monkeypatch):
    """Nothing is loaded twice: with scipy.linalg (or the modules) already imported the
    preload does nothing and numba imports as usual."""
    import scipy.linalg  # noqa: F401

    assert jit._preload_scipy_cython() is False
    monkeypatch.setattr(jit, "_SCIPY_CYTHON", ("scipy.linalg.no_such_module",))
    monkeypatch.delitem(sys.modules, "scipy.linalg")
    assert jit._preload_scipy_cython() is False
    assert "scipy.linalg.no_such_module" not in sys.modules


@needs_numba
def test_warm_compiles_the_check_and_csv_kernels_with_the_commands_types(monkeypatch):
    """warm() also compiles the limit check's pass and the CSV formatter, for the types the
    commands pass them (one signature each: a command after warm() compiles nothing)."""
    from hipcal import csvio, csvio_numba, limits, limits_numba

    jit.warm()
    m = default_machine()
    att = random_attitudes(20, seed=2)
    monkeypatch.setattr(limits, "_NUMBA_MIN", 1)
    limits.check_poses(m, None, att)
    assert csvio._format_compiled([np.ones(csvio._COMPILED_MIN_ROWS)], 10, None) is not None
    assert len(limits_numba.leg_usage.signatures) == 1
    assert len(csvio_numba.format_block.signatures) == 1


_ONE_SIGNATURE_CODE = """
import numpy as np
from hipcal import jit, kinematics, kinematics_numba, limits_numba
from hipcal.backend import compiled_kernels
from hipcal.compensate import command_modules
from hipcal.limits import check_poses
from hipcal.machine import default_machine
from hipcal.motion import random_attitudes
from hipcal.simulate import random_errors

jit.warm()
m = default_machine()
e = random_errors(m, seed=2)
att = np.asfortranarray(random_attitudes(64, seed=4))     # strided
att.flags.writeable = False                               # and read-only
with compiled_kernels():
    kinematics.inverse_kinematics(m, e, att[::2], platform=2, jacobian=True)
    cmd = command_modules(m, e, att, platform=1)
    check_poses(m, e, att, modules=cmd.modules, reached=cmd.reached, joints=cmd.q,
                legs=cmd.legs)
    both = command_modules(m, e, att[:8], platform="both")
    far = cmd.modules.copy()
    far[0] += (60.0, -60.0, 0.0)                          # the nested scheme's poses
    kinematics.forward_kinematics(m, e, far, platform=2, guess=att)
for k in (kinematics_numba._ik_numba, kinematics_numba._fk_joint_numba,
          kinematics_numba._fk_numba, kinematics_numba._other_start_numba,
          kinematics_numba._predicted_start_numba,
          limits_numba.leg_usage):
    print(k.__name__ if hasattr(k, "__name__") else k, len(k.signatures))
"""


@needs_numba
def test_the_library_calls_the_kernels_with_the_signatures_warm_compiles():
    """After ``python -m hipcal.jit``, IK (strided, read-only attitudes), the commands of
    one and both platforms, their check and FK's fallback scheme compile nothing more: one
    signature per kernel, so a user's first command never compiles (~20 s)."""
    out = subprocess.run([sys.executable, "-c", _ONE_SIGNATURE_CODE], capture_output=True,
                         text=True, check=True).stdout.split("\n")
    counts = dict(line.split() for line in out if line)
    assert counts == {"_ik_numba": "1", "_fk_joint_numba": "1", "_fk_numba": "1",
                      "_other_start_numba": "1", "_predicted_start_numba": "1",
                      "leg_usage": "1"}, counts


_DEPENDENT_KERNEL = """
import sys
from hipcal import jit
import helper_kernel

_njit = jit.Kernels(globals(), depends=("helper_kernel",), cache=True)

@_njit
def run(x):
    return helper_kernel.shift(x)

cached = jit.is_cached(_njit.load("run"))      # before the first call compiles or loads
print(cached, run(1.0))
"""


@needs_numba
def test_a_changed_dependency_makes_the_cache_stale(tmp_path):
    """numba keys its cache on the kernel's own file: the ``depends`` modules' source
    joins the key, so that an edit (or an upgrade) of chain.py alone is compiled, never
    loaded stale from the cache."""
    (tmp_path / "user_kernels.py").write_text(_DEPENDENT_KERNEL)
    # (no .pyc: the helper is rewritten within a second, at the same size; numba's cache
    # beside the file, where the test looks)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), SRC]),
               PYTHONDONTWRITEBYTECODE="1")
    env.pop("NUMBA_CACHE_DIR", None)

    def run(shift: str) -> list[str]:
        (tmp_path / "helper_kernel.py").write_text(
            f"from hipcal.jit import kernel\n\n@kernel\ndef shift(x):\n    return x + {shift}\n")
        return subprocess.run([sys.executable, str(tmp_path / "user_kernels.py")],
                              capture_output=True, text=True, env=env,
                              check=True).stdout.split()

    assert run("1.0") == ["False", "2.0"]         # compiled
    assert run("1.0") == ["True", "2.0"]          # loaded from the cache
    assert run("2.0") == ["False", "3.0"]         # the helper changed: compiled again
    assert list(tmp_path.glob("__pycache__/user_kernels.run-*.nbi"))


def test_sources_digest_is_that_of_the_sources_in_order(tmp_path, monkeypatch):
    """The digest of the modules' sources, read through their loaders: files, a zip
    import too; None (numba's key alone) where a module has no source."""
    import hashlib
    import zipfile

    chain_src = Path(sys.modules["hipcal.chain"].__file__).read_bytes()
    jit_src = Path(jit.__file__).read_bytes()
    assert jit._sources_digest(("hipcal.chain",)) == hashlib.sha256(chain_src).digest()
    assert (jit._sources_digest(("hipcal.jit", "hipcal.chain"))
            == hashlib.sha256(jit_src + chain_src).digest())
    source = "def shift(x):\n    return x + 1.0\n"
    with zipfile.ZipFile(tmp_path / "kernels.zip", "w") as z:
        z.writestr("zipped_helper.py", source)
    monkeypatch.syspath_prepend(str(tmp_path / "kernels.zip"))
    import zipped_helper  # noqa: F401 - imported from the zip

    try:
        assert (jit._sources_digest(("zipped_helper",))
                == hashlib.sha256(source.encode()).digest())
    finally:
        sys.modules.pop("zipped_helper", None)
    assert jit._sources_digest(("hipcal.chain", "sys")) is None      # a built-in: no source
    d = SimpleNamespace(_cache=SimpleNamespace(_cache_file=SimpleNamespace(_source_stamp=b"s")))
    jit._key_with_sources(d, b"digest")
    assert d._cache._cache_file._source_stamp == (b"s", b"digest")
    jit._key_with_sources(SimpleNamespace(), b"digest")       # no cache: nothing to do
    jit._key_with_sources(d, None)                            # no digest: unchanged
    assert d._cache._cache_file._source_stamp == (b"s", b"digest")
