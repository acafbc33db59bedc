"""Tests for hipcal.ingest: raw rig logs to a calibration dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hipcal.data import dataset_from_arrays, read_dataset
from hipcal.errors import InputError
from hipcal.ingest import apparent_shift, ingest, local_fit, parse_per_imu
from hipcal.machine import default_machine
from hipcal.params import ErrorParameters
from hipcal.rawlogs import (
    raw_example,
    raw_example_path,
    read_imu_log,
    read_transducer_log,
    simulate_raw_logs,
    write_raw_logs,
)
from hipcal.simulate import random_errors

M = default_machine()
OFFSETS = {1: 18.0, 2: -9.5}
LATENCIES = {1: 4.0, 2: 6.5}


@pytest.fixture(scope="module")
def example():
    return raw_example()


@pytest.fixture(scope="module")
def logs() -> tuple[Path, dict[int, Path]]:
    return raw_example_path("transducers"), {1: raw_example_path("1"), 2: raw_example_path("2")}


@pytest.fixture(scope="module")
def given(logs):
    """The bundled logs ingested with the clock offsets known (a sync event)."""
    return ingest(logs[0], logs[1], clock_offset_ms=OFFSETS)


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> dict[str, Path]:
    """Two cycles, both IMUs at 100 Hz, clean: the logs the error cases edit."""
    raw = simulate_raw_logs(M, random_errors(M, 3), cycles=2.0, imu_rate_hz=100.0,
                            latency_ms=5.0, imu_format={1: "quaternion", 2: "euler"}, seed=4)
    return write_raw_logs(raw, tmp_path_factory.mktemp("small"), truth=False)


def _edit(src: Path, dst: Path, change) -> Path:
    lines = src.read_text().splitlines()
    dst.write_text("\n".join(change(lines)) + "\n")
    return dst


def _ingest_small(small: dict[str, Path], **kw):
    return ingest(kw.pop("tr", small["transducers"]),
                  {1: kw.pop("imu1", small["1"]), 2: kw.pop("imu2", small["2"])}, **kw)


# ----------------------------------------------------------------------------- the bundled logs


def test_bundled_logs_reproduce_the_direct_dataset(given, example) -> None:
    rows = given.rows
    measured = ~np.isnan(rows["attitudes"]).any(axis=2)
    direct = example.direct_rows(rows["t_s"], measured)
    ds = given.dataset()
    dd = dataset_from_arrays(**direct, group=rows["group"], repeat=rows["repeat"])
    # Attitudes within the noise: group means differ by the mean of the noise only.
    with np.errstate(divide="ignore"):
        z = np.rad2deg(ds.attitudes - dd.attitudes) / (0.003 / np.sqrt(ds.counts))[..., None]
    assert np.nanmax(np.abs(z)) < 4.5 and np.sqrt(np.nanmean(z ** 2)) < 1.3
    # Velocities within 1 %, module displacements within the transducer noise.
    v = np.linalg.norm(dd.velocities_mm_s, axis=1)
    dv = np.linalg.norm(ds.velocities_mm_s - dd.velocities_mm_s, axis=1)
    assert (dv <= 0.01 * v).all() and v.min() > 50.0
    np.testing.assert_allclose(ds.modules_mm, dd.modules_mm, atol=0.002)
    # Two IMUs on different clocks: each has its own groups (10 phases each).
    assert ds.n_groups == 20 and ds.has_velocities and ds.has_run
    assert (ds.measured[:10] == [True, False]).all() and (ds.measured[10:] == [False, True]).all()
    assert given.settings["cycle_start_s"] == pytest.approx(0.1, abs=1e-4)
    assert 0.001 <= np.rad2deg(ds.sigma).min() and np.rad2deg(ds.sigma).max() < 0.006


def test_bundled_logs_report_drops_and_the_outlier(given, example) -> None:
    s = example.settings
    tr, imu1, imu2 = given.logs
    assert tr.dropped == len(s["dropped"]["transducers"]) == 15
    assert (2.499, 5) in [(round(t, 3), n) for t, n in tr.gaps]  # the burst
    assert imu1.dropped == len(s["dropped"]["1"]) and imu2.dropped == len(s["dropped"]["2"])
    assert len(given.outliers) == 1
    o = given.outliers[0]
    assert (o.group, o.repeat, o.platform) == (8, 2, 1)
    assert o.t_s == pytest.approx(1.82 - 0.018, abs=1e-6)
    assert 0.35 < o.deviation_deg < 0.45 and o.threshold_deg < 0.03
    # The sample dropped at law time 3.4 s is a missing repeat (group 5, repeat 4).
    assert any((m.group, m.repeat, m.platform) == (5, 4, 1) and "dropped" in m.reason
               for m in given.missing)
    text = "\n".join(given.summary())
    assert "outlier rejected: group 8 repeat 2 platform 1" in text
    assert "15 dropped in 11 gap(s)" in text


def test_given_offset_keeps_the_latency(given) -> None:
    for c in given.clocks:
        assert c.offset_ms == OFFSETS[c.platform] and c.method == "given"
        # The delay left is the latency (within the nominal-kinematics bias, < 0.5 ms).
        assert c.latency_ms == pytest.approx(LATENCIES[c.platform], abs=0.5)
        assert c.correlation > 0.999
    assert not [w for w in given.warnings if "plausible" in w]


def test_declared_latency_finds_the_clock_offset(logs) -> None:
    res = ingest(logs[0], logs[1], latency_ms=LATENCIES)
    for c in res.clocks:
        assert c.offset_ms == pytest.approx(OFFSETS[c.platform], abs=0.5)
        assert c.latency_ms == pytest.approx(LATENCIES[c.platform], abs=1e-9)
        assert "declared latency" in c.method


def test_true_model_removes_the_kinematic_bias(logs, example) -> None:
    tr = read_transducer_log(logs[0])
    for j in (1, 2):
        d, sd, rho = apparent_shift(example.truth, tr, read_imu_log(logs[1][j]), j)
        assert d * 1e3 == pytest.approx(OFFSETS[j] + LATENCIES[j], abs=0.05)
        assert 0 < sd * 1e3 < 0.2 and rho > 0.999


def test_default_assumes_one_clock_and_warns(logs) -> None:
    res = ingest(logs[0], logs[1])
    shift = {c.platform: c.apparent_shift_ms for c in res.clocks}
    assert shift[1] == pytest.approx(22.0, abs=0.5) and shift[2] == pytest.approx(-3.0, abs=0.5)
    for c in res.clocks:
        assert c.offset_ms == 0.0 and c.latency_ms == c.apparent_shift_ms
    plausible = [w for w in res.warnings if "not a plausible IMU latency" in w]
    assert len(plausible) == 2 and "IMU 1" in plausible[0] and "IMU 2" in plausible[1]
    # Both IMUs sampled at the same (transducer-clock) times: one row carries both.
    assert res.dataset().n_groups == 10


def test_align_clocks_leaves_no_delay(logs) -> None:
    res = ingest(logs[0], logs[1], align_clocks=True)
    for c in res.clocks:
        assert c.latency_ms == 0.0 and c.offset_ms == c.apparent_shift_ms


def test_written_dataset_reads_back(given, tmp_path: Path) -> None:
    path = tmp_path / "dataset.csv"
    given.write(path)
    header = path.read_text().splitlines()[0].split(",")
    assert header[-4:] == ["sigma_deg", "v1_mm_s", "v2_mm_s", "v3_mm_s"]
    assert {"repeat", "t_s", "run"} <= set(header)
    ds = read_dataset(path)
    direct = given.dataset()
    assert ds.n_groups == direct.n_groups and ds.n_rows == direct.n_rows
    np.testing.assert_allclose(ds.attitudes, direct.attitudes, atol=1e-10)
    np.testing.assert_allclose(ds.velocities_mm_s, direct.velocities_mm_s, atol=1e-8)


# ----------------------------------------------------------------------------- untidy logs


def test_clean_small_logs(small) -> None:
    res = _ingest_small(small)
    assert not res.outliers and not res.missing and res.warnings == ()
    # 2 cycles and the lead after them: group 1 gets a 3rd repeat (law time 2.0 s).
    assert res.dataset().n_groups == 10 and res.settings["cycles"] == 3
    np.testing.assert_array_equal(res.dataset().repeats, [3] + [2] * 9)
    for c in res.clocks:  # nominal kinematics for a machine with errors: biased by < 1 ms
        assert c.apparent_shift_ms == pytest.approx(5.0, abs=1.0)


def test_unsorted_rows_are_sorted_with_a_warning(small, tmp_path: Path) -> None:
    def swap(lines: list[str]) -> list[str]:
        lines[50], lines[51] = lines[51], lines[50]
        lines[150], lines[152] = lines[152], lines[150]
        return lines

    tr = _edit(small["transducers"], tmp_path / "tr.csv", swap)
    imu = _edit(small["1"], tmp_path / "imu1.csv", swap)
    ref, res = _ingest_small(small), _ingest_small(small, tr=tr, imu1=imu)
    notes = [w for w in res.warnings if "out of time order" in w]
    assert len(notes) == 2 and "3 row(s) out of time order (first row 51)" in notes[0]
    for key in ("modules_mm", "attitudes", "velocities_mm_s", "t_s"):
        np.testing.assert_array_equal(res.rows[key], ref.rows[key])


def test_duplicate_rows_dropped_differing_refused(small, tmp_path: Path) -> None:
    def dup(lines: list[str]) -> list[str]:
        return lines[:41] + [lines[40]] + lines[41:]

    res = _ingest_small(small, imu2=_edit(small["2"], tmp_path / "dup.csv", dup))
    assert any("dropped 1 duplicate row(s)" in w and "row 41" in w for w in res.warnings)
    np.testing.assert_array_equal(res.rows["attitudes"], _ingest_small(small).rows["attitudes"])

    def clash(lines: list[str]) -> list[str]:
        t, *rest = lines[40].split(",")
        return lines[:41] + [",".join([t, *rest[:-1], "12.5"])] + lines[41:]

    bad = _edit(small["2"], tmp_path / "clash.csv", clash)
    with pytest.raises(InputError, match=r"clash\.csv, row 41, column 't_s': two different "
                                         r"readings at t_s = 0\.39"):
        _ingest_small(small, imu2=bad)


def test_joined_recordings_refused(small, tmp_path: Path) -> None:
    def join(lines: list[str]) -> list[str]:
        later = [",".join([f"{float(c[0]) - 0.8005:.6f}", *c[1:]])
                 for c in (ln.split(",") for ln in lines[1:])]
        return lines + later

    with pytest.raises(InputError, match=r"jump back .* the log seems to join two recordings"):
        _ingest_small(small, tr=_edit(small["transducers"], tmp_path / "j.csv", join))


def test_flipped_quaternions_are_the_same_rotation(small, tmp_path: Path) -> None:
    def flip(lines: list[str]) -> list[str]:
        out = [lines[0]]
        for ln in lines[1:]:
            t, *q = ln.split(",")
            out.append(",".join([t, *(f"{-float(x):.10f}" for x in q)]))
        return out

    res = _ingest_small(small, imu1=_edit(small["1"], tmp_path / "neg.csv", flip))
    np.testing.assert_allclose(res.rows["attitudes"], _ingest_small(small).rows["attitudes"],
                               atol=1e-12)


def test_dropouts_are_counted_and_missing_repeats_reported(tmp_path: Path) -> None:
    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), cycles=2.0, imu_rate_hz=100.0,
                            platforms=[1], dropped={"transducers": list(range(405, 440)),
                                                    1: [10, 11, 12, 50]})
    paths = write_raw_logs(raw, tmp_path, truth=False)
    res = ingest(paths["transducers"], {1: paths["1"]})
    tr, imu = res.logs
    assert tr.dropped == 35 and tr.gaps == ((0.404, 35),)
    assert imu.dropped == 4 and len(imu.gaps) == 2
    # Samples 10 and 50 are at law times 0 and 0.4 s (groups 1 and 5 of cycle 1); the
    # transducer gap (0.405-0.439 s) holds no sample time: nothing is lost there.
    assert [(m.group, m.repeat, m.platform) for m in res.missing] == [(1, 1, 1), (5, 1, 1)]
    ds = res.dataset()
    assert ds.counts[list(ds.group).index(5), 0] == 1


def test_transducer_gap_at_a_sample_time(tmp_path: Path) -> None:
    raw = simulate_raw_logs(M, ErrorParameters.zeros(2), cycles=2.0, imu_rate_hz=100.0,
                            platforms=[1], dropped={"transducers": list(range(380, 430))})
    paths = write_raw_logs(raw, tmp_path, truth=False)
    res = ingest(paths["transducers"], {1: paths["1"]})
    assert [(m.group, m.repeat, m.reason) for m in res.missing] == \
        [(4, 1, "transducer gap around the sample time")]


def test_law_none_and_wrong_frequency(small) -> None:
    res = _ingest_small(small, law=None)
    assert res.settings["cycle_start_s"] == 0.0 and np.isnan(res.settings["law_rms_mm"])
    slow = _ingest_small(small, frequency_hz=0.9)
    assert any("does not follow the iso14242-paper law at 0.9 Hz" in w for w in slow.warnings)


def test_dwell_mode(tmp_path: Path) -> None:
    poses = np.deg2rad([[0, 0, 0], [3, -5, 15], [-2, 1, -10]])

    def dwell_law(t: np.ndarray) -> np.ndarray:  # 1 s at rest, 0.5 s to the next pose
        t = np.asarray(t, dtype=float)
        k = np.floor(t / 1.5).astype(int) % len(poses)
        s = 0.5 - 0.5 * np.cos(np.pi * np.clip((t % 1.5 - 1.0) / 0.5, 0, 1))
        return poses[k] + s[:, None] * (poses[(k + 1) % len(poses)] - poses[k])

    raw = simulate_raw_logs(M, random_errors(M, 3), law=dwell_law, cycles=4.5, lead_s=0.0,
                            latency_ms=5.0, imu_rate_hz=100.0, mount_deg={1: (1.0, 0.0, 0.0)})
    paths = write_raw_logs(raw, tmp_path, truth=False)
    res = ingest(paths["transducers"], {1: paths["1"], 2: paths["2"]}, dwell_s=0.5)
    assert res.settings["mode"] == "dwell" and len(res.settings["dwells"]) == 3
    assert "velocities_mm_s" not in res.rows
    ds = res.dataset()
    assert ds.n_groups == 3 and not ds.has_velocities and (ds.counts > 60).all()
    direct = raw.direct_rows(res.rows["t_s"], ~np.isnan(res.rows["attitudes"]).any(axis=2))
    dd = dataset_from_arrays(modules_mm=direct["modules_mm"], attitudes=direct["attitudes"],
                             group=res.rows["group"], repeat=res.rows["repeat"])
    assert np.abs(np.rad2deg(ds.attitudes - dd.attitudes)).max() < 0.002
    with pytest.raises(InputError, match="no dwell"):
        ingest(paths["transducers"], {1: paths["1"]}, dwell_s=2.0)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize("change, pattern", [
    (lambda ls: ls[:5] + [ls[5].replace(ls[5].split(",")[2], "nan")] + ls[6:],
     r"row 5, column 'qx': expected a finite number"),
    (lambda ls: ls[:5] + [ls[5].rsplit(",", 1)[0] + ","] + ls[6:],
     r"row 5, column 'qz': empty cell"),
    (lambda ls: ls[:9] + [",".join([ls[9].split(",")[0], "0.9", "0", "0", "0"])] + ls[10:],
     r"row 9, column 'qw': quaternion norm 0\.9, expected 1"),
    (lambda ls: ls[:6], r"log too short: 5 rows"),
    (lambda ls: [ls[0] + ",alpha_deg"] + [ln + ",1" for ln in ls[1:]],
     "both quaternion and Euler-angle columns"),
    (lambda ls: ["t_s,a,b,c,d"] + ls[1:], "missing attitude columns: need qw, qx, qy, qz or"),
    (lambda ls: [ls[0].replace("qw", "w")] + ls[1:], r"missing column\(s\) qw"),
    (lambda ls: [ls[0].replace("qz", "z")] + ls[1:], r"missing column\(s\) qz"),
])
def test_unusable_imu_log(small, tmp_path: Path, change, pattern: str) -> None:
    bad = _edit(small["1"], tmp_path / "bad.csv", change)
    with pytest.raises(InputError, match=r"bad\.csv.*" + pattern) as info:
        _ingest_small(small, imu1=bad)
    assert info.value.file == str(bad)


def test_missing_imu_log_and_platforms(small, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.csv: no such file"):
        _ingest_small(small, imu2=tmp_path / "nope.csv")
    with pytest.raises(InputError, match="no IMU log given"):
        ingest(small["transducers"], {})
    with pytest.raises(InputError, match="platform 3"):
        ingest(small["transducers"], {3: small["1"]})


def test_transducer_log_errors(small, tmp_path: Path) -> None:
    bad = _edit(small["transducers"], tmp_path / "tr.csv",
                lambda ls: ls[:3] + [ls[3].replace(ls[3].split(",")[2], "abc")] + ls[4:])
    with pytest.raises(InputError, match=r"tr\.csv, row 3, column 'L2_mm': expected a number"):
        _ingest_small(small, tr=bad)
    short = _edit(small["transducers"], tmp_path / "short.csv", lambda ls: ls[:800])
    with pytest.raises(InputError, match=r"short\.csv: log too short: covers 0\.79\d s"):
        _ingest_small(small, tr=short)


@pytest.mark.parametrize("kwargs, pattern", [
    ({"clock_offset_ms": 1.0, "latency_ms": 4.0}, "at most one of"),
    ({"latency_ms": 4.0, "align_clocks": True}, "at most one of"),
    ({"clock_offset_ms": {1: 1.0}}, "no value for IMU 2"),
    ({"clock_offset_ms": {1: "x", 2: 0}}, "clock offset .* of IMU 1 must be a number"),
    ({"groups": 0}, "groups must be a positive integer"),
    ({"frequency_hz": -1}, r"frequency \(Hz\) must be > 0"),
    ({"fit_window_s": 0}, r"fit window \(s\) must be > 0"),
    ({"dwell_s": float("inf")}, r"dwell time \(s\) must be > 0"),
    ({"law": "walk"}, "unknown gait law"),
    ({"run": 1.5}, "run must be an integer"),
])
def test_option_errors(small, kwargs: dict, pattern: str) -> None:
    with pytest.raises(InputError, match=pattern):
        _ingest_small(small, **kwargs)


# ----------------------------------------------------------------------------- helpers


def test_local_fit_is_exact_on_a_quadratic_and_refuses_gaps() -> None:
    t = np.arange(0.0, 1.0, 0.001)
    t = np.delete(t, np.arange(500, 515))  # a 15 ms gap
    y = np.column_stack([2.0 + 3.0 * t - 4.0 * t ** 2, np.sin(0 * t)])
    q = np.array([0.0, 0.2, 0.492, 0.507, 0.7, 0.995])
    value, rate, ok = local_fit(t, y, q, 0.01)
    np.testing.assert_array_equal(ok, [False, True, True, False, True, False])
    np.testing.assert_allclose(value[ok, 0], 2.0 + 3.0 * q[ok] - 4.0 * q[ok] ** 2, atol=1e-12)
    np.testing.assert_allclose(rate[ok, 0], 3.0 - 8.0 * q[ok], atol=1e-9)
    assert np.isnan(value[~ok]).all()



def test_parse_per_imu() -> None:
    assert parse_per_imu("18", "--clock-offset-ms") == 18.0
    assert parse_per_imu("1=18, 2=-9.5", "--clock-offset-ms") == {1: 18.0, 2: -9.5}
    assert parse_per_imu("1=a.csv", "--imu") == {1: "a.csv"}
    for text, pattern in (("1=x", r"--latency-ms 1 must be a number"),
                          ("x=1", "expected PLATFORM=VALUE, got 'x=1'"),
                          ("nan", "must be finite"), ("1=", "expected PLATFORM=VALUE")):
        with pytest.raises(InputError, match=pattern):
            parse_per_imu(text, "--latency-ms")
