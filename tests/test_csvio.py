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


# ----------------------------------------------------------------------------------------
# the numeric fast path (issue 13) reads exactly what the general path reads


def _both_paths(monkeypatch, path):
    import hipcal.csvio as csvio

    fast = read_table(path)
    with monkeypatch.context() as m:
        m.setattr(csvio, "_read_numeric", lambda text: None)
        slow = read_table(path)
    return fast, slow


def _same_table(a, b) -> None:
    assert (a.path, a.header, len(a)) == (b.path, b.header, len(b))
    assert a.rows == b.rows
    assert [a.row_number(k) for k in range(len(a))] == [b.row_number(k) for k in range(len(b))]
    assert a.row_texts() == b.row_texts()
    assert a.carries_text() == b.carries_text() == (b.row_texts() is not None)
    n = len(b)
    if b.carries_text():
        for lo, hi in ((0, n), (0, 1), (n - 1, n), (n // 3, 2 * n // 3 + 1), (n, n + 5)):
            assert a.row_block(lo, hi) == b.row_block(lo, hi) == \
                "".join(ln + "\n" for ln in b.row_texts()[lo:hi]).encode()
    for k in (0, n // 2, n - 1):
        assert [a.cell(k, h) for h in a.header] == list(b.rows[k])
    try:
        want = b.columns(b.header)
    except InputError as exc:
        with pytest.raises(InputError) as got:
            a.columns(a.header)
        assert str(got.value) == str(exc)
    else:
        got = a.columns(a.header[::-1])
        np.testing.assert_array_equal(got, want[:, ::-1])
        assert got.flags.c_contiguous and got.flags.writeable
    for h in a.header:
        assert a.text(h) == b.text(h)
        try:
            want = b.column(h)
        except InputError as exc:
            with pytest.raises(InputError) as got:
                a.column(h)
            assert str(got.value) == str(exc)
        else:
            np.testing.assert_array_equal(a.column(h), want)


def test_fast_path_reads_numbers_as_float_does(tmp_path, monkeypatch):
    import hipcal.csvio as csvio

    rng = np.random.default_rng(5)
    x = (rng.normal(size=3000) * 10.0 ** rng.integers(-20, 10, 3000)).tolist()
    spell = [repr, "{:.3e}".format, "{:.25f}".format, "{:+.17g}".format, "{:.0f}.".format,
             lambda v: f"{v:.6f}".replace("0.", ".")]
    cells = [f(v) for v, f in zip(x, spell * 500, strict=True)]
    path = tmp_path / "n.csv"
    path.write_text("a,b,c\n" + "\n".join(",".join(cells[k:k + 3])
                                         for k in range(0, 3000, 3)) + "\n")
    fast, slow = _both_paths(monkeypatch, path)
    assert fast._values is not None and slow._values is None     # the two paths taken
    assert fast._buf is not None and len(fast._starts) == len(fast) + 1
    _same_table(fast, slow)
    assert csvio._read_numeric(path.read_text()) is not None
    assert csvio._read_numeric(path.read_bytes()) is not None


@pytest.mark.parametrize("body", [
    "1,2\n3,4",                    # plain: fast path
    "1,2\r\n3,4\r\n",              # CRLF
    "1,2\n\n3,4\n",                # a blank line shifts the row numbers
    "1, 2\n3,4\n",                 # blanks around a cell
    '1,"2"\n3,4\n',                # quotes
    "1,2\n3,4,\n",                 # a trailing comma: wrong cell count
    "1,2\n3\n",                    # too few cells
    "1,x\n3,4\n",                  # not a number
    "1,1_000\n3,4\n",              # float() reads it, numpy does not
    "1,\u0661\n3,4\n",             # an Arabic-Indic digit, float() reads it
    "1,nan\n3,4\n", "1,inf\n3,4\n", "1,1e300\n3,4\n", "1,1e-400\n3,4\n",
    "1,,\n3,4\n", "1,2\n,\n3,4\n",
    "1,#2\n3,4\n",                 # not a comment
    "1," + "1" * 1200 + "\n3,4\n",  # a cell over MAX_CELL_CHARS
    "1,-0.0000000000\n3,4\n",      # a cell the writer rewrites
    "1,2\n3,4\n\n\n",              # trailing blank lines: fast path
    "1,2\n3,4\n\n\n5,6",             # blank lines before a last line without '\n'
    "1,2\n\n",                     # one row
    "1,2\r3,4\r",                   # CR only
    "1,2\n3,4\x00\n",               # a NUL byte
    "1,2\n3,4\u00e9\n",             # not ASCII
    "\n",                           # header only
    "1,2\n" * 20 + "1.5e3,-.5\n",  # more rows, exponents, a leading '.'
])
def test_fast_and_general_paths_agree_on_every_kind_of_text(tmp_path, monkeypatch, body):
    path = tmp_path / "t.csv"
    path.write_text("a,b\n" + body, encoding="utf-8")
    try:
        fast, slow = _both_paths(monkeypatch, path)
    except InputError as exc:                       # both paths refuse the same way
        import hipcal.csvio as csvio

        monkeypatch.setattr(csvio, "_read_numeric", lambda text: None)
        with pytest.raises(InputError) as slow_exc:
            read_table(path)
        assert str(slow_exc.value) == str(exc)
        return
    _same_table(fast, slow)


def test_format_rows_with_a_prefix_is_write_table(tmp_path):
    from hipcal.csvio import format_rows

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 50, 300), [-0.0, -1e-12, np.nan, 1e15]])
    labels = [f"r{k}" for k in range(x.size)]
    path = tmp_path / "w.csv"
    write_table(path, ["label", "x", "y"], [labels, x, x[::-1]])
    assert path.read_text() == "label,x,y\n" + format_rows([x, x[::-1]], prefix=labels)
    assert format_rows([["a,b"], [1.0]]) is None            # needs quoting
    # a text cell '-0.000..' loses its sign, as write_table always did; one that only holds
    # it is left to the cell-by-cell writer
    assert format_rows([["-0.0000000000"], [1.0]]) == "0.0000000000,1.0000000000\n"
    assert format_rows([["x-0.0000000000"], [1.0]]) is None


def _edge_values(rng: np.random.Generator, n: int) -> np.ndarray:
    """Values where fixed-point rounding is delicate: exact ties (k / 2^s), the ends of
    the compiled range, carries into the integer part, signed zeros, tiny magnitudes."""
    ties = rng.integers(-2**22, 2**22, n) / 2.0 ** rng.integers(0, 45, n)
    near = np.concatenate([[0.0, -0.0, 2.0**-40, -(2.0**-40), 2.0**-41, 5e-324, 0.5e-10,
                            -0.5e-10, 4.9999999999e-11, 0.99999999995, 9.99999999995,
                            -9.99999999995, 1e7 - 1e-3, -(1e7 - 1e-3), 2.0**-11, 3 * 2.0**-12,
                            123.45678901235, 0.00048828125],
                           np.nextafter(1e7, 0) * np.array([1.0, -1.0])])
    return np.concatenate([ties, near, rng.uniform(-1e7, 1e7, n), rng.normal(0, 1e-6, n),
                           rng.uniform(-800, 800, n)])


def test_compiled_format_is_the_python_format(monkeypatch):
    """csvio_numba.format_block writes the bytes of Python's '%.10f' (round half to even of
    the exact binary value, no '-0'), with and without a carried-through prefix; a value
    outside its range (NaN, inf, |x| >= 1e7) leaves the table to the Python path."""
    pytest.importorskip("numba")
    from hipcal import csvio

    monkeypatch.setattr(csvio, "_COMPILED_MIN_ROWS", 1000)
    rng = np.random.default_rng(7)
    x = _edge_values(rng, 6000)
    rng.shuffle(x)
    n = x.size // 3 * 3
    cols = [x[:n:3].copy(), x[1:n:3].copy(), x[2:n:3].copy()]
    labels = [f"r{k},{k * 0.5}" for k in range(len(cols[0]))]
    for prefix in (None, labels):
        fast = csvio._format_compiled(cols, 10, prefix)
        assert fast is not None
        assert fast.decode("ascii") == csvio._format_rows_text(cols, 10, prefix)
    for bad in (np.nan, np.inf, 1e7, -2e9):
        c = cols[0].copy()
        c[5] = bad
        assert csvio._format_compiled([c, cols[1]], 10, None) is None
    assert csvio._format_compiled(cols, 3, None) is None          # other digits
    assert csvio._format_compiled([c[:100] for c in cols], 10, None) is None  # small


def _attitude_csv(path, att: np.ndarray, spell: str = "{!r},{!r},{!r}",
                  last_newline: bool = True) -> None:
    """Write the attitudes (N, 3) deg under the ik header, each row as ``spell``."""
    text = "\n".join(spell.format(*r) for r in att.tolist())
    path.write_text("alpha_deg,beta_deg,gamma_deg\n" + text + ("\n" if last_newline else ""))


def test_large_tables_are_written_the_same_either_way(tmp_path, monkeypatch):
    """write_table and the ik/fk writer (format_rows in blocks, bytes) give the same
    file whether the compiled formatter runs or not."""
    pytest.importorskip("numba")
    from hipcal import csvio
    from hipcal.cli.common import write_input_and_columns

    rng = np.random.default_rng(8)
    n = 40_000
    src = tmp_path / "in.csv"
    _attitude_csv(src, rng.normal(0, 10, (n, 3)))
    table = read_table(src)
    out = [rng.uniform(500, 700, n) for _ in range(3)] + [np.full(n, -1e-12)]
    written = {}
    for threshold in (16_384, 10**9):
        monkeypatch.setattr(csvio, "_COMPILED_MIN_ROWS", threshold)
        write_input_and_columns(str(tmp_path / f"o{threshold}.csv"), table,
                                ["L1_mm", "L2_mm", "L3_mm", "z"], out, block=30_000)
        write_table(tmp_path / f"t{threshold}.csv", ["a", "b", "c", "z"], out)
        written[threshold] = ((tmp_path / f"o{threshold}.csv").read_bytes(),
                              (tmp_path / f"t{threshold}.csv").read_bytes())
    assert written[16_384] == written[10**9]
    assert all(ln.endswith(b",0.0000000000") for ln in written[16_384][0].splitlines()[1:])


def test_compiled_format_is_the_python_format_on_any_float(monkeypatch):
    """The same property on floats hypothesis chooses (every magnitude the compiled path
    takes, and beyond it, where it must step aside)."""
    pytest.importorskip("numba")
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from hipcal import csvio

    monkeypatch.setattr(csvio, "_COMPILED_MIN_ROWS", 1)

    @settings(max_examples=200, deadline=None)
    @given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64,
                              min_value=-2e7, max_value=2e7), min_size=3, max_size=60))
    def check(values: list[float]) -> None:
        x = np.array(values[: len(values) // 3 * 3])
        cols = [x[0::3].copy(), x[1::3].copy(), x[2::3].copy()]
        fast = csvio._format_compiled(cols, 10, None)
        if fast is not None:
            assert fast.decode("ascii") == csvio._format_rows_text(cols, 10, None)
        else:
            assert (np.abs(x) >= 1e7).any()

    check()


# ----------------------------------------------------------------------------------------
# the fast path's table is the file's bytes (issue 13, ik on 10^6 rows)


def test_text_and_stdin_take_the_fast_path_as_a_file_does(tmp_path, monkeypatch):
    import io

    body = "a,b\n1,2.5\n-3,4e-3\n"
    path = tmp_path / "t.csv"
    path.write_bytes(("\ufeff" + body).encode("utf-8"))        # a BOM: decoded, then fast
    monkeypatch.setattr("sys.stdin", io.StringIO(body.replace("\n", "\r\n")))
    tables = [read_table(path), read_table("x.csv", text=body), read_table("-")]
    assert all(t._buf is not None for t in tables)
    for t in tables[1:]:
        assert (t.rows, t.row_block(0, 2)) == (tables[0].rows, tables[0].row_block(0, 2))
    assert tables[2].path == "<stdin>"


def test_prefix_as_bytes_is_the_prefix_as_lines(monkeypatch):
    """format_rows takes the carried rows as one text of '\\n'-ended lines (a slice of
    the input's bytes) and writes the bytes of the list of lines, compiled or not; a
    prefix that does not hold one line per row is refused, never read past its end."""
    pytest.importorskip("numba")
    from hipcal import csvio

    monkeypatch.setattr(csvio, "_COMPILED_MIN_ROWS", 100)
    rng = np.random.default_rng(3)
    cols = [rng.normal(0, 100, 500), rng.normal(0, 1e-3, 500)]
    lines = [f"{k},{k * 0.25}" for k in range(500)]
    block = "".join(ln + "\n" for ln in lines).encode("ascii")
    want = csvio._format_rows_text(cols, 10, lines)
    assert csvio._format_rows_text(cols, 10, block) == want
    assert csvio._format_compiled(cols, 10, block).decode("ascii") == want
    assert csvio.format_rows(cols, prefix=block, as_bytes=True) == want.encode("ascii")
    for bad in (block[:-1], block[:-8], block + b"9,9\n"):       # no last '\n', 499, 501 lines
        assert csvio._format_compiled(cols, 10, bad) is None
        with pytest.raises(ValueError):
            csvio.format_rows(cols, prefix=bad)
    label = [f"é{k}" for k in range(500)]                       # not ASCII: Python path
    utf8 = "".join(ln + "\n" for ln in label).encode("utf-8")
    assert csvio._format_compiled(cols, 10, utf8) is None
    assert csvio.format_rows(cols, prefix=utf8) == csvio._format_rows_text(cols, 10, label)


def test_writer_copies_the_input_lines_of_either_path(tmp_path, monkeypatch):
    """write_input_and_columns writes the same bytes from a table of the fast path (its
    lines sliced from the file, a file without a last '\\n' too) and of the general path."""
    import hipcal.csvio as csvio
    from hipcal.cli.common import write_input_and_columns

    rng = np.random.default_rng(4)
    n = 1000
    src = tmp_path / "in.csv"
    _attitude_csv(src, rng.normal(0, 10, (n, 3)), "{!r},{:.4f},{:.0f}.", last_newline=False)
    out = [rng.uniform(500, 700, n)]
    fast, slow = _both_paths(monkeypatch, src)
    assert fast._buf is not None and slow._buf is None
    for threshold in (100, 10**9):                             # compiled (if numba) or not
        monkeypatch.setattr(csvio, "_COMPILED_MIN_ROWS", threshold)
        for name, table in (("fast", fast), ("slow", slow)):
            write_input_and_columns(str(tmp_path / f"{name}.csv"), table, ["L1_mm"], out,
                                    block=300)
        got = (tmp_path / "fast.csv").read_bytes()
        assert got == (tmp_path / "slow.csv").read_bytes()
        assert got.splitlines()[1:] == [
            ln.encode() + b"," + format_number(v).encode()
            for ln, v in zip(src.read_text().split("\n")[1:], out[0], strict=True)]


def test_attitudes_from_table_one_copy_and_the_row_of_a_bad_beta(tmp_path):
    from hipcal.cli.common import ATTITUDE_COLUMNS, attitudes_from_table

    path = tmp_path / "a.csv"
    path.write_text("gamma_deg,beta_deg,alpha_deg\n1,2,3\n-4.5,89.9,0.25\n")
    table = read_table(path)
    rad = attitudes_from_table(table, ATTITUDE_COLUMNS)
    np.testing.assert_array_equal(rad, np.deg2rad([[3, 2, 1], [0.25, 89.9, -4.5]]))
    assert not np.shares_memory(rad, table._values)
    rad[:] = 0.0                                                  # the caller's own copy
    assert table.column("beta_deg")[1] == 89.9
    # |beta| >= 90: the cell's text and its row as a spreadsheet counts it (blank lines)
    for text, row in (("a,b\n1,2\n3,4\n", 2), ("a,b\n\n1,2\n\n3,4\n", 4)):
        path.write_text(text.replace("a,b", "alpha_deg,beta_deg,gamma_deg")
                        .replace("3,4", "3,-90.00,4").replace("1,2", "1,0,2"))
        with pytest.raises(InputError, match=rf"row {row}.*beta_deg.*got -90\.00"):
            attitudes_from_table(read_table(path), ATTITUDE_COLUMNS)


@pytest.mark.parametrize("compiled", [False, True])
def test_fast_path_memory_is_the_file_and_its_numbers(tmp_path, monkeypatch, compiled):
    """tracemalloc peak of read_table on 200k rows, by np.loadtxt or the compiled parser:
    the file's bytes (1x), the values (24 bytes a row), the line offsets (8 bytes a row,
    and as much again while they are joined) and one 4 MB scan chunk -- no str per line
    (the list of lines cost ~5x the file). The bound allows 25 % over that sum."""
    import tracemalloc

    import hipcal.csvio as csvio

    if compiled:
        pytest.importorskip("numba")
    monkeypatch.setattr(csvio, "_COMPILED_PARSE_MIN_ROWS", 1 if compiled else 10**9)
    read_table("w.csv", text="a\n1\n")          # numba and the kernel loaded before
    rng = np.random.default_rng(6)
    n = 200_000
    path = tmp_path / "big.csv"
    att = rng.normal(0, 10, (n, 3))
    _attitude_csv(path, att, "{:.10f},{:.10f},{:.10f}")
    size = path.stat().st_size
    calls = []
    parse = csvio._parse_compiled
    monkeypatch.setattr(csvio, "_parse_compiled",
                        lambda *a: calls.append(parse(*a)) or calls[-1])
    tracemalloc.start()
    try:
        table = read_table(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert table._buf is not None and len(table) == n
    assert (calls[0] is not None) == compiled
    np.testing.assert_array_equal(table.columns(["alpha_deg", "beta_deg", "gamma_deg"]),
                                  np.array([[float(f"{v:.10f}") for v in r] for r in att]))
    bound = 1.25 * (size + 24 * n + 16 * n + (1 << 22))
    assert peak < bound, (peak, bound, size)


# the compiled parser of large tables (csvio_numba.parse_rows): the doubles np.loadtxt reads


def _parse(text: str) -> tuple[int, np.ndarray, np.ndarray | None]:
    """(parse_rows' status, its values, np.loadtxt's where it took them) for the lines
    of ``text``."""
    from hipcal import csvio, csvio_numba

    data = text.encode("ascii")
    starts = csvio._line_starts(data, 0, len(data.rstrip(b"\n")))
    width = text.split("\n")[0].count(",") + 1
    out = np.empty((len(starts) - 1, width))
    status = csvio_numba.parse_rows(np.frombuffer(data, np.uint8), starts, out)
    if status != 0:
        return status, out, None
    return status, out, np.loadtxt(text.split("\n"), delimiter=",", comments=None, ndmin=2)


def test_compiled_parser_gives_the_doubles_of_float():
    """Plain decimals of up to 15-16 digits and 22 decimals (every spelling float reads:
    signs, '1.', '.5', leading zeros, -0) are parsed bit for bit as np.loadtxt and float
    parse them; the rest (exponents, 2^53 or more in the digits, 23 decimals, empty or
    malformed cells, a wrong cell count) is refused, never misread."""
    pytest.importorskip("numba")
    rng = np.random.default_rng(11)
    x = rng.normal(size=6000) * 10.0 ** rng.integers(-8, 5, 6000)       # |x| < 1e5
    spell = ["{:.10f}".format, "{:.4f}".format, "{:+.6f}".format, "{:.0f}.".format,
             lambda v: f"{v:.7f}".replace("0.", "."), lambda v: f"{abs(v) % 1:.15f}",
             lambda v: f"{abs(v) % 1 * 1e-7:.22f}", lambda v: f"{v:.3f}".replace("-", "-000")]
    cells = [f(v) for v, f in zip(x.tolist(), spell * 750, strict=True)]
    cells[:6] = ["-0", "-0.000", "+0.", "9007199254740991", "0.9007199254740991",
                 "-450359962737.0496"]
    text = "\n".join(",".join(cells[k:k + 3]) for k in range(0, 6000, 3)) + "\n"
    status, got, want = _parse(text)
    assert status == 0
    assert (got.view(np.int64) == want.view(np.int64)).all()           # signed zeros too
    assert [float(c) for c in cells[:6]] == got[:2].ravel().tolist()
    for bad in ("1e5", "9007199254740992", "0." + "0" * 22 + "1", "", ".", "-", "+-1",
                "1.2.3", "0x10", "1 ", "nan", "1_0"):
        assert _parse(f"1,{bad}\n2,3\n")[0] == -1, bad
    assert _parse("1,2\n3\n")[0] == -1 and _parse("1,2\n3,4,5\n")[0] == -1


def test_large_tables_read_the_same_compiled_or_not(tmp_path, monkeypatch):
    """read_table of a large table (the compiled parser) is the general path's table; a
    cell the compiled parser does not take (an exponent) leaves it to np.loadtxt."""
    pytest.importorskip("numba")
    import hipcal.csvio as csvio

    monkeypatch.setattr(csvio, "_COMPILED_PARSE_MIN_ROWS", 1000)
    rng = np.random.default_rng(12)
    att = rng.normal(0, 30, (3000, 3))
    lines = [f"{a:.10f},{b:.6f},{c:.0f}." for a, b, c in att.tolist()]
    path = tmp_path / "a.csv"
    parse = csvio._parse_compiled
    for last in ("1.5,2.5,3.5", "1.5e1,2.5,3.5"):
        path.write_text("a,b,c\n" + "\n".join(lines) + "\n" + last + "\n")
        calls = []
        monkeypatch.setattr(csvio, "_parse_compiled",
                            lambda *a, c=calls, f=parse: c.append(f(*a)) or c[-1])
        fast, slow = _both_paths(monkeypatch, path)
        assert fast._values is not None and (calls[0] is None) == ("e" in last)
        _same_table(fast, slow)


def test_warm_compiles_the_parser_with_the_type_read_table_passes(tmp_path, monkeypatch):
    pytest.importorskip("numba")
    import hipcal.csvio as csvio
    from hipcal import csvio_numba, jit

    jit.warm()
    monkeypatch.setattr(csvio, "_COMPILED_PARSE_MIN_ROWS", 2)
    path = tmp_path / "a.csv"
    path.write_text("a,b\n1.5,2\n3,4\n")
    assert csvio._parse_compiled(path.read_bytes(), np.array([4, 10, 14]), 2) is not None
    assert read_table(path).column("a").tolist() == [1.5, 3.0]
    assert len(csvio_numba.parse_rows.signatures) == 1


def test_reading_a_small_table_does_not_import_numba(tmp_path):
    import subprocess
    import sys

    path = tmp_path / "a.csv"
    path.write_text("a,b\n" + "1.5,2\n" * 5000)
    code = ("import sys; from hipcal.csvio import read_table; "
            f"t = read_table({str(path)!r}); assert t._values is not None; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"


def test_compiled_parser_is_float_on_any_decimal():
    """The same property on cells hypothesis spells: digits before and after the point
    (up to 22 decimals), a sign; parse_rows gives float's double or refuses the table."""
    pytest.importorskip("numba")
    from hypothesis import given, settings
    from hypothesis import strategies as st

    cell = st.tuples(st.sampled_from(["", "-", "+"]), st.text("0123456789", max_size=17),
                     st.sampled_from(["", "."]), st.text("0123456789", max_size=23)).map(
        lambda t: t[0] + t[1] + (t[2] or ("." if t[3] else "")) + t[3])

    @settings(max_examples=300, deadline=None)
    @given(st.lists(cell, min_size=2, max_size=40))
    def check(cells: list[str]) -> None:
        cells = cells[: len(cells) // 2 * 2]
        text = "".join(f"{a},{b}\n" for a, b in zip(cells[::2], cells[1::2], strict=True))
        status, got, want = _parse(text)
        if status == 0:
            assert got.ravel().tolist() == [float(c) for c in cells]
            assert (got.view(np.int64) == want.view(np.int64)).all()
        else:                          # refused: a cell without digits or beyond the case
            assert any(not any(ch.isdigit() for ch in c) or
                       len(c.split(".")[1] if "." in c else "") > 22 or
                       int("".join(ch for ch in c if ch.isdigit())) >= 2 ** 53
                       for c in cells)

    check()
