"""hipcal ingest: the bundled raw logs become a dataset that calibrate reads; bad logs exit 2."""

from __future__ import annotations

from pathlib import Path

from hipcal.cli import main
from hipcal.data import read_dataset

RAW = Path(__file__).resolve().parents[1] / "src/hipcal/examples/raw"


def test_ingest_the_bundled_logs(tmp_path, capsys) -> None:
    out = tmp_path / "d.csv"
    code = main(["ingest", str(RAW / "transducers.csv"), "--imu", f"1={RAW / 'imu1.csv'}",
                 "--imu", f"2={RAW / 'imu2.csv'}", "--clock-offset-ms", "1=18,2=-9.5",
                 "-o", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "outlier rejected: group 8" in text and "dropped" in text
    ds = read_dataset(out)
    assert ds.n_groups == 20 and ds.has_velocities


def test_ingest_refuses_a_missing_log_and_a_bad_imu_option(tmp_path, capsys) -> None:
    out = tmp_path / "d.csv"
    assert main(["ingest", str(RAW / "transducers.csv"), "--imu", "1=missing.csv",
                 "-o", str(out)]) == 2
    assert "missing.csv: no such file" in capsys.readouterr().err
    assert main(["ingest", str(RAW / "transducers.csv"), "--imu", "imu1.csv",
                 "-o", str(out)]) == 2
    assert "--imu" in capsys.readouterr().err
    assert not out.exists()
