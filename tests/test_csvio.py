"""csvio: the fast column parser and table writer agree with the cell-by-cell rules."""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.csvio import format_number, read_table, write_table
from hipcal.errors import InputError


def test_writer_formats_like_format_number(tmp_path) -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 100, 500), [-0.0, -1e-12, 1e-12, 0.5e-10, -0.5e-10,
                                                    -4.9e-11, 1e15, np.nan]])
    path = tmp_path / "t.csv"
    for digits in (0, 3, 10):
        write_table(path, ["x", "label"], [x, ["a"] * x.size], digits=digits)
        lines = path.read_text().splitlines()
        assert lines[0] == "x,label"
        assert [ln.split(",")[0] for ln in lines[1:]] == [format_number(float(v), digits)
                                                           for v in x]
        assert not any(ln.startswith("-0.") and set(ln.split(",")[0][3:]) <= {"0"}
                       for ln in lines[1:])


def test_writer_quotes_text_that_needs_it(tmp_path) -> None:
    path = tmp_path / "q.csv"
    write_table(path, ["name", "v"], [["a,b", 'say "hi"'], [1.0, 2.0]], digits=1)
    t = read_table(path)
    assert t.text("name") == ["a,b", 'say "hi"']
    assert t.column("v").tolist() == [1.0, 2.0]


def test_round_trip_of_a_large_table(tmp_path) -> None:
    rng = np.random.default_rng(0)
    cols = [rng.normal(0, 300, 20_000) for _ in range(3)]
    path = tmp_path / "big.csv"
    write_table(path, ["a", "b", "c"], cols)
    t = read_table(path)
    for name, c in zip("abc", cols, strict=True):
        # 10 decimals are written: the error is at most half a unit of the last one
        np.testing.assert_allclose(t.column(name), c, atol=5.01e-11, rtol=0)


@pytest.mark.parametrize(("cell", "fragment"), [
    ("", "empty cell"), ("x1", "expected a number, got 'x1'"), ("nan", "finite"),
    ("inf", "finite"), ("-Infinity", "finite")])
def test_bad_cell_is_named_by_row_and_column(tmp_path, cell: str, fragment: str) -> None:
    path = tmp_path / "bad.csv"
    rows = ["1,2"] * 50 + [f"3,{cell}"] + ["4,5"] * 10
    path.write_text("a,b\n" + "\n".join(rows) + "\n")
    t = read_table(path)
    assert t.column("a").shape == (61,)
    with pytest.raises(InputError) as exc:
        t.column("b")
    msg = str(exc.value)
    assert fragment in msg and "row 51" in msg and "b" in msg


def test_empty_cells_allowed_become_nan(tmp_path) -> None:
    path = tmp_path / "e.csv"
    path.write_text("a\n1\n\n \n2\n")  # blank lines are dropped, not rows
    assert read_table(path).column("a").tolist() == [1.0, 2.0]
    path.write_text("a,b\n1,\n2,3\n")
    assert np.isnan(read_table(path).column("b", allow_empty=True)[0])


def test_blanks_around_cells_are_stripped_and_blank_lines_skipped(tmp_path) -> None:
    path = tmp_path / "s.csv"
    path.write_text(" a , b \n 1 ,\t2\n\n3,4\n")
    t = read_table(path)
    assert t.header == ("a", "b")
    assert t.column("a").tolist() == [1.0, 3.0]
    assert t.column("b").tolist() == [2.0, 4.0]


def test_wrong_cell_count_names_the_row(tmp_path) -> None:
    path = tmp_path / "w.csv"
    path.write_text("a,b\n1,2\n3\n")
    with pytest.raises(InputError, match="row 2.*1 cells, the header has 2|1 cells.*row 2"):
        read_table(path)
