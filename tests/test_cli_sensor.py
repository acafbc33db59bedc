"""Command line of the attitude sensor model (SPEC §7.7, §11; issue 6).

``hipcal simulate`` with the sensor options, then ``hipcal calibrate`` (default and
``--sensor``) and ``hipcal identifiability`` on that dataset, through
``hipcal.cli.main([...])``. The dataset is simulated once for the module.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from hipcal.cli import main
from hipcal.data import read_dataset
from hipcal.sensor import IDEAL_SENSOR_NOTE

SIM_ARGS = ["simulate", "--random-errors", "--seed", "1", "--poses", "gait:10",
            "--imu-mount-deg", "1", "--runs", "2", "--reference", "home"]


def _run(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _report():
    import hipcal.report  # noqa: F401  (hipcal calibrate writes its report; fail if broken)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """``hipcal simulate ... --imu-mount-deg 1 --runs 2 --reference home -o d.csv``."""
    folder = tmp_path_factory.mktemp("sensor-cli")
    path = folder / "d.csv"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(SIM_ARGS + ["-o", str(path)])
    assert code == 0, err.getvalue()
    assert "wrote" in out.getvalue()
    return path


def test_simulate_writes_sensor_columns_and_truth(data):
    header = data.read_text().splitlines()[0].split(",")
    assert {"run", "reference", "sigma_deg"} <= set(header)
    assert "t_s" not in header                   # no drift simulated
    ds = read_dataset(data)
    assert ds.n_groups == 12 and ds.reference.sum() == 2
    assert sorted(set(ds.run[~ds.reference].tolist())) == [1, 2]
    np.testing.assert_allclose(np.rad2deg(ds.sigma[ds.reference]), 0.01)
    truth = json.loads((data.parent / "d-truth.json").read_text())
    sim = truth["simulation"]
    sensor = sim["sensor"]
    assert {f"mount_{a}_p{j}" for a in "xyz" for j in (1, 2)} <= set(sensor)
    assert {f"heading_p{j}_run{r}" for j in (1, 2) for r in (1, 2)} <= set(sensor)
    assert sim["imu_mount_deg"] == 1.0 and sim["runs"] == 2 and sim["reference"] == "home"


def test_simulate_drift_and_tilt_options(capsys, tmp_path):
    path = tmp_path / "drift.csv"
    code, out, err = _run(capsys, ["simulate", "--random-errors", "--seed", "2", "--poses",
                                   "gait:4", "--runs", "2", "--drift-deg-per-s", "0.01",
                                   "--base-tilt-deg", "0.5", "--reference-sigma-deg", "0.02",
                                   "--reference", "home", "-o", str(path)])
    assert code == 0, err
    ds = read_dataset(path)
    assert ds.t_s is not None
    np.testing.assert_allclose(np.rad2deg(ds.sigma[ds.reference]), 0.02)
    sensor = json.loads((tmp_path / "drift-truth.json").read_text())["simulation"]["sensor"]
    assert {"drift_p1_run1", "drift_p2_run2", "tilt_x", "tilt_y"} <= set(sensor)
    # and identifiability with the drift model accepts data that has t_s
    code, out, err = _run(capsys, ["identifiability", str(path), "--sensor", "imu+drift"])
    assert code == 0, err
    assert "sensor model imu+drift:" in out


def test_calibrate_default_sensor_is_imu_and_prints_frame_uncertainty(capsys, tmp_path, data):
    _report()
    out_dir = tmp_path / "out"
    code, out, err = _run(capsys, ["calibrate", str(data), "--out", str(out_dir)])
    assert code == 0, err
    assert "attitude sensors: imu" in out
    lines = [ln for ln in out.splitlines() if "absolute frame uncertainty" in ln]
    assert len(lines) == 2, out
    for j, ln in enumerate(lines, start=1):
        assert ln.startswith(f"platform {j} absolute frame uncertainty")
        values = [float(x) for x in ln.rsplit(":", 1)[1].split("/")]
        assert len(values) == 3 and all(0 < v <= 0.02 for v in values), ln
    assert IDEAL_SENSOR_NOTE not in out
    for name in ("model.json", "report.md", "report.html"):
        assert (out_dir / name).is_file(), name
    model = json.loads((out_dir / "model.json").read_text())
    sensor = model["calibration"]["sensor"]
    assert sensor["model"] == "imu"
    assert {"mount_x_p1", "heading_p2_run2"} <= set(sensor["parameters_deg"])
    assert set(sensor["frame_uncertainty_deg"]) == {"platform1", "platform2"}
    # nuisance parameters: never part of the error vector
    assert not any(k.startswith(("mount", "heading")) for k in model["errors"])


def test_calibrate_sensor_ideal_warns(capsys, tmp_path, data):
    """``--sensor ideal`` on IMU data with headings of tens of degrees: the ideal model
    cannot fit (residual RMS ~1e4 times the noise), so hipcal refuses to write a model
    that must not drive a machine (exit 2, one line naming --sensor ideal) and writes it
    only with --force; then the printed summary and the report carry the ideal-sensor
    warning."""
    _report()
    out_dir = tmp_path / "out2"
    argv = ["calibrate", str(data), "--sensor", "ideal", "--out", str(out_dir)]
    code, out, err = _run(capsys, argv)
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hipcal: error: "), err
    assert "--sensor ideal" in lines[0] and "d.csv" in lines[0]
    assert not out_dir.exists()
    code, out, err = _run(capsys, argv + ["--force"])
    assert "do not load it into a controller" in err
    assert code == 0, err
    assert "attitude sensors: ideal" in out
    assert f"note: {IDEAL_SENSOR_NOTE}" in out
    assert "--sensor ideal was chosen" in out
    report = (out_dir / "report.md").read_text()
    assert "mounting errors are assumed zero and cannot be seen in the data" in report
    assert json.loads((out_dir / "model.json").read_text())["calibration"]["sensor"][
        "model"] == "ideal"


def test_identifiability_prints_the_sensor_notes(capsys, data):
    code, out, err = _run(capsys, ["identifiability", str(data)])
    assert code == 0, err
    assert "sensor model imu:" in out
    assert "from 54 to 52" in out
    assert "mount of the IMU on platform 1" in out and "mount of the IMU on platform 2" in out
    assert "heading_p1_run2" in out
    code, out, err = _run(capsys, ["identifiability", str(data), "--sensor", "ideal"])
    assert code == 0, err
    assert "sensor model" not in out and "rank 54 of 123" in out


@pytest.mark.parametrize("command", ["calibrate", "identifiability"])
def test_drift_model_without_t_s_exits_2(capsys, tmp_path, data, command):
    if command == "calibrate":
        _report()
    extra = ["--out", str(tmp_path / "out3")] if command == "calibrate" else []
    code, out, err = _run(capsys, [command, str(data), "--sensor", "imu+drift", *extra])
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hipcal: error: ")
    assert "t_s" in lines[0] and "imu+drift" in lines[0] and "d.csv" in lines[0]
    assert not (tmp_path / "out3").exists()


def test_unknown_sensor_model_is_a_usage_error(capsys, data):
    code, out, err = _run(capsys, ["identifiability", str(data), "--sensor", "gps"])
    assert code == 2
    assert "--sensor" in err
