"""The bad-input corpus (issue 10): the whole CLI, as the ``hipcal`` console script runs it.

Each case is a command line run in a fresh folder, with the expected exit code and a
fragment of the one line on stderr. Every case must exit with its code, print exactly
one line on stderr (none on success) and no traceback, and on exit 2 write nothing:
the listing of the run folder and of the corpus is the same before and after.

The files are in tests/corpus/ (``{c}`` in a command line); ``{w}`` is the run folder.
Every case runs in process through :func:`hipcal.entry.main`, the console script's own
function, as a fresh ``hipcal`` process would run it (:func:`run_case_in_process`: its
folder as the working directory, stdin from the file or /dev/null, stdout and stderr
captured, warnings and log records printed to stderr as Python prints them, an escaping
exception as its traceback). The cases of :data:`CONSOLE_IDS`, one of each kind of exit,
also run through the real console script in subprocesses (each hipcal start costs ~1 s
of imports; issue 13), and their outcomes equal the in-process ones.

Swapped ``p1_*``/``p2_*`` columns are not a corpus case: they cannot be detected from
the data (tests/test_estimators.py shows the swapped fit is as good, the platforms'
errors relabelled; docs/formats.md tells the user).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import shlex
import shutil
import subprocess
import sys
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

CORPUS = Path(__file__).parent / "corpus"
SRC = str(Path(__file__).resolve().parents[1] / "src")


@dataclass(frozen=True)
class Case:
    """One command line: ``args`` (``{c}`` corpus, ``{w}`` run folder), the exit code, a
    fragment of stderr; ``stdin`` a corpus file name; ``setup`` copies corpus files into
    the run folder first (name -> corpus name) or makes folders (name -> None)."""

    id: str
    args: str
    code: int
    fragment: str = ""
    stdin: str | None = None
    setup: tuple[tuple[str, str | None], ...] = ()


FK = "fk {c}/fk_ok.csv -o out.csv"

CASES: list[Case] = [
    # CSV tables (fk reads one; the table reader is shared by every command)
    Case("csv-ok", FK, 0),
    Case("csv-cr-only-line-ends", "fk {c}/cr_only.csv -o out.csv", 0),
    Case("csv-bom", "fk {c}/bom.csv -o out.csv", 0),
    Case("csv-bom-on-stdin", "fk - -o out.csv", 0, stdin="bom.csv"),
    Case("csv-empty", "fk {c}/empty.csv -o out.csv", 2, "empty.csv: empty file"),
    Case("csv-header-only", "fk {c}/header_only.csv -o out.csv", 2, "no data rows"),
    Case("csv-headerless", "fk {c}/headerless.csv -o out.csv", 2,
         "headerless.csv: the first line must be a header"),
    Case("csv-european", "fk {c}/european.csv -o out.csv", 2, "separated by ';'"),
    Case("csv-nan", "fk {c}/nan_cell.csv -o out.csv", 2,
         "nan_cell.csv, row 1, column 'L2_mm': expected a finite number, got 'nan'"),
    Case("csv-1e300", "fk {c}/huge_number.csv -o out.csv", 2,
         "row 1, column 'L2_mm': the number '1e300' is out of range"),
    Case("csv-text", "fk {c}/text_cell.csv -o out.csv", 2, "expected a number, got 'abc'"),
    Case("csv-ragged", "fk {c}/ragged.csv -o out.csv", 2, "row 1: 4 cells, the header has 3"),
    Case("csv-duplicate-column", "fk {c}/dup_header.csv -o out.csv", 2, "duplicate column"),
    Case("csv-nul-bytes", "fk {c}/nul.csv -o out.csv", 2, "NUL"),
    Case("csv-blank-lines-count-as-rows", "fk {c}/blank_lines.csv -o out.csv", 2,
         "row 3, column 'L3_mm'"),
    Case("csv-missing-column", "fk {c}/missing_column.csv -o out.csv", 2,
         "missing column(s) L3_mm"),
    Case("csv-binary", "fk {c}/random.bin -o out.csv", 2, "not a text"),
    Case("csv-cell-of-200000-characters", "fk {w}/long.csv -o out.csv", 2,
         "longer than 131072 characters", setup=(("long.csv", "@long"),)),
    Case("csv-unterminated-quote", "fk {c}/unterminated_quote.csv -o out.csv", 2,
         "1 cells, the header has 3"),
    Case("csv-missing-file", "fk {c}/nope.csv -o out.csv", 2, "nope.csv: no such file"),
    Case("csv-directory", "fk {c} -o out.csv", 2, "is a directory"),
    Case("csv-ik-ok", "ik {c}/ik_ok.csv -o out.csv", 0),
    Case("csv-ik-1e300", "ik {c}/ik_huge.csv -o out.csv", 2,
         "column 'gamma_deg': the number '1e300' is out of range"),
    Case("csv-dataset-group-1e300", "calibrate {c}/group_1e300.csv --out cal", 2,
         "row 1, column 'group': the integer '1e300' is too large"),
    # machine TOML
    Case("toml-bom", "fk --machine {c}/machine_bom.toml {c}/fk_ok.csv -o out.csv", 0),
    Case("toml-malformed", "fk --machine {c}/machine_malformed.toml " + FK[3:], 2,
         "machine_malformed.toml: not valid TOML"),
    Case("toml-ra-1e-9", "fk --machine {c}/machine_ra_denormal.toml " + FK[3:], 2,
         "key [geometry] ra_mm: must be a positive length in mm between 1 and"),
    Case("toml-length-1e300", "fk --machine {c}/machine_1e300.toml " + FK[3:], 2,
         "key [geometry] l_mm"),
    Case("toml-huge-integer", "fk --machine {c}/machine_huge_int.toml " + FK[3:], 2,
         "key [geometry] l_mm: the number"),
    Case("toml-bool-length", "fk --machine {c}/machine_bool.toml " + FK[3:], 2,
         "key [geometry] l_mm: expected a number, got True"),
    Case("toml-min-condition-nan", "fk --machine {c}/machine_mci_nan.toml " + FK[3:], 2,
         "key [limits] min_condition_inverse: must be a number between 0 and 1"),
    Case("toml-min-condition-negative", "fk --machine {c}/machine_mci_negative.toml " + FK[3:],
         2, "[limits] min_condition_inverse"),
    Case("toml-min-condition-2", "fk --machine {c}/machine_mci_2.toml " + FK[3:], 2,
         "[limits] min_condition_inverse"),
    Case("toml-socket-axes-strings", "fk --machine {c}/machine_socket_strings.toml " + FK[3:],
         2, "key [limits] socket_axes: expected 3 axes of 3 numbers each, got '0'"),
    Case("toml-socket-axes-inf", "fk --machine {c}/machine_socket_inf.toml " + FK[3:], 2,
         "key [limits] socket_axes: socket axes must be finite"),
    Case("toml-all-joints-at-one-point", "show --machine {c}/machine_one_point.toml -o s.png",
         2, "[geometry] ra_mm"),
    Case("toml-rb-tiny", "identifiability --machine {c}/machine_rb_tiny.toml", 2,
         "key [geometry] rb_mm: 3 mm puts the joints (almost) on the Z axis"),
    Case("toml-colinear-modules", "show --machine {c}/machine_colinear.toml -o s.png", 2,
         "[geometry] beta_o_deg: modules 1 and 2 are 0 deg apart"),
    Case("toml-prior-1e-300", "identifiability --machine {c}/machine_prior_denormal.toml", 2,
         "key [priors] length_mm: prior std must be between"),
    # model JSON
    Case("json-ok", "fk --model {c}/model_ok.json {c}/fk_ok.csv -o out.csv", 0),
    Case("json-dl-minus-328", "fk --model {c}/model_dl_-328.json " + FK[3:], 2,
         "column 'dl_11': -328 mm is not a small error"),
    Case("json-dl-minus-400-simulate",
         "simulate --errors {c}/model_dl_-400.json --poses random:3 -o d.csv", 2,
         "model_dl_-400.json, column 'dl_11': -400 mm is not a small error"),
    Case("json-version-true", "fk --model {c}/model_version_true.json " + FK[3:], 2,
         'unsupported "version" True'),
    Case("json-machine-null", "fk --model {c}/model_machine_null.json " + FK[3:], 2,
         '"machine" must be an object'),
    Case("json-machine-list", "show --model {c}/model_machine_list.json -o s.png", 2,
         '"machine" must be an object'),
    Case("json-deep-nesting", "fk --model {c}/model_deep.json " + FK[3:], 2, "nested deeper"),
    Case("json-malformed", "fk --model {c}/model_malformed.json " + FK[3:], 2,
         "not valid JSON"),
    Case("json-huge-integer", "fk --model {c}/model_huge_int.json " + FK[3:], 2,
         "5000 digits is too large"),
    Case("json-nan-token", "fk --model {c}/model_nan.json " + FK[3:], 2,
         "column 'dl_11': expected a finite number, got NaN"),
    Case("json-min-condition-nan", "fk --model {c}/model_mci_nan.json " + FK[3:], 2,
         "[limits] min_condition_inverse"),
    Case("json-socket-axes-inf", "simulate --errors {c}/model_socket_inf.json --poses random:3 "
         "-o d.csv", 2, "[limits] socket_axes"),
    Case("json-not-an-object", "fk --model {c}/model_list.json " + FK[3:], 2,
         "expected a JSON object, got a list"),
    # outputs
    Case("out-parent-is-a-file", "fk {c}/fk_ok.csv -o {c}/fk_ok.csv/x.csv", 2,
         "fk_ok.csv: is a file, not a folder"),
    Case("out-in-proc", "fk {c}/fk_ok.csv -o /proc/x.csv", 2, "/proc"),
    Case("out-is-a-directory", "fk {c}/fk_ok.csv -o sub", 2, "sub: is a directory",
         setup=(("sub", None),)),
    Case("out-folder-missing", "fk {c}/fk_ok.csv -o nope/x.csv", 2,
         "nope: folder does not exist"),
    Case("out-dev-null", "fk {c}/fk_ok.csv -o /dev/null", 0),
    # outputs checked together before computing (cli/ through outputs.check_outputs)
    Case("out-equals-machine-input",
         "simulate --random-errors --poses random:3 --machine m.toml -o m.toml", 2,
         "is also the input", setup=(("m.toml", "machine_bom.toml"),)),
    Case("out-dataset-equals-truth",
         "simulate --random-errors --poses random:3 -o d.csv --truth d.csv", 2,
         "are the same file"),
    Case("out-csv-equals-plot", "trajectory -o same.png --plot same.png", 2,
         "are the same file"),
    Case("out-equals-input", "fk in.csv -o in.csv", 2, "is also the input",
         setup=(("in.csv", "fk_ok.csv"),)),
    Case("out-calibrate-folder-with-user-files",
         "calibrate --out cal", 2, "holds files hipcal did not write (thesis.tex)",
         setup=(("cal", None), ("cal/report.md", "fk_ok.csv"),
                ("cal/thesis.tex", "fk_ok.csv"))),
    Case("out-calibrate-input-inside-out", "calibrate cal/data.csv --out cal", 2,
         "is inside the output folder",
         setup=(("cal", None), ("cal/report.md", "fk_ok.csv"),
                ("cal/data.csv", "swapped_platforms.csv"))),
    # show writes the format the extension names (png, pdf, svg) or refuses
    Case("out-show-pdf-name", "show -o m.pdf", 0),
    Case("out-show-unknown-format", "show -o m.jpg", 2, "cannot write a .jpg figure"),
    # options: ranges checked at parse time, naming the option
    Case("opt-seed-negative-plan", "plan --groups 3 --seed -1 -o p.csv", 2, "--seed"),
    Case("opt-seed-negative-simulate", "simulate --random-errors --seed -1 -o d.csv", 2,
         "--seed"),
    Case("opt-seed-negative-identifiability", "identifiability --poses random:12 --seed -1",
         2, "--seed"),
    Case("opt-noise-negative", "identifiability --poses random:12 --noise-deg -1", 2,
         "--noise-deg"),
    Case("opt-noise-inf", "identifiability --poses random:12 --noise-deg inf", 2,
         "--noise-deg"),
    Case("opt-noise-zero", "identifiability --poses random:12 --noise-deg 0", 2,
         "--noise-deg"),
    Case("opt-noise-denormal-calibrate", "calibrate --noise-deg 1e-300", 2, "--noise-deg"),
    Case("opt-noise-denormal-plan", "plan --noise-deg 1e-300", 2, "--noise-deg"),
    Case("opt-fps-tiny", "animate --fps 1e-300 -o a.gif", 2, "--fps"),
    Case("opt-fps-huge", "animate --fps 1e4 -o a.gif", 2, "--fps"),
    Case("opt-rate-huge-check", "check --rate-hz 1e7", 2,
         "--rate-hz 1e+07 gives 1e+07 samples"),
    Case("opt-rate-huge-trajectory", "trajectory --rate-hz 1e7 -o t.csv", 2,
         "at most 1,000,000 samples"),
    Case("opt-paper-iterations", "calibrate --paper-iterations 100000", 2,
         "--paper-iterations"),
    Case("opt-mistyped-suggests", "fk --outptu x.csv", 2, "did you mean --output?"),
    # limits: exit 3, the exceeded limit named per row
    Case("ik-beyond-stroke-exit-3",
         "ik {c}/ik_ok.csv --machine {c}/machine_short_stroke.toml -o o.csv", 3,
         "ik_ok.csv, row 1"),
    # datasets: plausibility and row numbers
    Case("csv-sigma-denormal", "calibrate {c}/sigma_denormal.csv --out cal", 2,
         "column 'sigma_deg': sigma_deg must be at least 1e-06 deg"),
    Case("csv-reference-rows-only", "calibrate {c}/reference_only.csv --out cal", 2,
         "every row is a reference row"),
    Case("csv-blank-line-rows-in-dataset",
         "calibrate {c}/dataset_blank_lines.csv --out cal", 2,
         "row 3, column 'reference'"),
    # kinematics
    Case("fk-outside-the-stroke", "fk {c}/beyond_stroke.csv -o out.csv", 2,
         "row 1, column 'L1_mm': 900 mm is outside the stroke 450–800 mm"),
]


#: Cases of the same class as one in CASES (and each a named in-process test in
#: test_input_validation.py / test_csvio_input.py): not run by pytest, to keep the
#: suite's time (each start of hipcal costs about a second of CPU);
#: ``python tests/test_corpus.py extra`` runs them.
EXTRA_IDS = frozenset({
    "csv-bom", "csv-header-only", "csv-duplicate-column", "csv-missing-column",
    "csv-unterminated-quote", "csv-directory", "csv-ik-ok", "toml-length-1e300",
    "toml-bool-length", "toml-min-condition-negative", "toml-min-condition-2",
    "toml-socket-axes-inf",
    "toml-all-joints-at-one-point", "toml-prior-1e-300", "json-ok", "json-machine-list",
    "json-malformed", "json-min-condition-nan", "json-socket-axes-inf", "json-not-an-object",
    "out-is-a-directory", "out-folder-missing", "opt-noise-inf", "opt-noise-zero",
    "opt-seed-negative-identifiability", "opt-noise-denormal-plan", "opt-fps-tiny"})
EXTRA = [c for c in CASES if c.id in EXTRA_IDS]
CASES = [c for c in CASES if c.id not in EXTRA_IDS]

#: Cases also run through the console script: success with an output file, success on
#: a real stdin pipe, a bad cell (exit 2), a calibrate refusal with files in the folder
#: (exit 2, nothing written), a mistyped option (argparse, exit 2), a limit (exit 3).
CONSOLE_IDS = ("csv-ok", "csv-bom-on-stdin", "csv-nan", "out-calibrate-folder-with-user-files",
               "opt-mistyped-suggests", "ik-beyond-stroke-exit-3")


def _prepare(case: Case, work: Path) -> None:
    for name, src in case.setup:
        dest = work / name
        if src is None:
            dest.mkdir(parents=True, exist_ok=True)
        elif src == "@long":
            dest.write_text('L1_mm,L2_mm,L3_mm\n"' + "6" * 200_000 + '",600,600\n')
        else:
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(CORPUS / src, dest)


def _listing(folder: Path) -> dict[str, tuple[int, int]]:
    # A folder's mtime is left out: the writability probe (a file created and removed
    # before computing) changes it without writing anything.
    return {str(p.relative_to(folder)): (p.stat().st_size,
                                         0 if p.is_dir() else p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*"))}


@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str
    before: dict
    after: dict
    corpus_changed: bool


def run_case(case: Case, work: Path, timeout: float = 120) -> Outcome:
    """Run one case in ``work`` (created) through the console script."""
    work.mkdir(parents=True, exist_ok=True)
    _prepare(case, work)
    before = _listing(work)
    corpus_before = _listing(CORPUS)
    argv = ["hipcal", *shlex.split(case.args.format(c=CORPUS, w=work))]
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    env.pop("HIPCAL_DEBUG", None)
    stdin = open(CORPUS / case.stdin, "rb") if case.stdin else subprocess.DEVNULL
    try:
        p = subprocess.run(argv, cwd=work, stdin=stdin, capture_output=True, text=True,
                           env=env, timeout=timeout)
    finally:
        if case.stdin:
            stdin.close()
    return Outcome(p.returncode, p.stdout, p.stderr, before, _listing(work),
                   _listing(CORPUS) != corpus_before)


def _std_stream(data: io.BufferedIOBase) -> io.TextIOWrapper:
    """A text stream as Python sets up sys.stdin/stdout/stderr on POSIX (UTF-8 here,
    lines split at "\\n" only)."""
    return io.TextIOWrapper(data, encoding="utf-8", newline="\n", write_through=True)


def _text(stream: io.TextIOWrapper) -> str:
    stream.flush()
    return stream.buffer.getvalue().decode("utf-8")


@contextlib.contextmanager
def _as_a_fresh_process(stderr: io.TextIOWrapper):
    """Warnings and log records reach ``stderr`` as in a fresh interpreter: the default
    warning filters and printing (pytest records warnings instead), and records of level
    WARNING and above as ``logging.lastResort`` prints them (pytest's handlers on the root
    logger would take them)."""
    def show(message, category, filename, lineno, file=None, line=None):
        stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    root = logging.getLogger()
    handler = logging.StreamHandler(stderr)
    handler.setLevel(logging.WARNING)
    level = root.level
    with warnings.catch_warnings():
        warnings.resetwarnings()
        for category in (DeprecationWarning, PendingDeprecationWarning, ImportWarning,
                         ResourceWarning):
            warnings.filterwarnings("ignore", category=category)
        warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
        warnings.showwarning = show
        root.addHandler(handler)
        root.setLevel(logging.WARNING)
        try:
            yield
        finally:
            root.removeHandler(handler)
            root.setLevel(level)


def run_case_in_process(case: Case, work: Path) -> Outcome:
    """Run one case in ``work`` (created) through :func:`hipcal.entry.main`, as the console
    script would: ``work`` the working directory, stdin the case's file (else /dev/null),
    HIPCAL_DEBUG unset; an exception that escapes is printed as its traceback, exit 1."""
    from hipcal.entry import main

    work.mkdir(parents=True, exist_ok=True)
    _prepare(case, work)
    before = _listing(work)
    corpus_before = _listing(CORPUS)
    argv = shlex.split(case.args.format(c=CORPUS, w=work))
    stdout, stderr = _std_stream(io.BytesIO()), _std_stream(io.BytesIO())
    source = CORPUS / case.stdin if case.stdin else Path(os.devnull)
    with (pytest.MonkeyPatch.context() as mp, _std_stream(open(source, "rb")) as stdin,
          _as_a_fresh_process(stderr)):
        mp.chdir(work)
        mp.delenv("HIPCAL_DEBUG", raising=False)
        mp.setattr(sys, "stdin", stdin)
        mp.setattr(sys, "stdout", stdout)
        mp.setattr(sys, "stderr", stderr)
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if not isinstance(exc.code, int | None):
                print(exc.code, file=stderr)
        except BaseException:       # what a process would print before dying: a traceback
            traceback.print_exc(file=stderr)
            code = 1
    return Outcome(code, _text(stdout), _text(stderr), before, _listing(work),
                   _listing(CORPUS) != corpus_before)


def check_outcome(case: Case, out: Outcome) -> None:
    err = out.stderr
    assert "Traceback" not in err, err
    assert out.code == case.code, f"{case.id}: exit {out.code}, expected {case.code}: {err}"
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if case.code == 0:
        assert lines == [] or all(ln.startswith("hipcal: note:") for ln in lines), err
    elif case.code == 3:    # a limit exceeded: one line per limit, then what was not done
        assert lines and all(ln.startswith("hipcal: ") for ln in lines), err
        assert case.fragment in err, f"{case.id}: {case.fragment!r} not in {err!r}"
    else:
        assert len(lines) == 1, f"{case.id}: {len(lines)} lines on stderr:\n{err}"
        assert lines[0].startswith("hipcal: error: "), lines[0]
        assert case.fragment in lines[0], f"{case.id}: {case.fragment!r} not in {lines[0]!r}"
        assert "internal error" not in lines[0]
    if case.code == 2:
        assert out.after == out.before, f"{case.id}: files written on exit 2"
    assert not out.corpus_changed, f"{case.id}: the corpus was modified"


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict[str, Outcome]:
    """Every case, in process (one after the other: each changes the working directory)."""
    base = tmp_path_factory.mktemp("corpus")
    return {c.id: run_case_in_process(c, base / c.id) for c in CASES}


@pytest.fixture(scope="module")
def console_outcomes(tmp_path_factory) -> dict[str, Outcome]:
    """The :data:`CONSOLE_IDS` cases through the console script, in parallel."""
    if shutil.which("hipcal") is None:
        pytest.skip("the hipcal console script is not installed")
    base = tmp_path_factory.mktemp("console")
    todo = [c for c in CASES if c.id in CONSOLE_IDS]
    with ThreadPoolExecutor(max_workers=len(todo)) as pool:
        futures = {c.id: pool.submit(run_case, c, base / c.id) for c in todo}
        return {k: f.result() for k, f in futures.items()}


def test_case_ids_are_unique():
    ids = [c.id for c in CASES + EXTRA]
    assert len(ids) == len(set(ids))
    assert len(EXTRA) == len(EXTRA_IDS)
    assert set(CONSOLE_IDS) <= {c.id for c in CASES}
    assert {c.code for c in CASES if c.id in CONSOLE_IDS} == {0, 2, 3}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_corpus_case(case: Case, outcomes: dict[str, Outcome]) -> None:
    check_outcome(case, outcomes[case.id])


CONSOLE = [c for c in CASES if c.id in CONSOLE_IDS]


@pytest.mark.parametrize("case", CONSOLE, ids=[c.id for c in CONSOLE])
@pytest.mark.slow
def test_corpus_case_through_the_console_script(case: Case, outcomes, console_outcomes):
    """The real console script: the same checks, and the same exit code, output, stderr
    (run folder named alike) and files as in process."""
    got = console_outcomes[case.id]
    check_outcome(case, got)
    mine = outcomes[case.id]
    assert got.code == mine.code
    assert _unfold(got) == _unfold(mine)
    assert got.before.keys() == mine.before.keys() and got.after.keys() == mine.after.keys()


def _unfold(out: Outcome) -> tuple[str, str]:
    # The run folders differ (console/<id>, corpus/<id>): named alike.
    return tuple(re.sub(r"\S*/(corpus|console)\d*/", "<base>/", t)
                 for t in (out.stdout, out.stderr))


def test_in_process_run_reports_a_traceback_and_warnings_as_a_process_would(tmp_path,
                                                                           monkeypatch):
    """What the in-process runner is trusted for: an escaping exception shows up as its
    traceback (exit 1), a warning and a logged warning as lines on stderr, and stdin is
    /dev/null unless a case names a file."""
    # hipcal.entry.main calls hipcal.cli.main, looked up at each call
    import hipcal.cli as cli

    def boom(argv=None):
        raise ZeroDivisionError("x")

    monkeypatch.setattr(cli, "main", boom)
    out = run_case_in_process(Case("boom", "fk x.csv", 1), tmp_path / "a")
    assert out.code == 1 and "Traceback" in out.stderr and "ZeroDivisionError" in out.stderr

    def noisy(argv=None):
        warnings.warn("careful", UserWarning, stacklevel=1)
        logging.getLogger("hipcal.x").warning("logged")
        logging.getLogger("hipcal.x").info("not shown")
        print(repr(sys.stdin.read()))
        return 0

    monkeypatch.setattr(cli, "main", noisy)
    out = run_case_in_process(Case("noisy", "fk x.csv", 0), tmp_path / "b")
    assert out.code == 0 and out.stdout == "''\n"
    lines = out.stderr.splitlines()
    assert "UserWarning: careful" in lines[0] and "logged" in lines
    assert "not shown" not in out.stderr
    with pytest.raises(AssertionError):
        check_outcome(Case("noisy", "fk x.csv", 0), out)


def test_corpus_success_cases_write_their_output(outcomes):
    for case in CASES:
        if case.code == 0 and "-o out.csv" in case.args:
            assert "out.csv" in outcomes[case.id].after, case.id


if __name__ == "__main__":
    # python tests/test_corpus.py [extra]: run the cases (or the extra ones) and print
    # what each does today.
    import tempfile

    todo = {"extra": EXTRA}.get(
        (sys.argv[1:] or [""])[0], CASES)
    base = Path(tempfile.mkdtemp())
    def attempt(c: Case) -> tuple[Case, Outcome | None]:
        try:
            return c, run_case(c, base / c.id, timeout=60)
        except subprocess.TimeoutExpired:
            return c, None

    with ThreadPoolExecutor(max_workers=3) as pool:
        res = list(pool.map(attempt, todo))
    for c, o in res:
        if o is None:
            print(f"{c.id:42s} no exit in 60 s")
            continue
        try:
            check_outcome(c, o)
            status = "ok"
        except AssertionError as exc:
            status = f"FAIL {str(exc).splitlines()[0][:160]}"
        print(f"{c.id:42s} exit {o.code}: {status}")
