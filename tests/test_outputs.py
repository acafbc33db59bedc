"""outputs: atomic files, special files, output checks, folder replacement, signals."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from hipcal import outputs
from hipcal.errors import InputError
from hipcal.outputs import (
    MANIFEST,
    TMP_TAG,
    atomic_write_bytes,
    atomic_write_many,
    check_folder,
    check_output,
    check_outputs,
    deferred_signals,
    recover_folder,
    write_folder,
)

ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
SRC = str(Path(__file__).resolve().parents[1] / "src")


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# ----------------------------------------------------------------------------------------
# files


def test_atomic_write_uses_a_recognisable_temp_in_the_same_folder(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append((Path(src), Path(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    atomic_write_bytes(tmp_path / "out.csv", b"a\n")
    (src, dst), = seen
    assert src.parent == dst.parent == tmp_path
    assert src.name.startswith(f".out.csv{TMP_TAG}{os.getpid()}-")
    assert (tmp_path / "out.csv").read_bytes() == b"a\n"
    assert _listing(tmp_path) == ["out.csv"]


def test_a_failed_write_leaves_the_old_file_and_no_temp(tmp_path, monkeypatch):
    target = tmp_path / "out.csv"
    target.write_text("old")

    def boom(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(target, b"new")
    assert target.read_text() == "old"
    assert _listing(tmp_path) == ["out.csv"]


def test_stale_temps_of_dead_processes_are_removed_live_ones_kept(tmp_path):
    dead = tmp_path / f".out.csv{TMP_TAG}{_dead_pid()}-abcd1234"
    live = tmp_path / f".out.csv{TMP_TAG}1-abcd1234"          # pid 1 is alive
    other = tmp_path / ".out.csv.backup"
    for p in (dead, live, other):
        p.write_text("x")
    atomic_write_bytes(tmp_path / "out.csv", b"new")
    assert not dead.exists() and live.exists() and other.exists()


def test_existing_file_keeps_its_mode(tmp_path):
    target = tmp_path / "run.csv"
    target.write_text("old")
    os.chmod(target, 0o640)
    atomic_write_bytes(target, b"new")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640


def test_symlink_to_a_regular_file_keeps_the_link(tmp_path):
    real = tmp_path / "real.csv"
    real.write_text("old")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    atomic_write_bytes(link, b"new")
    assert link.is_symlink() and real.read_text() == "new"


def _read_fifo(path: Path, got: list[bytes]) -> threading.Thread:
    def reader() -> None:
        with open(path, "rb") as fh:
            got.append(fh.read())

    t = threading.Thread(target=reader)
    t.start()
    return t


@pytest.mark.parametrize("via_symlink", [False, True])
def test_fifo_is_written_into_not_replaced(tmp_path, via_symlink):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    path = fifo
    if via_symlink:
        path = tmp_path / "link"
        path.symlink_to(fifo)
    assert check_output(path).kind == "stream"
    got: list[bytes] = []
    t = _read_fifo(fifo, got)
    atomic_write_bytes(path, b"through the pipe\n")
    t.join(5)
    assert got == [b"through the pipe\n"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    assert sorted(os.listdir(tmp_path)) == sorted({"pipe", path.name})


@pytest.mark.skipif(not ROOT, reason="mknod of a character device needs root")
def test_character_device_is_written_into_not_replaced(tmp_path):
    node = tmp_path / "mynull"
    try:
        os.mknod(node, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
    except OSError as exc:           # a container without CAP_MKNOD
        pytest.skip(f"mknod refused: {exc}")
    atomic_write_bytes(node, b"discarded")
    assert stat.S_ISCHR(os.stat(node).st_mode) and os.listdir(tmp_path) == ["mynull"]
    # Twice as two outputs of one command is fine for a null device.
    check_outputs({"-o": node, "--truth": node})


def test_proc_fd_symlink_is_a_stream(tmp_path):
    link = tmp_path / "stdout"
    link.symlink_to("/proc/self/fd/1")
    assert outputs.output_target(link).kind == "stream"


def test_directory_and_socket_are_refused(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        check_output(tmp_path)
    sock_path = tmp_path / "s.sock"
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(sock_path))
    try:
        with pytest.raises(InputError, match="s.sock.*is a socket"):
            atomic_write_bytes(sock_path, b"x")
    finally:
        s.close()


def test_parent_that_is_a_file_is_named(tmp_path):
    f = tmp_path / "passwd"
    f.write_text("x")
    with pytest.raises(InputError, match=r"passwd: is a file, not a folder"):
        check_output(f / "x.csv")


def test_missing_folder_and_proc_are_refused(tmp_path):
    with pytest.raises(InputError, match="nope: folder does not exist"):
        check_output(tmp_path / "nope" / "x.csv")
    with pytest.raises(InputError, match="/proc"):
        check_output("/proc/x.csv")


@pytest.mark.skipif(not ROOT or shutil.which("chattr") is None, reason="needs root and chattr")
def test_immutable_folder_is_caught_by_the_probe(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i not supported here")
    try:
        # Whether or not os.access sees the flag (it depends on the kernel), the probe does.
        with pytest.raises(InputError, match="ro: (folder is not writable|cannot write in)"):
            check_output(d / "x.csv")
    finally:
        subprocess.run(["chattr", "-i", str(d)], check=True)


@pytest.mark.skipif(not ROOT or shutil.which("chattr") is None, reason="needs root and chattr")
def test_immutable_file_is_refused_before_work(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("old")
    if subprocess.run(["chattr", "+i", str(f)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i not supported here")
    try:
        with pytest.raises(InputError, match="x.csv: is immutable"):
            check_output(f)
    finally:
        subprocess.run(["chattr", "-i", str(f)], check=True)


def test_outputs_must_differ_from_inputs_and_each_other(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text("")
    with pytest.raises(InputError, match=r"m.toml: is also the input --machine"):
        check_outputs({"-o": m}, {"--machine": m})
    # Another spelling of the same path, and a hard link (same inode).
    (tmp_path / "sub").mkdir()
    with pytest.raises(InputError, match="is also the input"):
        check_outputs([tmp_path / "sub" / ".." / "m.toml"], [m])
    hard = tmp_path / "hard.toml"
    os.link(m, hard)
    with pytest.raises(InputError, match="is also the input"):
        check_outputs([hard], [m])
    d = tmp_path / "d.csv"
    with pytest.raises(InputError, match=r"-o \(.*d.csv\) and --truth \(.*d.csv\) are the same"):
        check_outputs({"--truth": d, "-o": d})
    with pytest.raises(InputError, match="both write to standard output"):
        check_outputs({"-o": "-", "--plot": "-"})
    plan = check_outputs({"-o": d, "--plot": tmp_path / "d.png"}, {"input": "-"})
    assert [f[0] for f in plan.files] == ["-o", "--plot"]


def test_file_output_inside_an_output_folder_is_refused(tmp_path):
    (tmp_path / "cal").mkdir()
    with pytest.raises(InputError, match="inside the output folder"):
        check_outputs({"--summary": tmp_path / "cal" / "s.csv"}, folders={"--out": tmp_path /
                                                                           "cal"})


def test_atomic_write_many_writes_all_or_none(tmp_path, monkeypatch):
    a, b = tmp_path / "a.csv", tmp_path / "b.json"
    atomic_write_many({a: b"1", b: b"2"})
    assert a.read_bytes() == b"1" and b.read_bytes() == b"2"
    calls = []
    real = os.replace

    def second_fails(src, dst):
        calls.append(dst)
        if len(calls) == 1:
            real(src, dst)
            return
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(OSError):
        atomic_write_many({tmp_path / "c.csv": b"3", tmp_path / "d.csv": b"4"})
    assert _listing(tmp_path) == ["a.csv", "b.json", "c.csv"]   # no temp left


def test_deferred_signals_delivers_after_the_block():
    order = []
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            signal.raise_signal(signal.SIGINT)
            order.append("still running")
    assert order == ["still running"]


# ----------------------------------------------------------------------------------------
# folders


def _writer(*names: str, content: str = "new"):
    def write(tmp: Path) -> None:
        for n in names:
            (tmp / n).write_text(content)
    return write


def test_new_folder_gets_a_manifest(tmp_path):
    out = tmp_path / "cal"
    assert write_folder(out, _writer("model.json", "report.md")) == ["model.json", "report.md"]
    assert _listing(out) == [MANIFEST, "model.json", "report.md"]
    assert json.loads((out / MANIFEST).read_text())["files"] == ["model.json", "report.md"]
    assert _listing(tmp_path) == ["cal", f"cal/{MANIFEST}", "cal/model.json", "cal/report.md"]


def test_replacing_only_hipcal_files(tmp_path):
    out = tmp_path / "cal"
    write_folder(out, _writer("model.json", "old_only.png", content="old"))
    write_folder(out, _writer("model.json", "report.md"))
    assert _listing(out) == [MANIFEST, "model.json", "report.md"]
    assert (out / "model.json").read_text() == "new"


def test_foreign_files_are_refused_and_kept(tmp_path):
    out = tmp_path / "cal"
    write_folder(out, _writer("model.json", content="old"))
    (out / "thesis.tex").write_text("mine")
    with pytest.raises(InputError, match=r"cal: holds files hipcal did not write \(thesis.tex\)"):
        write_folder(out, _writer("model.json"))
    assert (out / "thesis.tex").read_text() == "mine"
    assert (out / "model.json").read_text() == "old"


def test_legacy_folder_without_manifest(tmp_path):
    out = tmp_path / "cal"
    out.mkdir()
    (out / "report.md").write_text("old")
    (out / "fig6_errors.png").write_text("old")
    write_folder(out, _writer("report.md"))
    assert _listing(out) == [MANIFEST, "report.md"]
    (out / "commands.csv").write_text("user")
    os.unlink(out / MANIFEST)
    with pytest.raises(InputError, match="commands.csv"):
        write_folder(out, _writer("report.md"))


def test_legacy_names_match_the_report():
    from hipcal.report import FIGURE_FILES

    assert set(FIGURE_FILES.values()) | {"model.json", "report.md", "report.html"} == \
        outputs.CALIBRATE_FILES


def test_input_inside_the_output_folder_is_refused(tmp_path):
    out = tmp_path / "cal"
    out.mkdir()
    data = out / "data.csv"
    data.write_text("x")
    with pytest.raises(InputError, match="the input .*data.csv is inside the output folder"):
        write_folder(out, _writer("model.json"), inputs=[data])
    assert data.read_text() == "x"


def test_out_dot_is_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_folder(".", _writer("model.json", content="old"))
    write_folder(".", _writer("model.json", "report.md"))
    assert _listing(tmp_path) == [MANIFEST, "model.json", "report.md"]
    assert Path.cwd() == tmp_path


def test_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "data.csv"
    f.write_text("x")
    with pytest.raises(InputError, match="data.csv: exists and is not a folder"):
        check_folder(f)


def test_failing_write_keeps_the_previous_output(tmp_path):
    out = tmp_path / "cal"
    write_folder(out, _writer("model.json", content="old"))

    def fail(tmp: Path) -> None:
        (tmp / "model.json").write_text("half")
        raise RuntimeError("solver blew up")

    with pytest.raises(RuntimeError):
        write_folder(out, fail)
    assert _listing(out) == [MANIFEST, "model.json"]
    assert (out / "model.json").read_text() == "old"
    with pytest.raises(RuntimeError):
        write_folder(tmp_path / "new", fail)
    assert _listing(tmp_path) == [p for p in _listing(tmp_path) if "hipcal-tmp" not in p]
    assert not (tmp_path / "new").exists()


def test_damaged_manifest_is_refused(tmp_path):
    out = tmp_path / "cal"
    out.mkdir()
    (out / MANIFEST).write_text("{")
    with pytest.raises(InputError, match="damaged"):
        check_folder(out)


def test_leftovers_of_an_older_hipcal_are_restored(tmp_path):
    old = tmp_path / ".cal.old-abcd1234"
    (old / "cal").mkdir(parents=True)
    (old / "cal" / "report.md").write_text("previous")
    (tmp_path / ".cal.tmp-efgh5678").mkdir()
    done = recover_folder(tmp_path / "cal")
    assert (tmp_path / "cal" / "report.md").read_text() == "previous"
    assert _listing(tmp_path) == ["cal", "cal/report.md"] and len(done) == 3


# ----------------------------------------------------------------------------------------
# interruption: real processes


_CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    from hipcal import outputs

    out, mode, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    if mode == "kill-at-replace":
        # SIGKILL on the n-th rename: every moment of the swap in turn.
        real, calls = os.replace, [0]
        def replace(src, dst):
            calls[0] += 1
            if calls[0] == n:
                os.kill(os.getpid(), signal.SIGKILL)
            real(src, dst)
        os.replace = replace

    def write(tmp):
        for name in ("model.json", "report.md", "fig.png"):
            (tmp / name).write_text("new " + name)
        if mode == "wait":
            print("ready", flush=True)
            time.sleep(30)

    try:
        with outputs.catch_signals():
            outputs.write_folder(out, write)
    except KeyboardInterrupt as exc:
        print(outputs.interrupted_message(exc), file=sys.stderr)
        sys.exit(getattr(exc, "exit_code", 130))
""")


def _child(out: Path, mode: str, n: int = 0) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=SRC)
    return subprocess.Popen([sys.executable, "-c", _CHILD, str(out), mode, str(n)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _previous(out: Path) -> None:
    write_folder(out, _writer("model.json", "report.md", "old.png", content="old"))


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_during_a_folder_write_leaves_the_previous_output(tmp_path, sig, code):
    out = tmp_path / "cal"
    _previous(out)
    before = {p: (out / p).read_text() for p in os.listdir(out)}
    p = _child(out, "wait")
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(sig)
    _, err = p.communicate(timeout=20)
    assert p.returncode == code
    assert err.strip().count("\n") == 0 and "interrupted" in err and "Traceback" not in err
    assert {p: (out / p).read_text() for p in os.listdir(out)} == before
    assert _listing(tmp_path) == sorted(["cal", *(f"cal/{n}" for n in before)])


def test_sigkill_at_every_rename_never_loses_the_previous_output(tmp_path):
    """Kill the writer at each os.replace of a folder replacement; the next run's
    recovery must bring back exactly the previous output (or, after the last step, the
    new one), and leave nothing of hipcal's behind."""
    old = None
    n = 1
    while True:
        out = tmp_path / f"cal{n}"
        _previous(out)
        old = {q: (out / q).read_text() for q in os.listdir(out)}
        p = _child(out, "kill-at-replace", n)
        p.communicate(timeout=30)
        if p.returncode == 0:
            break                       # n is past the last rename
        assert p.returncode == -signal.SIGKILL
        recover_folder(out)
        now = {q: (out / q).read_text() for q in os.listdir(out)}
        assert now == old, f"kill at rename {n}"
        n += 1
        assert n < 30
    assert n > 5                        # the swap's renames were all visited
    assert not [q for q in _listing(tmp_path) if ".hipcal-" in q and MANIFEST not in q]


def test_sigkill_while_writing_a_new_folder_is_cleaned_up(tmp_path):
    out = tmp_path / "new"
    p = _child(out, "wait")
    assert p.stdout.readline().strip() == "ready"
    p.kill()
    p.wait(10)
    assert [e for e in os.listdir(tmp_path) if e.startswith(f".new{TMP_TAG}")]
    time.sleep(0.05)
    write_folder(out, _writer("model.json"))
    assert _listing(tmp_path) == ["new", f"new/{MANIFEST}", "new/model.json"]


def test_atomic_output_gives_a_name_with_the_suffix(tmp_path):
    target = tmp_path / "a.gif"
    target.write_text("old")
    with outputs.atomic_output(target, suffix=".gif") as tmp:
        assert tmp.parent == tmp_path and tmp.name.endswith(".gif")
        assert tmp.name.startswith(f".a.gif{TMP_TAG}")
        tmp.write_text("new")
    assert target.read_text() == "new" and _listing(tmp_path) == ["a.gif"]
    with pytest.raises(KeyboardInterrupt), outputs.atomic_output(target) as tmp:
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert target.read_text() == "new" and _listing(tmp_path) == ["a.gif"]


def test_atomic_output_into_a_fifo(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    t = _read_fifo(fifo, got)
    with outputs.atomic_output(fifo, suffix=".gif") as tmp:
        assert tmp.parent != tmp_path
        tmp.write_bytes(b"GIF89a")
    t.join(5)
    assert got == [b"GIF89a"] and os.listdir(tmp_path) == ["pipe"]
    assert not tmp.exists()


# ----------------------------------------------------------------------------------------
# special files through the whole CLI


def _hipcal(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    return subprocess.run(["hipcal", *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.skipif(shutil.which("hipcal") is None, reason="console script not installed")
def test_cli_writes_into_fifo_char_device_and_proc_stdout(tmp_path):
    (tmp_path / "in.csv").write_text("L1_mm,L2_mm,L3_mm\n600,600,600\n")
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    t = _read_fifo(fifo, got)
    p = _hipcal(["fk", "in.csv", "-o", "pipe"], tmp_path)
    t.join(30)
    assert p.returncode == 0, p.stderr
    assert got and got[0].startswith(b"L1_mm,L2_mm,L3_mm,p1_alpha_deg")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    (tmp_path / "out").symlink_to("/proc/self/fd/1")
    p = _hipcal(["fk", "in.csv", "-o", "out"], tmp_path)
    assert p.returncode == 0 and p.stdout.startswith("L1_mm,L2_mm,L3_mm,p1_alpha_deg")
    assert (tmp_path / "out").is_symlink()
    if ROOT:
        node = tmp_path / "mynull"
        try:
            os.mknod(node, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        except OSError:
            return
        p = _hipcal(["fk", "in.csv", "-o", "mynull"], tmp_path)
        assert p.returncode == 0 and stat.S_ISCHR(os.stat(node).st_mode)
    assert sorted(os.listdir(tmp_path)) == sorted(["in.csv", "pipe", "out"] +
                                                  (["mynull"] if ROOT else []))


def test_atomic_write_of_chunks_writes_them_in_order_or_nothing(tmp_path):
    """Chunks are written one after the other; if producing one fails, the target keeps
    its old bytes and no temporary file is left."""
    target = tmp_path / "table.csv"
    atomic_write_bytes(target, (f"{k}\n".encode() for k in range(1000)))
    assert target.read_bytes() == b"".join(f"{k}\n".encode() for k in range(1000))

    def failing():
        yield b"half of a table\n"
        raise RuntimeError("formatting failed")

    with pytest.raises(RuntimeError):
        atomic_write_bytes(target, failing())
    assert target.read_bytes().startswith(b"0\n1\n") and len(target.read_bytes()) == 3890
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.csv"]
