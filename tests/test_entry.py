"""entry: the console-script entry point handles SIGINT/SIGTERM from the first instant."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[1] / "src")


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    env.pop("HIPCAL_DEBUG", None)
    return subprocess.Popen([sys.executable, "-c", "from hipcal.entry import run; run()",
                             *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def _wait_for_handler(p: subprocess.Popen, timeout: float = 30) -> None:
    """Wait until the child has replaced Python's SIGINT handler (SigCgt in /proc)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            status = Path(f"/proc/{p.pid}/status").read_text()
        except OSError:
            return
        caught = int(next(ln.split()[1] for ln in status.splitlines()
                          if ln.startswith("SigCgt")), 16)
        if caught & (1 << (signal.SIGTERM - 1)):
            return
        time.sleep(0.01)


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_imports_is_one_line(tmp_path, sig, code):
    p = _start(["fk", "-o", "out.csv"], tmp_path)
    _wait_for_handler(p)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert "interrupted" in err
    assert os.listdir(tmp_path) == []


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")
def test_sigterm_while_computing_leaves_nothing(tmp_path):
    # ~10 s of work (400,000 poses): the signal comes 1 s in, while it computes
    p = _start(["simulate", "--random-errors", "--poses", "random:400000", "-o", "d.csv"],
               tmp_path)
    _wait_for_handler(p)
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert os.listdir(tmp_path) == []


def test_main_returns_the_cli_exit_code(tmp_path, capsys):
    from hipcal.entry import main

    assert main(["fk", str(tmp_path / "nope.csv")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_console_script_is_the_entry_point():
    """pyproject names hipcal.entry:run, which installs the signal handlers before it
    imports numpy (issue 10); ``python -m hipcal.entry`` runs the same."""
    import tomllib

    root = Path(__file__).resolve().parents[1]
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["hipcal"] == "hipcal.entry:run"
    code = ("import sys, hipcal.entry; "
            "print(sorted(m for m in ('numpy', 'scipy', 'hipcal.cli') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
    p = subprocess.run([sys.executable, "-m", "hipcal.entry", "--version"],
                       capture_output=True, text=True)
    assert p.returncode == 0 and p.stdout.startswith("hipcal ")


def test_run_flushes_its_output_and_keeps_the_exit_code(tmp_path):
    # run() leaves without the interpreter's teardown: what the command printed must
    # still all arrive (the same as through the ordinary exit), and its exit code stand.
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg", COLUMNS="100")
    out = {}
    for how, code in (("run", "from hipcal.entry import run; run()"),
                      ("exit", "import sys; from hipcal.entry import main; sys.exit(main())")):
        p = subprocess.run([sys.executable, "-c", code, "calibrate", "--help"], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        out[how] = p.stdout
    assert out["run"] == out["exit"] and len(out["run"]) > 1000
    p = subprocess.run([sys.executable, "-c", "from hipcal.entry import run; run()", "fk",
                        "nope.csv"], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and "no such file" in p.stderr


def test_numpy_huge_page_advice_is_off_unless_the_user_set_it(tmp_path):
    """The console script turns numpy's transparent-huge-page advice off before numpy is
    imported (their first touch cost this VM 0.2-0.7 s a large command); a user's own
    setting stands."""
    from hipcal.entry import _numpy_environment

    env: dict[str, str] = {}
    _numpy_environment(env)
    assert env == {"NUMPY_MADVISE_HUGEPAGE": "0"}
    mine = {"NUMPY_MADVISE_HUGEPAGE": "1"}
    _numpy_environment(mine)
    assert mine == {"NUMPY_MADVISE_HUGEPAGE": "1"}
    # in the console script's process: set before numpy's import, so numpy reads it
    # (numpy's private setter answers the state numpy read from the environment)
    code = ("from hipcal import entry; entry._numpy_environment(); import importlib; "
            "import numpy as np; m = importlib.import_module('numpy._core.multiarray' if "
            "hasattr(np, '_core') else 'numpy.core.multiarray'); "
            "print(m._set_madvise_hugepage(False))")
    for given, expect in ((None, "False"), ("1", "True")):
        env = dict(os.environ, PYTHONPATH=SRC)
        env.pop("NUMPY_MADVISE_HUGEPAGE", None)
        if given is not None:
            env["NUMPY_MADVISE_HUGEPAGE"] = given
        p = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, timeout=60, check=True)
        assert p.stdout.split("\n")[0] == expect
    p = subprocess.run([sys.executable, "-c", "import sys; import hipcal.entry; "
                        "print('numpy' in sys.modules)"], env=dict(os.environ, PYTHONPATH=SRC),
                       capture_output=True, text=True, timeout=60, check=True)
    assert p.stdout.strip() == "False"            # the entry imports no numpy before run()
