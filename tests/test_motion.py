"""Tests of hipcal.motion (SPEC §6) and of the paper-table transcription."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from hipcal.errors import InputError
from hipcal.limits import mean_gait_attitude
from hipcal.motion import (
    GAIT_LAW_TABLE,
    GAIT_LAWS,
    WORKSPACE_BOX_DEG,
    GaitAxis,
    GaitLaw,
    Trajectory,
    gait_attitudes,
    interpolate_attitudes,
    poses_from_spec,
    random_attitudes,
    read_trajectory_csv,
    register_gait_law,
    sample_times,
    trajectory,
)

# Paper, Table IV "Attitude data of moving platforms", theoretical attitudes
# (alpha, beta, gamma) in degrees, groups 1-5 (identical for both platforms).
TABLE_IV_THEORETICAL_DEG = np.array([
    [3.0, -10.0, 25.0],
    [6.131, -8.854, 20.89],
    [7.496, -5.854, 10.14],
    [6.574, -2.146, -3.144],
    [3.717, 0.8541, -13.89],
])
TABLE_IV_T_S = np.array([0.0, 0.1, 0.2, 0.3, 0.4])


def _deg(t, law, f=1.0):
    return np.rad2deg(gait_attitudes(t, law, f))


def _write(tmp_path: Path, text: str, name: str = "traj.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


# --- gait laws ---------------------------------------------------------------------------------

def test_gait_laws_names():
    assert GAIT_LAWS == ("iso14242-paper", "paper-table-iv")
    assert tuple(GAIT_LAW_TABLE)[:2] == GAIT_LAWS


def _spec_eq22_deg(t, f, alpha_amp, alpha_off):
    """SPEC §6 written out: Eq. 22 at the phase f t, degrees."""
    ft = f * t
    return np.column_stack([alpha_amp * np.cos(2 * np.pi * (ft - 0.21)) + alpha_off,
                            6.0 * np.cos(2 * np.pi * ft + np.pi) - 4.0,
                            21.5 * np.cos(2 * np.pi * ft) + 3.5])


@pytest.mark.parametrize(("law", "alpha_amp", "alpha_off"),
                         [("iso14242-paper", 5.5, 1.5), ("paper-table-iv", 6.0, 1.508)])
@pytest.mark.parametrize("f", [1.0, 0.7, 2.3])
def test_gait_table_reproduces_spec_formulas(law, alpha_amp, alpha_off, f):
    t = np.linspace(-3.0, 5.0, 100001)
    got = gait_attitudes(t, law, f)
    np.testing.assert_allclose(np.rad2deg(got), _spec_eq22_deg(t, f, alpha_amp, alpha_off),
                               rtol=0, atol=1e-12)
    # Bit for bit the formula as hipcal evaluated it before the table (phase 2 pi f t).
    phase = 2.0 * np.pi * f * t
    old = np.column_stack([alpha_amp * np.cos(phase - 2.0 * np.pi * 0.21) + alpha_off,
                           6.0 * np.cos(phase + np.pi) - 4.0,
                           21.5 * np.cos(phase) + 3.5])
    np.testing.assert_array_equal(got, np.deg2rad(old))


@pytest.fixture
def toy_law():
    """A law registered for one test, removed afterwards."""
    law = GaitLaw(alpha=GaitAxis(2.0, 1.0, 0.25), beta=GaitAxis(0.0, -3.0),
                  gamma=GaitAxis(10.0, 5.0, 0.5), description="toy")
    register_gait_law("toy-gait", law)
    yield law
    GAIT_LAW_TABLE.pop("toy-gait", None)


def test_register_gait_law_is_used_everywhere(toy_law):
    t = np.linspace(0.0, 2.0, 41)
    expected = np.column_stack([2.0 * np.cos(2 * np.pi * (1.5 * t + 0.25)) + 1.0,
                                np.full(t.size, -3.0),
                                10.0 * np.cos(2 * np.pi * 1.5 * t + np.pi) + 5.0])
    np.testing.assert_allclose(_deg(t, "toy-gait", 1.5), expected, atol=1e-12)
    tr = trajectory("toy-gait", rate_hz=20.0, cycles=2.0, frequency_hz=1.5)
    assert tr.name == "toy-gait"
    np.testing.assert_array_equal(tr.attitudes, gait_attitudes(tr.t_s, "toy-gait", 1.5))
    np.testing.assert_array_equal(poses_from_spec("gait:4", law="toy-gait"),
                                  gait_attitudes(np.arange(4) / 4, "toy-gait"))
    np.testing.assert_allclose(np.rad2deg(mean_gait_attitude("toy-gait")), [1.0, -3.0, 5.0],
                               atol=1e-12)
    assert "toy-gait" not in GAIT_LAWS          # the built-in names stay as they are


def test_register_gait_law_checks(toy_law):
    with pytest.raises(InputError, match="exists already"):
        register_gait_law("toy-gait", toy_law)
    other = GaitLaw(GaitAxis(1.0), GaitAxis(1.0), GaitAxis(1.0))
    register_gait_law("toy-gait", other, replace=True)
    assert GAIT_LAW_TABLE["toy-gait"] is other
    with pytest.raises(InputError, match="non-empty name"):
        register_gait_law(" ", other)
    with pytest.raises(InputError, match="must be a GaitLaw"):
        register_gait_law("x", (1.0, 2.0, 3.0))
    with pytest.raises(InputError, match="unknown gait law 'iso'.*toy-gait"):
        gait_attitudes([0.0], "iso")


@pytest.mark.parametrize("bad", [math.nan, math.inf, "a", None, True])
def test_gait_axis_checks(bad):
    with pytest.raises(InputError, match="must be a finite number"):
        GaitAxis(bad)
    with pytest.raises(InputError, match="must be a finite number"):
        GaitAxis(1.0, phase_cycles=bad)


def test_gait_law_checks():
    assert GaitAxis(np.float32(2.0), 1).offset_deg == 1.0
    with pytest.raises(InputError, match="beta must be a GaitAxis"):
        GaitLaw(GaitAxis(1.0), (1.0, 0.0, 0.0), GaitAxis(1.0))


def test_paper_table_iv_reproduces_table_iv():
    got = _deg(TABLE_IV_T_S, "paper-table-iv")
    np.testing.assert_allclose(got, TABLE_IV_THEORETICAL_DEG, rtol=0, atol=0.01)
    # alpha and beta are printed to 3-4 decimals: the law matches them to the table's rounding.
    np.testing.assert_allclose(got[:, :2], TABLE_IV_THEORETICAL_DEG[:, :2], rtol=0, atol=3e-4)


def test_eq22_as_printed_misses_table_iv_alpha():
    got = _deg(TABLE_IV_T_S, "iso14242-paper")
    miss = np.abs(got[:, 0] - TABLE_IV_THEORETICAL_DEG[:, 0])
    assert 0.5 < miss.max() < 0.52
    # beta and gamma are the same in both laws
    np.testing.assert_allclose(got[:, 1:], _deg(TABLE_IV_T_S, "paper-table-iv")[:, 1:], atol=1e-12)


@pytest.mark.parametrize(
    ("law", "ranges"),
    [
        ("iso14242-paper", [(-4.0, 7.0), (-10.0, 2.0), (-18.0, 25.0)]),
        ("paper-table-iv", [(-4.492, 7.508), (-10.0, 2.0), (-18.0, 25.0)]),
    ],
)
def test_gait_ranges(law, ranges):
    t = np.linspace(0.0, 1.0, 10001)
    a = _deg(t, law)
    for k, (lo, hi) in enumerate(ranges):
        assert a[:, k].min() == pytest.approx(lo, abs=0.01)
        assert a[:, k].max() == pytest.approx(hi, abs=0.01)


def test_gait_ranges_inside_workspace_box():
    box = np.asarray(WORKSPACE_BOX_DEG)
    t = np.linspace(0.0, 1.0, 2001)
    a = _deg(t, "iso14242-paper")
    assert np.all(a >= box[:, 0]) and np.all(a <= box[:, 1])
    # paper-table-iv's alpha is -4.492..7.508 deg: the box (rounded) holds it to 0.01 deg
    a = _deg(t, "paper-table-iv")
    assert np.all(a >= box[:, 0] - 0.01) and np.all(a <= box[:, 1] + 0.01)


def test_gait_attitudes_shape_units_and_scalar():
    a = gait_attitudes(np.array([0.0, 0.5]), "paper-table-iv")
    assert a.shape == (2, 3)
    np.testing.assert_allclose(a[0], np.deg2rad([3.0, -10.0, 25.0]), atol=1e-5)
    assert gait_attitudes(0.0).shape == (1, 3)


def test_frequency_scaling():
    t = np.linspace(0.0, 0.5, 51)
    for law in GAIT_LAWS:
        np.testing.assert_allclose(gait_attitudes(t, law, 2.0), gait_attitudes(2.0 * t, law),
                                   atol=1e-14)
        # one cycle lasts 1/f s
        np.testing.assert_allclose(gait_attitudes(t + 1 / 1.1, law, 1.1),
                                   gait_attitudes(t, law, 1.1), atol=1e-12)
    assert not np.allclose(gait_attitudes(t, frequency_hz=2.0), gait_attitudes(t))


def test_unknown_law():
    with pytest.raises(InputError, match=r"unknown gait law 'iso'.*iso14242-paper, paper-table-iv"):
        gait_attitudes([0.0], "iso")


@pytest.mark.parametrize("f", [0.0, -1.0, float("nan"), float("inf")])
def test_gait_bad_frequency(f):
    with pytest.raises(InputError, match=r"frequency_hz must be"):
        gait_attitudes([0.0], frequency_hz=f)


# --- sample_times ------------------------------------------------------------------------------

def test_sample_times_basic():
    t = sample_times(100.0)
    assert t.shape == (100,)
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.99)
    np.testing.assert_allclose(np.diff(t), 0.01)


def test_sample_times_cycles_and_frequency():
    assert len(sample_times(10.0, cycles=2.0, frequency_hz=1.0)) == 20
    t = sample_times(10.0, cycles=2.0, frequency_hz=2.0)  # 2 cycles of 0.5 s = 1 s
    np.testing.assert_allclose(t, np.arange(10) / 10)
    # 0.3 * 10 is 3.0000000000000004 in floating point: still 3 samples, end excluded
    np.testing.assert_allclose(sample_times(10.0, cycles=0.3), [0.0, 0.1, 0.2])
    np.testing.assert_allclose(sample_times(4.0, cycles=0.6), [0.0, 0.25, 0.5])
    assert np.all(sample_times(7.0, cycles=1.3, frequency_hz=1.1) < 1.3 / 1.1)


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"rate_hz": -1}, r"^rate_hz must be > 0, got -1$"),
        ({"rate_hz": 0}, r"rate_hz must be > 0"),
        ({"rate_hz": float("nan")}, r"rate_hz must be finite"),
        ({"rate_hz": "abc"}, r"rate_hz must be a number"),
        ({"rate_hz": 10, "cycles": 0}, r"cycles must be > 0"),
        ({"rate_hz": 10, "cycles": float("inf")}, r"cycles must be finite"),
        ({"rate_hz": 10, "frequency_hz": -2}, r"frequency_hz must be > 0, got -2"),
        ({"rate_hz": 1e12}, r"too many samples"),
    ],
)
def test_sample_times_errors(kwargs, pattern):
    with pytest.raises(InputError, match=pattern):
        sample_times(**kwargs)


# --- trajectory CSV ----------------------------------------------------------------------------

def test_csv_round_trip(tmp_path):
    t = sample_times(20.0)
    deg = _deg(t, "iso14242-paper")
    lines = ["gamma_deg,label,t_s,alpha_deg,note,beta_deg"]
    for k in range(len(t)):
        g, tk, a, b = (repr(float(x)) for x in (deg[k, 2], t[k], deg[k, 0], deg[k, 1]))
        lines.append(f"{g},g{k},{tk},{a},,{b}")
    p = _write(tmp_path, "\n".join(lines) + "\n")
    tr = read_trajectory_csv(p)
    assert isinstance(tr, Trajectory)
    assert tr.name == str(p)
    np.testing.assert_array_equal(tr.t_s, t)
    np.testing.assert_allclose(tr.attitudes, gait_attitudes(t, "iso14242-paper"), atol=1e-15)
    assert list(tr.extra) == ["label", "note"]
    assert tr.extra["label"] == tuple(f"g{k}" for k in range(len(t)))
    assert tr.extra["note"] == ("",) * len(t)
    assert len(tr) == len(t)
    with pytest.raises(ValueError):
        tr.attitudes[0, 0] = 1.0  # read-only
    # trajectory() on a path reads the same file, ignoring the sampling options
    tr2 = trajectory(p, rate_hz=3.0)
    np.testing.assert_array_equal(tr2.attitudes, tr.attitudes)
    tr3 = trajectory(str(p))
    assert tr3.name == str(p)


def test_csv_missing_column(tmp_path):
    p = _write(tmp_path, "t_s,alpha_deg,gamma_deg\n0,1,2\n")
    with pytest.raises(InputError, match=r"missing column\(s\) beta_deg") as exc:
        read_trajectory_csv(p)
    assert exc.value.file == str(p)


def test_csv_non_numeric_cell_names_row(tmp_path):
    p = _write(tmp_path, "t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n0.1,1,x,3\n")
    with pytest.raises(InputError, match=r"row 2, column 'beta_deg': expected a number, got 'x'"):
        read_trajectory_csv(p)


def test_csv_empty_cell(tmp_path):
    p = _write(tmp_path, "t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n0.1,,2,3\n")
    with pytest.raises(InputError, match=r"row 2, column 'alpha_deg': empty cell"):
        read_trajectory_csv(p)


@pytest.mark.parametrize("t2", ["0.1", "0.05"])
def test_csv_non_increasing_time(tmp_path, t2):
    p = _write(tmp_path, f"t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n0.1,1,2,3\n{t2},1,2,3\n")
    with pytest.raises(InputError, match=r"row 3, column 't_s': t_s must be strictly increasing") \
            as exc:
        read_trajectory_csv(p)
    assert exc.value.row == 3 and exc.value.column == "t_s"


@pytest.mark.parametrize("beta", ["90", "-90", "95.5"])
def test_csv_beta_limit(tmp_path, beta):
    p = _write(tmp_path, f"t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n0.1,1,{beta},3\n")
    with pytest.raises(InputError, match=r"row 2, column 'beta_deg': \|beta\| must be < 90 deg") \
            as exc:
        read_trajectory_csv(p)
    assert exc.value.row == 2


def test_csv_beta_just_below_limit(tmp_path):
    p = _write(tmp_path, "t_s,alpha_deg,beta_deg,gamma_deg\n0,1,89.999,3\n")
    assert read_trajectory_csv(p).attitudes[0, 1] == pytest.approx(np.deg2rad(89.999))


def test_csv_empty_file(tmp_path):
    p = _write(tmp_path, "")
    with pytest.raises(InputError, match=r"empty file"):
        read_trajectory_csv(p)
    p = _write(tmp_path, "t_s,alpha_deg,beta_deg,gamma_deg\n", "header_only.csv")
    with pytest.raises(InputError, match=r"no data rows"):
        read_trajectory_csv(p)


def test_csv_no_such_file(tmp_path):
    with pytest.raises(InputError, match=r"no such file"):
        read_trajectory_csv(tmp_path / "nope.csv")


# --- trajectory() ------------------------------------------------------------------------------

def test_trajectory_from_law():
    tr = trajectory("paper-table-iv", rate_hz=10.0, cycles=0.5)
    assert tr.name == "paper-table-iv"
    assert tr.extra == {}
    np.testing.assert_allclose(tr.t_s, TABLE_IV_T_S)
    np.testing.assert_allclose(np.rad2deg(tr.attitudes), TABLE_IV_THEORETICAL_DEG, atol=0.01)
    tr2 = trajectory("iso14242-paper", rate_hz=50.0, cycles=2.0, frequency_hz=2.0)
    assert len(tr2) == 50
    np.testing.assert_allclose(tr2.attitudes, gait_attitudes(tr2.t_s, "iso14242-paper", 2.0))


def test_trajectory_unknown_source(tmp_path):
    with pytest.raises(InputError, match=r"not a gait law \(iso14242-paper, paper-table-iv\)"):
        trajectory("iso14242")
    with pytest.raises(InputError, match=r"rate_hz must be > 0"):
        trajectory("iso14242-paper", rate_hz=-5)


def test_trajectory_dataclass_checks():
    with pytest.raises(ValueError, match="shape"):
        Trajectory(t_s=np.zeros(3), attitudes=np.zeros((2, 3)), name="x")
    with pytest.raises(ValueError, match="extra column"):
        Trajectory(t_s=np.zeros(2), attitudes=np.zeros((2, 3)), name="x", extra={"a": ("1",)})


# --- random attitudes and pose sets ------------------------------------------------------------

def test_workspace_box():
    assert WORKSPACE_BOX_DEG == ((-4.5, 7.5), (-10.0, 2.0), (-18.0, 25.0))


def test_random_attitudes():
    a = random_attitudes(2000, seed=3)
    assert a.shape == (2000, 3)
    deg = np.rad2deg(a)
    box = np.asarray(WORKSPACE_BOX_DEG)
    assert np.all(deg >= box[:, 0]) and np.all(deg <= box[:, 1])
    # uniform: fills the box (each axis within 2 % of its bounds)
    span = box[:, 1] - box[:, 0]
    np.testing.assert_array_less(deg.min(axis=0) - box[:, 0], 0.02 * span)
    np.testing.assert_array_less(box[:, 1] - deg.max(axis=0), 0.02 * span)
    np.testing.assert_array_equal(random_attitudes(2000, seed=3), a)
    assert not np.array_equal(random_attitudes(2000, seed=4), a)
    np.testing.assert_array_equal(random_attitudes(5, seed=3), a[:5])
    rng = np.random.default_rng(3)
    np.testing.assert_allclose(a, np.deg2rad(rng.uniform(box[:, 0], box[:, 1], size=(2000, 3))))
    assert random_attitudes(0).shape == (0, 3)
    with pytest.raises(InputError, match="integer >= 0"):
        random_attitudes(-1)


def test_poses_gait():
    p = poses_from_spec("gait:10")
    assert p.shape == (10, 3)
    np.testing.assert_allclose(p, gait_attitudes(np.arange(10) / 10, "iso14242-paper"))
    p = poses_from_spec("gait:10", law="paper-table-iv")
    np.testing.assert_allclose(np.rad2deg(p[:5]), TABLE_IV_THEORETICAL_DEG, atol=0.01)
    with pytest.raises(InputError, match="unknown gait law"):
        poses_from_spec("gait:3", law="nope")


def test_poses_random():
    np.testing.assert_array_equal(poses_from_spec("random:7", seed=5), random_attitudes(7, 5))
    assert not np.array_equal(poses_from_spec("random:7", seed=6), random_attitudes(7, 5))


def test_poses_file(tmp_path):
    p = _write(tmp_path, "t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n1,4,5,6\n")
    np.testing.assert_allclose(poses_from_spec(str(p)), np.deg2rad([[1, 2, 3], [4, 5, 6]]))
    np.testing.assert_allclose(poses_from_spec(p), np.deg2rad([[1, 2, 3], [4, 5, 6]]))


@pytest.mark.parametrize("spec", ["gait:", "gait:-1", "gait:0", "gait:2.5", "random:abc",
                                  "random:", "random:-3"])
def test_poses_malformed(spec):
    with pytest.raises(InputError, match=rf"bad pose set '{spec}': the count .* positive integer"):
        poses_from_spec(spec)


def test_poses_unknown(tmp_path):
    with pytest.raises(InputError, match=r"not a pose set \(gait:K, random:K\) and no such file"):
        poses_from_spec(str(tmp_path / "missing.csv"))


# --- paper tables transcription ----------------------------------------------------------------

def _paper_tables() -> dict:
    res = resources.files("hipcal").joinpath("examples/paper_tables.json")
    return json.loads(res.read_text(encoding="utf-8"))


def test_paper_tables_table_iv_matches_law():
    d = _paper_tables()
    assert "about" in d
    iv = d["table_iv"]
    law = _deg(np.asarray(iv["t_s_inferred"]), "paper-table-iv")
    for plat in ("platform_1", "platform_2"):
        theo = np.asarray(iv[plat]["theoretical"], dtype=float)
        assert theo.shape == (5, 3)
        np.testing.assert_allclose(theo, law, rtol=0, atol=0.01)
        for key in ("actual", "after_compensation"):
            got = np.asarray(iv[plat][key], dtype=float)
            assert got.shape == (5, 3)
            # measured attitudes stay near the commanded ones (before-errors < 1.2 deg, Table V)
            assert np.abs(got - theo).max() < 1.2
    np.testing.assert_array_equal(np.asarray(iv["platform_1"]["theoretical"]),
                                  TABLE_IV_THEORETICAL_DEG)


def test_paper_tables_table_iii_and_v_consistent():
    d = _paper_tables()
    names = set(d["table_iii"]["values"])
    assert names == {"dd_1", "dd_2", "dd_3", "dX_o1", "dY_o1", "dZ_o1", "dX_o2", "dY_o2", "dZ_o2"}
    assert set(d["table_iii"]["units"]) == names
    iv, v = d["table_iv"], d["table_v"]
    for plat in ("platform_1", "platform_2"):
        theo = np.asarray(iv[plat]["theoretical"])
        act = np.asarray(iv[plat]["actual"])
        comp = np.asarray(iv[plat]["after_compensation"])
        mx = v[plat]["abs_max"]
        # Table V is over 10 groups, Table IV prints 5: their errors cannot exceed its maxima,
        # up to the rounding of Table IV's printed digits (beta, group 5: |1.043 - 1.016| =
        # 0.027 against Table V's 0.0269 / 0.0268).
        for k, ax in enumerate(v["axes"]):
            assert np.abs(act - theo)[:, k].max() <= mx["before"][ax] + 1e-3
            assert np.abs(act - comp)[:, k].max() <= mx["after"][ax] + 1e-3
            assert v[plat]["abs_mean"]["after"][ax] < v[plat]["abs_mean"]["before"][ax]


def test_interpolate_attitudes_is_linear_per_angle_and_holds_the_ends():
    tr = Trajectory(t_s=[0.0, 1.0, 3.0], name="t",
                    attitudes=np.deg2rad([[0.0, 0.0, 0.0], [2.0, -4.0, 6.0], [4.0, 0.0, 10.0]]))
    att = interpolate_attitudes(tr, [-1.0, 0.5, 2.0, 3.0, 9.0])
    np.testing.assert_allclose(np.rad2deg(att), [[0, 0, 0], [1, -2, 3], [3, -2, 8],
                                                 [4, 0, 10], [4, 0, 10]], atol=1e-12)
    assert interpolate_attitudes(tr, []).shape == (0, 3)
