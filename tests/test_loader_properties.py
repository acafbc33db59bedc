"""Property tests of the loaders (issue 10): any input gives a value or an InputError
(exit 2), never another exception (exit 1); the CLI on random files exits 0/2/3, never
1, and writes nothing on 2."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hipcal.csvio import read_table
from hipcal.data import read_dataset
from hipcal.errors import InputError
from hipcal.machine import read_machine
from hipcal.model import Model, read_model

SRC = str(Path(__file__).resolve().parents[1] / "src")
FAST = settings(max_examples=35, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

CELLS = st.one_of(
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e300", "-1e300", "1e-300", "-0",
                     "0", "1", "2", "1,5", "abc", '"q"', "1_000", "0x10", "\u00a0", "1e12",
                     "9" * 40, "\ufeff", "-", "+", ".", "1.5.2"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10 ** 30), max_value=10 ** 30).map(str),
)
DATASET_COLUMNS = ["group", "L1_mm", "L2_mm", "L3_mm", "p1_alpha_deg", "p1_beta_deg",
                   "p1_gamma_deg", "p2_alpha_deg", "p2_beta_deg", "p2_gamma_deg", "repeat",
                   "t_s", "run", "reference", "sigma_deg", "note"]


def _loads(fn, *args) -> None:
    try:
        fn(*args)
    except InputError as exc:
        assert exc.message and "\n" not in exc.message


@st.composite
def csv_text(draw) -> str:
    cols = draw(st.lists(st.sampled_from(DATASET_COLUMNS), min_size=1, max_size=12))
    n = draw(st.integers(0, 6))
    rows = [[draw(CELLS) for _ in cols] for _ in range(n)]
    if draw(st.booleans()) and rows:
        rows[draw(st.integers(0, n - 1))].append(draw(CELLS))      # a ragged row
    sep = draw(st.sampled_from([",", ",", ",", ";"]))
    end = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    lines = [sep.join(cols)] + [sep.join(r) for r in rows]
    if draw(st.booleans()):
        lines.insert(draw(st.integers(0, len(lines))), "")
    return draw(st.sampled_from(["", "\ufeff"])) + end.join(lines) + end


@st.composite
def dataset_text(draw) -> str:
    """A mostly well-formed dataset with some cells from CELLS."""
    two = draw(st.booleans())
    cols = DATASET_COLUMNS[:10 if two else 7]
    if draw(st.booleans()):
        cols = cols + draw(st.lists(st.sampled_from(DATASET_COLUMNS[10:]), unique=True))
    n = draw(st.integers(1, 6))
    rows = []
    for k in range(n):
        row = []
        for c in cols:
            if draw(st.integers(0, 9)) == 0:
                row.append(draw(CELLS))
            elif c == "group":
                row.append(str(k // 2 + 1))
            elif c.startswith("L"):
                row.append(f"{draw(st.floats(400, 850)):.3f}")
            elif c in ("repeat", "run"):
                row.append(str(k % 2 + 1))
            elif c == "reference":
                row.append(draw(st.sampled_from(["0", "1", ""])))
            elif c == "sigma_deg":
                row.append(draw(st.sampled_from(["0.01", "", "0", "1e-300"])))
            else:
                row.append(f"{draw(st.floats(-40, 40)):.4f}")
        rows.append(row)
    return "\n".join([",".join(cols)] + [",".join(r) for r in rows]) + "\n"


@FAST
@given(text=csv_text())
def test_read_table_on_csv_like_text(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text, encoding="utf-8", newline="")
    _loads(read_table, p)


@FAST
@given(text=st.one_of(csv_text(), dataset_text()), platforms=st.sampled_from([None, 1, 2]))
def test_read_dataset_gives_a_dataset_or_an_input_error(tmp_path, text, platforms):
    p = tmp_path / "d.csv"
    p.write_text(text, encoding="utf-8", newline="")
    _loads(read_dataset, p, platforms)


TOML_VALUES = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e300", "1e-300", "0", "-1", "true", '"abc"',
                     "[]", "[1, 2]", '["a", "b", "c"]', "[nan, 1, 2]", "[[0, 0, 1], [0, 0, 1]]",
                     "[[0, 0, 1], [0, 0, 1], [0, 0, 1]]", "9" * 50, "{a = 1}", "1979-05-27"]),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.integers(-(10 ** 6), 10 ** 6).map(str),
    st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=4).map(
        lambda v: "[" + ", ".join(map(repr, v)) + "]"),
)
TOML_KEYS = {"geometry": ["l_mm", "ra_mm", "rb_mm", "h_mm", "beta_o_deg", "alpha_o_deg",
                          "slider_spacing_mm", "slider_below", "s_joint_limit_deg", "extra"],
             "priors": ["length_mm", "angle_deg"],
             "limits": ["stroke_mm", "velocity_mm_s", "acceleration_mm_s2", "u_joint_limit_deg",
                        "socket_axes", "min_condition_inverse"]}


@st.composite
def toml_text(draw) -> str:
    lines = []
    for table, keys in TOML_KEYS.items():
        chosen = draw(st.lists(st.sampled_from(keys), unique=True, max_size=4))
        if chosen or draw(st.booleans()):
            lines.append(f"[{table}]")
            lines += [f"{k} = {draw(TOML_VALUES)}" for k in chosen]
    return draw(st.sampled_from(["", "\ufeff"])) + "\n".join(lines) + "\n"


@FAST
@given(text=toml_text())
def test_read_machine_gives_a_machine_or_an_input_error(tmp_path, text):
    p = tmp_path / "m.toml"
    p.write_text(text, encoding="utf-8")
    _loads(read_machine, p)


@FAST
@given(data=st.binary(max_size=400))
def test_every_loader_on_random_bytes(tmp_path, data):
    p = tmp_path / "x"
    p.write_bytes(data)
    for reader in (read_table, read_dataset, read_machine, read_model):
        _loads(reader, p)


JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True, allow_infinity=True),
              st.integers(-(10 ** 40), 10 ** 40), st.text(max_size=5)),
    lambda inner: st.one_of(st.lists(inner, max_size=3),
                            st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=8)
_NOMINAL = Model.nominal().to_dict()


@st.composite
def model_dict(draw) -> dict:
    """The nominal model with a few fields replaced by random JSON values."""
    d = json.loads(json.dumps(_NOMINAL))
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(["top", "errors", "geometry", "limits", "priors"]))
        if where == "top":
            d[draw(st.sampled_from(["format", "version", "machine", "errors", "units",
                                    "calibration", "simulation"]))] = draw(JSON_VALUES)
        elif where == "errors" and isinstance(d.get("errors"), dict):
            name = draw(st.sampled_from(sorted(_NOMINAL["errors"])))
            d["errors"][name] = draw(st.one_of(JSON_VALUES, st.floats(-500, 500)))
        elif isinstance(d.get("machine"), dict) and isinstance(d["machine"].get(where), dict):
            table = d["machine"][where]
            key = draw(st.sampled_from(sorted(table) + ["extra"]))
            table[key] = draw(JSON_VALUES)
    return d


@FAST
@given(d=model_dict())
def test_read_model_gives_a_model_or_an_input_error(tmp_path, d):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d), encoding="utf-8")      # NaN/Infinity tokens included
    _loads(read_model, p)


@FAST
@given(d=model_dict())
def test_models_that_load_write_back_strict_json(d):
    from hipcal.model import model_from_dict, model_json

    try:
        m = model_from_dict(json.loads(json.dumps(d)), "m.json")
    except InputError:
        return

    def refuse(token: str) -> None:
        raise ValueError(token)

    back = json.loads(model_json(m), parse_constant=refuse)
    assert all(math.isfinite(v) for v in back["errors"].values())


# ----------------------------------------------------------------------------------------
# the whole CLI, a few examples (each start of hipcal costs about a second)


def _hipcal(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=SRC, MPLBACKEND="Agg")
    env.pop("HIPCAL_DEBUG", None)
    return subprocess.run(["hipcal", *args], cwd=cwd, capture_output=True, text=True, env=env,
                          timeout=120, stdin=subprocess.DEVNULL)


def _contract(p: subprocess.CompletedProcess, before: list[str], cwd: Path) -> None:
    assert p.returncode in (0, 2, 3), p.stderr
    assert "Traceback" not in p.stderr and "internal error" not in p.stderr
    if p.returncode == 2:
        assert sorted(os.listdir(cwd)) == before
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr


SUBPROCESS = settings(max_examples=3, deadline=None, derandomize=True,
                      suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.skipif(os.environ.get("HIPCAL_SKIP_SUBPROCESS") == "1", reason="asked to skip")
@SUBPROCESS
@given(text=csv_text())
def test_cli_fk_on_random_csv(tmp_path_factory, text):
    cwd = tmp_path_factory.mktemp("fk")
    (cwd / "in.csv").write_text(text, encoding="utf-8", newline="")
    before = sorted(os.listdir(cwd))
    _contract(_hipcal(["fk", "in.csv", "-o", "out.csv"], cwd), before, cwd)


@pytest.mark.skipif(os.environ.get("HIPCAL_SKIP_SUBPROCESS") == "1", reason="asked to skip")
@SUBPROCESS
@given(text=toml_text())
def test_cli_show_on_random_machine(tmp_path_factory, text):
    cwd = tmp_path_factory.mktemp("show")
    (cwd / "m.toml").write_text(text, encoding="utf-8")
    (cwd / "in.csv").write_text("L1_mm,L2_mm,L3_mm\n600,600,600\n")
    before = sorted(os.listdir(cwd))
    _contract(_hipcal(["fk", "--machine", "m.toml", "in.csv", "-o", "out.csv"], cwd), before,
              cwd)
