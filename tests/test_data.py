"""Tests for hipcal.data: dataset CSV reading, writing, grouping and averaging."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from hipcal.data import (
    Dataset,
    dataset_from_arrays,
    read_dataset,
    write_dataset,
)
from hipcal.errors import InputError

D = np.deg2rad
HEADER2 = ("group,L1_mm,L2_mm,L3_mm,p1_alpha_deg,p1_beta_deg,p1_gamma_deg,"
           "p2_alpha_deg,p2_beta_deg,p2_gamma_deg")
HEADER1 = "group,L1_mm,L2_mm,L3_mm,p1_alpha_deg,p1_beta_deg,p1_gamma_deg"


def _write(tmp_path: Path, text: str, name: str = "d.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _raw_rows() -> dict[str, np.ndarray]:
    """Seven rows in four groups, two platforms, some platform-2 cells missing."""
    rng = np.random.default_rng(1)
    base_l = np.array([[10.0, 20.0, 30.0], [-5.0, 1.0, 2.0], [0.0, 0.0, 0.0], [3.0, 4.0, 5.0]])
    base_a = D(np.array([
        [[1.0, 2.0, 3.0], [-1.0, 0.5, 20.0]],
        [[0.0, -10.0, 179.999], [2.0, 3.0, -4.0]],
        [[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]],
        [[-7.0, 1.0, -30.0], [0.1, 0.2, 0.3]],
    ]))
    group = np.array([4, 4, 2, 9, 9, 9, 5])
    gidx = np.array([0, 0, 1, 2, 2, 2, 3])
    modules = base_l[gidx] + rng.normal(0, 0.001, (7, 3))
    att = base_a[gidx] + D(rng.normal(0, 0.003, (7, 2, 3)))
    att[1, 1, :] = np.nan  # group 4: platform 2 only in row 1
    att[6, 1, :] = np.nan  # group 5: platform 2 never measured
    return dict(modules_mm=modules, attitudes=att, group=group,
                repeat=np.array([1, 2, 1, 1, 2, 3, 1]),
                t_s=np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                run=np.array([1, 1, 2, 3, 3, 3, 1]),
                reference=np.array([0, 0, 1, 0, 0, 0, 0]),
                sigma=D(np.array([np.nan, np.nan, 0.01, 0.003, 0.004, 0.005, np.nan])))


# ----------------------------------------------------------------------------- round trip


def test_round_trip_matches_arrays(tmp_path: Path) -> None:
    raw = _raw_rows()
    path = tmp_path / "rt.csv"
    write_dataset(path, **raw)
    ds = read_dataset(path)
    ref = dataset_from_arrays(**raw)

    assert ds.n_platforms == 2
    assert ds.n_groups == 4
    assert ds.n_rows == 7
    assert ds.source == str(path)
    assert ds.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert ds.ignored_columns == ()
    np.testing.assert_array_equal(ds.group, [4, 2, 9, 5])
    np.testing.assert_array_equal(ds.repeats, [2, 1, 3, 1])
    np.testing.assert_array_equal(ds.run, [1, 2, 3, 1])
    np.testing.assert_array_equal(ds.reference, [False, True, False, False])
    np.testing.assert_array_equal(ds.measured, [[True, True], [True, True], [True, True],
                                                [True, False]])
    np.testing.assert_array_equal(ds.counts, [[2, 1], [1, 1], [3, 3], [1, 0]])
    for name in ("modules_mm", "attitudes", "spread", "modules_spread_mm", "t_s", "sigma"):
        np.testing.assert_allclose(getattr(ds, name), getattr(ref, name), rtol=0, atol=1e-10,
                                   err_msg=name)
    assert np.isnan(ds.sigma[[0, 3]]).all()
    np.testing.assert_allclose(ds.sigma[1], D(0.01), rtol=1e-12)
    np.testing.assert_allclose(ds.sigma[2], D(math.sqrt((0.003**2 + 0.004**2 + 0.005**2) / 3)),
                               rtol=1e-12)
    np.testing.assert_allclose(ds.t_s, [0.5, 2.0, 4.0, 6.0])
    assert np.isnan(ds.attitudes[3, 1]).all() and np.isnan(ds.spread[3, 1]).all()


def test_written_file_layout(tmp_path: Path) -> None:
    raw = _raw_rows()
    path = tmp_path / "rt.csv"
    write_dataset(path, **raw)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER2 + ",repeat,t_s,run,reference,sigma_deg"
    cells = lines[2].split(",")
    assert cells[7:10] == ["", "", ""]  # platform 2 not measured in row 2
    assert cells[-1] == ""  # sigma empty
    assert len(cells[4].split(".")[1]) == 10  # 10 decimals
    # optional columns only when given
    write_dataset(path, modules_mm=raw["modules_mm"], attitudes=raw["attitudes"][:, :1])
    assert path.read_text().splitlines()[0] == HEADER1


def test_round_trip_raw_values_single_rows(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 20
    modules = rng.uniform(-50, 50, (n, 3))
    att = D(rng.uniform(-80, 80, (n, 1, 3)))
    att[0, 0, 2] = math.pi  # gamma = 180 deg stays 180 deg
    path = tmp_path / "one.csv"
    write_dataset(path, modules_mm=modules, attitudes=att)
    ds = read_dataset(path)
    assert ds.n_platforms == 1 and ds.t_s is None
    np.testing.assert_array_equal(ds.group, np.arange(1, n + 1))
    np.testing.assert_allclose(ds.modules_mm, modules, atol=1e-10)
    np.testing.assert_allclose(ds.attitudes, att, atol=D(1e-10))
    np.testing.assert_array_equal(ds.spread, 0.0)
    np.testing.assert_array_equal(ds.run, 1)
    np.testing.assert_array_equal(ds.reference, False)
    assert np.isnan(ds.sigma).all()
    assert math.isnan(ds.repeatability_range_deg()[0])


def test_write_accepts_n_by_3_attitudes(tmp_path: Path) -> None:
    path = tmp_path / "flat.csv"
    write_dataset(path, modules_mm=[[1.0, 2.0, 3.0]], attitudes=D([[1.0, 2.0, 3.0]]))
    ds = read_dataset(path)
    assert ds.attitudes.shape == (1, 1, 3)


def test_write_refuses_invalid_rows(tmp_path: Path) -> None:
    path = tmp_path / "bad.csv"
    with pytest.raises(InputError, match=r"row 1, column 'p1_beta_deg'"):
        write_dataset(path, modules_mm=[[0.0, 0.0, 0.0]], attitudes=D([[[0.0, 90.0, 0.0]]]))
    # a value that becomes 90 deg when rounded to 10 decimals is refused too
    with pytest.raises(InputError, match=r"\|beta\|"):
        write_dataset(path, modules_mm=[[0.0, 0.0, 0.0]],
                      attitudes=D([[[0.0, 90.0 - 1e-12, 0.0]]]))
    assert not path.exists()


# ----------------------------------------------------------------------------- averaging


def test_averaging_and_spread_hand_made(tmp_path: Path) -> None:
    text = "\n".join([
        HEADER2 + ",t_s",
        "1,10.0,20.0,30.0,1.000,2.000,3.000,4.000,5.000,6.000,0",
        "1,10.2,20.0,29.9,1.002,2.004,3.001,,,,1",
        "1,10.1,20.3,30.0,1.004,2.002,3.005,4.003,5.001,6.002,2",
        "2,0,0,0,,,,7.0,8.0,9.0,3",
    ]) + "\n"
    ds = read_dataset(_write(tmp_path, text))
    np.testing.assert_array_equal(ds.group, [1, 2])
    np.testing.assert_array_equal(ds.repeats, [3, 1])
    np.testing.assert_array_equal(ds.counts, [[3, 2], [0, 1]])
    np.testing.assert_allclose(ds.modules_mm[0], [10.1, 20.1, 29.966666666666667])
    np.testing.assert_allclose(ds.modules_spread_mm[0], [0.2, 0.3, 0.1], atol=1e-12)
    np.testing.assert_array_equal(ds.modules_spread_mm[1], 0.0)
    deg = np.rad2deg(ds.attitudes)
    np.testing.assert_allclose(deg[0, 0], [1.002, 2.002, 3.002], atol=1e-12)
    np.testing.assert_allclose(deg[0, 1], [4.0015, 5.0005, 6.001], atol=1e-12)
    assert np.isnan(deg[1, 0]).all()
    np.testing.assert_allclose(deg[1, 1], [7.0, 8.0, 9.0], atol=1e-12)
    spr = np.rad2deg(ds.spread)
    np.testing.assert_allclose(spr[0, 0], [0.004, 0.004, 0.005], atol=1e-12)
    np.testing.assert_allclose(spr[0, 1], [0.003, 0.001, 0.002], atol=1e-12)
    assert np.isnan(spr[1, 0]).all()
    np.testing.assert_array_equal(spr[1, 1], 0.0)
    np.testing.assert_allclose(ds.t_s, [1.0, 3.0])
    lo, hi = ds.repeatability_range_deg()
    assert lo == pytest.approx(0.001, abs=1e-12)
    assert hi == pytest.approx(0.005, abs=1e-12)


def test_gamma_near_180_is_averaged_across_the_wrap() -> None:
    att = D(np.array([[[0.0, 0.0, 179.998]], [[0.0, 0.0, -179.996]], [[0.0, 0.0, 179.997]]]))
    ds = dataset_from_arrays(modules_mm=np.zeros((3, 3)), attitudes=att, group=[1, 1, 1])
    g = math.degrees(ds.attitudes[0, 0, 2])
    assert g == pytest.approx(179.9996666666667, abs=1e-9)
    assert math.degrees(ds.spread[0, 0, 2]) == pytest.approx(0.007, abs=1e-9)
    # a mean that crosses +180 is wrapped back into [-180, 180]
    att = D(np.array([[[0.0, 0.0, 179.999]], [[0.0, 0.0, -179.995]]]))
    ds = dataset_from_arrays(modules_mm=np.zeros((2, 3)), attitudes=att, group=[1, 1])
    assert math.degrees(ds.attitudes[0, 0, 2]) == pytest.approx(-179.998, abs=1e-9)
    assert math.degrees(ds.spread[0, 0, 2]) == pytest.approx(0.006, abs=1e-9)


def test_group_order_is_first_appearance_and_rows_may_interleave() -> None:
    att = D(np.array([[[1.0, 0, 0]], [[2.0, 0, 0]], [[1.002, 0, 0]], [[3.0, 0, 0]]]))
    ds = dataset_from_arrays(modules_mm=np.zeros((4, 3)), attitudes=att, group=[30, 10, 30, 20])
    np.testing.assert_array_equal(ds.group, [30, 10, 20])
    np.testing.assert_allclose(np.rad2deg(ds.attitudes[:, 0, 0]), [1.001, 2.0, 3.0])
    np.testing.assert_array_equal(ds.repeats, [2, 1, 1])


def test_group_default_is_one_group_per_row() -> None:
    ds = dataset_from_arrays(modules_mm=np.zeros((3, 3)), attitudes=np.zeros((3, 1, 3)))
    np.testing.assert_array_equal(ds.group, [1, 2, 3])
    np.testing.assert_array_equal(ds.repeats, 1)


def test_defaults_for_empty_optional_cells(tmp_path: Path) -> None:
    text = HEADER1 + ",run,reference,sigma_deg\n1,0,0,0,1,2,3,,,\n2,0,0,0,1,2,3,4,1,0.01\n"
    ds = read_dataset(_write(tmp_path, text))
    np.testing.assert_array_equal(ds.run, [1, 4])
    np.testing.assert_array_equal(ds.reference, [False, True])
    assert math.isnan(ds.sigma[0])
    assert ds.sigma[1] == pytest.approx(D(0.01))


# ----------------------------------------------------------------------------- columns


def test_column_order_independence(tmp_path: Path) -> None:
    rows = [
        ["1", "1.0", "2.0", "3.0", "0.1", "0.2", "0.3", "1.1", "1.2", "1.3", "1", "0", "0.003"],
        ["1", "1.1", "2.0", "3.0", "0.2", "0.2", "0.3", "", "", "", "1", "0", "0.003"],
        ["2", "5.0", "6.0", "7.0", "", "", "", "2.1", "2.2", "2.3", "2", "1", ""],
    ]
    header = HEADER2.split(",") + ["run", "reference", "sigma_deg"]
    a = read_dataset(_write(tmp_path, "\n".join(",".join(r) for r in [header, *rows]), "a.csv"))
    perm = np.random.default_rng(3).permutation(len(header))
    b = read_dataset(_write(tmp_path, "\n".join(",".join(np.asarray(r)[perm])
                                                for r in [header, *rows]), "b.csv"))
    for name in ("group", "modules_mm", "attitudes", "repeats", "spread", "run", "reference",
                 "sigma", "counts"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_platform_inference_and_ignored_columns(tmp_path: Path) -> None:
    p = _write(tmp_path, "note," + HEADER2 + ",operator\nx,1,0,0,0,1,2,3,4,5,6,me\n")
    ds = read_dataset(p)
    assert ds.n_platforms == 2
    assert ds.ignored_columns == ("note", "operator")
    ds1 = read_dataset(p, n_platforms=1)
    assert ds1.n_platforms == 1
    assert ds1.ignored_columns == ("note", "p2_alpha_deg", "p2_beta_deg", "p2_gamma_deg",
                                   "operator")
    assert read_dataset(_write(tmp_path, HEADER1 + "\n1,0,0,0,1,2,3\n", "one.csv")).n_platforms == 1


def test_n_platforms_two_without_p2_columns_means_platform_2_unmeasured(tmp_path: Path) -> None:
    # A lab with one IMU on a two-platform machine (SPEC §10.2: empty = not measured).
    p = _write(tmp_path, HEADER1 + "\n1,0,0,0,1,2,3\n")
    ds = read_dataset(p, n_platforms=2)
    assert ds.n_platforms == 2
    assert ds.measured.tolist() == [[True, False]]
    np.testing.assert_allclose(np.rad2deg(ds.attitudes[0, 0]), [1, 2, 3])


def test_partial_platform_column_set(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER1 + ",p2_alpha_deg,p2_gamma_deg\n1,0,0,0,1,2,3,4,5\n")
    with pytest.raises(InputError, match=r"column 'p2_beta_deg'.*partial set of platform-2"):
        read_dataset(p)


def test_bad_n_platforms_argument(tmp_path: Path) -> None:
    p = _write(tmp_path, HEADER1 + "\n1,0,0,0,1,2,3\n")
    with pytest.raises(InputError, match="n_platforms"):
        read_dataset(p, n_platforms=3)


# ----------------------------------------------------------------------------- errors


def _row(group: str = "1", l: str = "0,0,0", p1: str = "1,2,3", p2: str = "4,5,6") -> str:
    return f"{group},{l},{p1},{p2}"


ERROR_CASES = {
    "non-numeric": (HEADER2 + "\n" + _row() + "\n" + _row(l="0,abc,0"),
                    r"d\.csv, row 2, column 'L2_mm': expected a number, got 'abc'"),
    "nan cell": (HEADER2 + "\n" + _row(p2="4,nan,6"),
                 r"d\.csv, row 1, column 'p2_beta_deg': expected a finite number"),
    "inf cell": (HEADER2 + "\n" + _row(p1="inf,2,3"),
                 r"d\.csv, row 1, column 'p1_alpha_deg': expected a finite number"),
    "empty L": (HEADER2 + "\n" + _row(l="0,0,"),
                r"d\.csv, row 1, column 'L3_mm': empty cell"),
    "partial angles": (HEADER2 + "\n" + _row() + "\n" + _row(group="2", p2="4,,6"),
                       r"d\.csv, row 2, column 'p2_beta_deg': platform 2 angles must be all"),
    "no attitude": (HEADER2 + "\n" + _row() + "\n" + _row(group="2", p1=",,", p2=",,"),
                    r"d\.csv, row 2, column 'p1_alpha_deg': no attitude measured"),
    "beta 90": (HEADER2 + "\n" + _row() + "\n" + _row(group="2", p2="4,90,6"),
                r"d\.csv, row 2, column 'p2_beta_deg': \|beta\| must be below 90 deg, got 90"),
    "beta -95": (HEADER2 + "\n" + _row(p1="1,-95,3"),
                 r"d\.csv, row 1, column 'p1_beta_deg': \|beta\| must be below 90 deg, got -95"),
    "group not integer": (HEADER2 + "\n" + _row(group="1.5"),
                          r"d\.csv, row 1, column 'group': expected an integer"),
    "L 5 mm apart": (HEADER2 + "\n" + _row() + "\n" + _row(group="2") + "\n"
                     + _row(l="0,5,0"),
                     r"d\.csv, row 3, column 'L2_mm': rows of group 1 are not repeats of one "
                     r"configuration: L2_mm spans 5\.000 mm"),
}

OPTIONAL_ERROR_CASES = {
    "reference 2": (",reference", ["0", "2"],
                    r"d\.csv, row 2, column 'reference': reference must be 0 or 1, got 2"),
    "sigma 0": (",sigma_deg", ["0.003", "0"],
                r"d\.csv, row 2, column 'sigma_deg': sigma_deg must be > 0"),
    "sigma negative": (",sigma_deg", ["-0.1", "0.003"],
                       r"d\.csv, row 1, column 'sigma_deg': sigma_deg must be > 0"),
    "run not integer": (",run", ["1", "x"],
                        r"d\.csv, row 2, column 'run': expected an integer, got 'x'"),
    "reference not integer": (",reference", ["0.5", "0"],
                              r"d\.csv, row 1, column 'reference': expected an integer"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_row_errors_name_file_row_column(tmp_path: Path, case: str) -> None:
    text, pattern = ERROR_CASES[case]
    with pytest.raises(InputError, match=pattern):
        read_dataset(_write(tmp_path, text + "\n"))


@pytest.mark.parametrize("case", sorted(OPTIONAL_ERROR_CASES))
def test_optional_column_errors(tmp_path: Path, case: str) -> None:
    col, cells, pattern = OPTIONAL_ERROR_CASES[case]
    text = HEADER2 + col + "\n" + "\n".join(
        f"{_row(group=str(i + 1))},{c}" for i, c in enumerate(cells)) + "\n"
    with pytest.raises(InputError, match=pattern) as info:
        read_dataset(_write(tmp_path, text))
    assert info.value.row is not None and info.value.column is not None


def test_group_rows_disagree_on_run(tmp_path: Path) -> None:
    text = HEADER2 + ",run\n" + "\n".join([_row() + ",1", _row(group="2") + ",1",
                                            _row() + ",2"]) + "\n"
    with pytest.raises(InputError, match=r"d\.csv, row 3, column 'run': rows of group 1 "
                                         r"disagree on run: row 1 has 1, this row has 2"):
        read_dataset(_write(tmp_path, text))


def test_group_rows_disagree_on_reference(tmp_path: Path) -> None:
    text = HEADER2 + ",reference\n" + "\n".join([_row() + ",0", _row() + ",1"]) + "\n"
    with pytest.raises(InputError, match=r"row 2, column 'reference': rows of group 1 disagree"):
        read_dataset(_write(tmp_path, text))


def test_group_rows_mix_empty_and_given_sigma(tmp_path: Path) -> None:
    text = HEADER2 + ",sigma_deg\n" + "\n".join([_row() + ",0.003", _row() + ","]) + "\n"
    with pytest.raises(InputError, match=r"row 2, column 'sigma_deg': rows of group 1 disagree "
                                         r"on sigma_deg: row 1 has 0.003 deg, this row has empty"):
        read_dataset(_write(tmp_path, text))


def test_duplicate_repeat_label(tmp_path: Path) -> None:
    text = HEADER2 + ",repeat\n" + "\n".join([_row() + ",1", _row() + ",1"]) + "\n"
    with pytest.raises(InputError, match=r"row 2, column 'repeat': repeat 1 of group 1 appears"):
        read_dataset(_write(tmp_path, text))


def test_empty_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"d\.csv: empty file"):
        read_dataset(_write(tmp_path, ""))


def test_header_only(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"d\.csv: no data rows"):
        read_dataset(_write(tmp_path, HEADER2 + "\n"))


def test_missing_column(tmp_path: Path) -> None:
    p = _write(tmp_path, "group,L1_mm,L3_mm,p1_alpha_deg,p1_beta_deg,p1_gamma_deg\n1,0,0,1,2,3\n")
    with pytest.raises(InputError, match=r"d\.csv: missing column\(s\) L2_mm"):
        read_dataset(p)
    p = _write(tmp_path, "group,L1_mm,L2_mm,L3_mm,p1_alpha_deg\n1,0,0,0,1\n", "e.csv")
    with pytest.raises(InputError, match=r"e\.csv.*column 'p1_beta_deg'.*partial set"):
        read_dataset(p)
    p = _write(tmp_path, "group,L1_mm,L2_mm,L3_mm\n1,0,0,0\n", "f.csv")
    with pytest.raises(InputError, match=r"f\.csv: missing column\(s\) p1_alpha_deg"):
        read_dataset(p)


def test_no_such_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_dataset(tmp_path / "absent.csv")


def test_array_errors_name_row_and_column() -> None:
    att = np.zeros((3, 2, 3))
    att[2, 1, 0] = np.inf
    with pytest.raises(InputError, match=r"<arrays>, row 3, column 'p2_alpha_deg'"):
        dataset_from_arrays(modules_mm=np.zeros((3, 3)), attitudes=att)
    with pytest.raises(InputError, match=r"row 2, column 'L1_mm'"):
        dataset_from_arrays(modules_mm=[[0, 0, 0], [np.nan, 0, 0]], attitudes=np.zeros((2, 3)))
    with pytest.raises(InputError, match=r"row 1, column 'sigma_deg'"):
        dataset_from_arrays(modules_mm=np.zeros((1, 3)), attitudes=np.zeros((1, 3)),
                            sigma=[-1.0])
    with pytest.raises(InputError, match="shape"):
        dataset_from_arrays(modules_mm=np.zeros((2, 3)), attitudes=np.zeros((3, 1, 3)))


# ----------------------------------------------------------------------------- subset


def test_subset_mask_and_indices() -> None:
    ds = dataset_from_arrays(**_raw_rows())
    mask = np.array([True, False, True, False])
    a = ds.subset(mask)
    b = ds.subset([0, 2])
    for s in (a, b):
        assert isinstance(s, Dataset)
        assert s.n_groups == 2
        np.testing.assert_array_equal(s.group, [4, 9])
        np.testing.assert_array_equal(s.attitudes, ds.attitudes[[0, 2]])
        np.testing.assert_array_equal(s.spread, ds.spread[[0, 2]])
        np.testing.assert_array_equal(s.counts, ds.counts[[0, 2]])
        np.testing.assert_array_equal(s.t_s, ds.t_s[[0, 2]])
        assert s.n_rows == 5
        assert s.source == ds.source and s.sha256 == ds.sha256
    # leave-one-group-out
    for k in range(ds.n_groups):
        rest = ds.subset(np.arange(ds.n_groups) != k)
        assert rest.n_groups == ds.n_groups - 1
        assert ds.group[k] not in rest.group
    with pytest.raises(ValueError, match="mask"):
        ds.subset(np.array([True, False]))


def test_repeatability_range_uses_repeated_groups_only() -> None:
    att = D(np.array([[[0.0, 0.0, 0.0]], [[0.001, 0.002, 0.0]], [[5.0, 5.0, 5.0]]]))
    ds = dataset_from_arrays(modules_mm=np.zeros((3, 3)), attitudes=att, group=[1, 1, 2])
    lo, hi = ds.repeatability_range_deg()
    assert lo == pytest.approx(0.0, abs=1e-12)
    assert hi == pytest.approx(0.002, abs=1e-12)


# ----------------------------------------------------------------------------- velocities


VEL_HEADER = HEADER1 + ",v1_mm_s,v2_mm_s,v3_mm_s"


def test_no_velocity_columns_means_at_rest(tmp_path: Path) -> None:
    raw = _raw_rows()
    ds = dataset_from_arrays(**raw)
    assert not ds.has_velocities
    np.testing.assert_array_equal(ds.velocities_mm_s, np.zeros((4, 3)))
    path = tmp_path / "rest.csv"
    write_dataset(path, **raw)
    assert "v1_mm_s" not in path.read_text().splitlines()[0]
    assert not read_dataset(path).has_velocities


def test_velocities_round_trip_and_group_mean(tmp_path: Path) -> None:
    raw = _raw_rows()
    vel = np.array([[100.0, -50.0, 3.0], [120.0, -70.0, np.nan], [0.0, 0.0, 0.0],
                    [1.0, 2.0, 3.0], [2.0, 3.0, 4.0], [3.0, 4.0, 5.0], [np.nan] * 3])
    path = tmp_path / "vel.csv"
    write_dataset(path, **raw, velocities_mm_s=vel)
    lines = path.read_text().splitlines()
    assert lines[0].endswith(",sigma_deg,v1_mm_s,v2_mm_s,v3_mm_s")
    assert lines[2].split(",")[-1] == ""  # NaN velocity written as an empty cell
    ds = read_dataset(path)
    direct = dataset_from_arrays(**raw, velocities_mm_s=vel)
    assert ds.has_velocities and direct.has_velocities
    # Groups in first-appearance order 4, 2, 9, 5; empty = 0; repeats averaged even when
    # they differ (dynamic repeats at one phase).
    expected = [[110.0, -60.0, 1.5], [0.0, 0.0, 0.0], [2.0, 3.0, 4.0], [0.0, 0.0, 0.0]]
    np.testing.assert_allclose(ds.velocities_mm_s, expected, atol=1e-10)
    np.testing.assert_allclose(direct.velocities_mm_s, expected, atol=1e-12)
    # Everything else is as without velocities.
    plain = dataset_from_arrays(**raw)
    for name in ("modules_mm", "attitudes", "spread", "sigma", "t_s"):
        np.testing.assert_array_equal(getattr(direct, name), getattr(plain, name))
    np.testing.assert_array_equal(ds.subset([2, 0]).velocities_mm_s, ds.velocities_mm_s[[2, 0]])


def test_velocity_cells_empty_and_bad(tmp_path: Path) -> None:
    ds = read_dataset(_write(tmp_path, VEL_HEADER + "\n1,0,0,0,1,2,3,,5,\n"))
    np.testing.assert_array_equal(ds.velocities_mm_s, [[0.0, 5.0, 0.0]])
    with pytest.raises(InputError, match=r"d\.csv, row 2, column 'v2_mm_s': expected a finite"):
        read_dataset(_write(tmp_path, VEL_HEADER + "\n1,0,0,0,1,2,3,1,2,3\n"
                                                   "2,0,0,0,1,2,3,1,inf,3\n"))
    with pytest.raises(InputError, match=r"row 1, column 'v1_mm_s': expected a number"):
        read_dataset(_write(tmp_path, VEL_HEADER + "\n1,0,0,0,1,2,3,fast,2,3\n"))
    with pytest.raises(InputError, match=r"column 'v3_mm_s'.*partial set of velocity columns"):
        read_dataset(_write(tmp_path, HEADER1 + ",v1_mm_s,v2_mm_s\n1,0,0,0,1,2,3,1,2\n"))


def test_velocity_array_errors() -> None:
    with pytest.raises(InputError, match=r"<arrays>, row 2, column 'v3_mm_s'"):
        dataset_from_arrays(modules_mm=np.zeros((2, 3)), attitudes=np.zeros((2, 3)),
                            velocities_mm_s=[[0, 0, 0], [0, 0, -np.inf]])
    with pytest.raises(InputError, match=r"velocities_mm_s must have shape \(2, 3\)"):
        dataset_from_arrays(modules_mm=np.zeros((2, 3)), attitudes=np.zeros((2, 3)),
                            velocities_mm_s=np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"velocities_mm_s must have shape"):
        write_dataset(None, modules_mm=np.zeros((2, 3)), attitudes=np.zeros((2, 3)),
                      velocities_mm_s=np.zeros(3))
    with pytest.raises(ValueError, match="velocities_mm_s must have shape"):
        Dataset(group=np.array([1]), modules_mm=np.zeros((1, 3)), attitudes=np.zeros((1, 1, 3)),
                repeats=np.array([1]), spread=np.zeros((1, 1, 3)),
                modules_spread_mm=np.zeros((1, 3)), t_s=None, run=np.array([1]),
                reference=np.array([False]), sigma=np.array([np.nan]), source="x", sha256="",
                n_rows=1, velocities_mm_s=np.zeros((2, 3)))
