"""csvio: every kind of bad CSV a user meets, each a named test with file, row, column."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest

from hipcal.csvio import MAX_MAGNITUDE, read_table
from hipcal.errors import InputError


def _table(tmp_path, data: bytes | str, name: str = "t.csv"):
    p = tmp_path / name
    if isinstance(data, str):
        p.write_text(data, encoding="utf-8", newline="")
    else:
        p.write_bytes(data)
    return read_table(p)


def _refused(tmp_path, data, *fragments: str) -> str:
    with pytest.raises(InputError) as ei:
        _table(tmp_path, data).column("a")
    msg = ei.value.message
    assert msg.startswith(str(tmp_path / "t.csv")), msg
    for f in fragments:
        assert re.search(f, msg), (f, msg)
    return msg


def test_cr_only_line_ends(tmp_path):
    t = _table(tmp_path, "a,b\r1,2\r3,4\r")
    assert t.column("a").tolist() == [1.0, 3.0]


def test_crlf_with_quotes(tmp_path):
    t = _table(tmp_path, 'a,b\r\n"1",x\r\n3,"y,z"\r\n')
    assert t.column("a").tolist() == [1.0, 3.0] and t.text("b") == ["x", "y,z"]


def test_bom_in_a_file_and_on_stdin(tmp_path, monkeypatch):
    assert _table(tmp_path, b"\xef\xbb\xbfa,b\n1,2\n").header == ("a", "b")
    monkeypatch.setattr("sys.stdin", io.StringIO("\ufeffa,b\n1,2\n"))
    assert read_table("-").header == ("a", "b")


def test_european_csv_says_what_it_found(tmp_path):
    _refused(tmp_path, "a;b;c\n1,5;2,5;3\n", r"separated by ';'", "decimal point")


def test_tab_separated_says_what_it_found(tmp_path):
    _refused(tmp_path, "a\tb\n1\t2\n", "separated by tabs")


def test_headerless_csv(tmp_path):
    _refused(tmp_path, "1,2,3\n4,5,6\n", "must be a header", "'1'")
    _refused(tmp_path, "a,1\n4,5\n", "must be a header")


def test_blank_lines_count_in_row_numbers(tmp_path):
    _refused(tmp_path, "a\n\n1\n\nx\n", r"row 4, column 'a': expected a number, got 'x'")
    t = _table(tmp_path, "\n\na\n1\n\n2\n")
    assert [t.row_number(k) for k in range(len(t))] == [1, 3]


def test_cell_of_200000_characters(tmp_path):
    _refused(tmp_path, 'a,b\n"' + "1" * 200_000 + '",2\n', "line 2", "longer than 131072")
    msg = _refused(tmp_path, "a,b\n" + "1" * 200_000 + ",2\n", r"row 1, column 'a'",
                   "200000 characters")
    assert len(msg) < 300


def test_nul_bytes(tmp_path):
    _refused(tmp_path, b"a\n1\x002\n", "NUL")


def test_not_utf8(tmp_path):
    _refused(tmp_path, b"a\n\xff\xfe\n", "not a text")


def test_nan_inf_and_1e300(tmp_path):
    _refused(tmp_path, "a\nnan\n", "finite")
    _refused(tmp_path, "a\n-inf\n", "finite")
    _refused(tmp_path, "a\n1e300\n", "out of range", re.escape(f"{MAX_MAGNITUDE:g}"))
    _refused(tmp_path, "a\n" + "9" * 400 + "\n", "finite")       # float('999...') = inf
    assert _table(tmp_path, "a\n1e12\n-1e12\n").column("a").tolist() == [1e12, -1e12]


def test_integer_column_limits(tmp_path):
    t = _table(tmp_path, "g\n1e300\n")
    with pytest.raises(InputError, match=r"row 1, column 'g': the integer '1e300' is too large"):
        t.integer_column("g")
    t = _table(tmp_path, "g\n3\n4.0\n")
    assert t.integer_column("g").dtype == np.int64
    with pytest.raises(InputError, match="expected an integer, got 'inf'"):
        _table(tmp_path, "g\ninf\n").integer_column("g")


def test_ragged_row_names_its_row(tmp_path):
    _refused(tmp_path, "a,b\n1,2\n\n3,4,5\n", r"row 3: 3 cells, the header has 2")
