"""CSV tables in and out: numeric columns with row-numbered errors, atomic writes.

Every hipcal CSV (datasets, trajectories, ik/fk input and output) goes through
here so that a bad cell is always reported the same way: file, data row
(1-based, as a spreadsheet user counts rows below the header), column, reason.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from hipcal import outputs as _outputs
from hipcal.errors import InputError
from hipcal.outputs import check_output, umask

__all__ = ["Table", "read_table", "write_table", "format_rows", "write_text_blocks",
           "atomic_write_text",
           "atomic_write_bytes", "format_number", "read_text_file",
           "check_writable", "umask", "MAX_MAGNITUDE", "MAX_CELL_CHARS"]

#: Largest magnitude accepted in a numeric cell: nothing hipcal reads (mm, deg, s, mm/s)
#: comes near it, and squares of it stay far from overflow.
MAX_MAGNITUDE = 1e12
#: Longest cell accepted, in characters (a number never needs more).
MAX_CELL_CHARS = 1000
#: Integers are exact in float64 below this.
_MAX_INTEGER = 2 ** 53


@dataclass(frozen=True, eq=False)
class Table:
    """A CSV table as read: header, text cells, and where it came from.

    Attributes
    ----------
    path : str
        File name as given ("<stdin>" for standard input).
    header : tuple of str
        Column names, stripped of surrounding blanks.
    rows : tuple of tuple of str
        Text cells, one tuple per data row, same length as ``header`` (split from
        the file's text on first use when the table was read by the numeric fast path).
    line_rows : tuple of int or None
        The row number of each data row as a spreadsheet shows it below the header
        (blank lines count); None means 1, 2, 3, ...
    """

    path: str
    header: tuple[str, ...]
    _rows: tuple[tuple[str, ...], ...] | None = field(default=None, repr=False)
    line_rows: tuple[int, ...] | None = field(default=None, repr=False)
    # Numeric fast path (:func:`_read_numeric`): the file's ASCII bytes, data line k being
    # _buf[_starts[k]:_starts[k + 1] - 1] (N + 1 int64 offsets; the last '\n' may be
    # missing), and all cells parsed, (N, len(header)), checked as column() checks them.
    _buf: bytes | None = field(default=None, repr=False)
    _starts: np.ndarray | None = field(default=None, repr=False)
    _values: np.ndarray | None = field(default=None, repr=False)

    @cached_property
    def _lines(self) -> list[str]:
        """Each data row's text: as in the file (fast path), else its cells joined by ','."""
        if self._buf is None:
            return [",".join(r) for r in self.rows]
        lo, hi = int(self._starts[0]), int(self._starts[-1]) - 1
        return self._buf[lo:hi].decode("ascii").split("\n")

    @cached_property
    def rows(self) -> tuple[tuple[str, ...], ...]:
        if self._rows is not None:
            return self._rows
        return tuple(tuple(ln.split(",")) for ln in self._lines)

    def carries_text(self, digits: int = 10) -> bool:
        """Whether :meth:`row_texts` is not None: every row can be written as it was read
        (one scan of the file's bytes on the fast path, no list of rows made)."""
        zero = _signed_zero(digits)
        if self._buf is not None:
            lo, hi = int(self._starts[0]), int(self._starts[-1]) - 1
            return self._buf.find(zero.encode("ascii"), lo, hi) < 0
        text = "\x1f".join(c for r in self.rows for c in r)
        return not any(ch in text for ch in ',"\n\r') and zero not in text

    def row_texts(self, digits: int = 10) -> list[str] | None:
        """Each data row as :func:`write_table` (with ``digits``) writes its cells: the
        cells joined by ','. None when a cell needs CSV quoting or could be rewritten
        (a '-0.000' cell loses its sign): write those cell by cell."""
        return self._lines if self.carries_text(digits) else None

    def row_block(self, start: int, stop: int) -> bytes:
        """The rows ``start:stop`` of :meth:`row_texts` as one UTF-8 text, each row ended by
        '\\n': what :func:`format_rows` takes as ``prefix`` (for a table read by the
        numeric fast path, a slice of the file's bytes: no str per row). Meaningful only
        where :meth:`carries_text` (the caller asks once, not per block)."""
        if self._buf is None:
            lines = self._lines[start:stop]
            return ("\n".join(lines) + "\n").encode("utf-8") if lines else b""
        stop = min(stop, len(self))
        if start >= stop:
            return b""
        lo, hi = int(self._starts[start]), int(self._starts[stop])
        if hi <= len(self._buf):
            return self._buf[lo:hi]
        return self._buf[lo:hi - 1] + b"\n"        # the file's last line had no '\n'

    def __len__(self) -> int:
        return len(self._starts) - 1 if self._starts is not None else len(self.rows)

    def row_number(self, k: int) -> int:
        """The row number to show in a message for data row index ``k`` (0-based)."""
        return self.line_rows[k] if self.line_rows is not None else k + 1

    def cell(self, k: int, name: str) -> str:
        """The text of one cell: data row index ``k`` (0-based), column ``name``."""
        j = self.header.index(name)
        if self._buf is None:
            return self.rows[k][j]
        line = self._buf[int(self._starts[k]):int(self._starts[k + 1]) - 1]
        return line.decode("ascii").split(",")[j]

    def has(self, name: str) -> bool:
        return name in self.header

    def require(self, names: Iterable[str]) -> None:
        """Raise :class:`InputError` naming the first missing column."""
        missing = [n for n in names if n not in self.header]
        if missing:
            raise InputError(
                f"missing column(s) {', '.join(missing)}; the header has {', '.join(self.header)}",
                file=self.path,
            )

    def text(self, name: str) -> list[str]:
        """The raw text cells of one column."""
        k = self.header.index(name)
        return [r[k] for r in self.rows]

    def column(self, name: str, *, allow_empty: bool = False) -> np.ndarray:
        """A numeric column as float array, shape (N,).

        Empty cells become NaN when ``allow_empty``; otherwise they are errors, as
        are non-numeric cells, non-finite numbers ("nan", "inf") and magnitudes
        over :data:`MAX_MAGNITUDE`.
        """
        k = self.header.index(name)
        if self._values is not None:
            return self._values[:, k].copy()
        cells = [r[k] for r in self.rows]
        # Fast path: numpy parses the whole column at once; only a column that fails (or
        # holds a non-finite or huge number) is walked cell by cell, for the row-numbered
        # error.
        try:
            out = np.array(cells, dtype=float)
        except (ValueError, OverflowError):
            out = None
        if out is not None and np.isfinite(out).all() and \
                not (np.abs(out) > MAX_MAGNITUDE).any():
            return out
        return self._column_slow(name, cells, allow_empty)

    def columns(self, names: Sequence[str]) -> np.ndarray:
        """Numeric columns side by side, shape (N, len(names)), checked as :meth:`column`
        checks them (the first bad column in ``names`` order raises). A new C-ordered
        array the caller may modify in place (one copy on the fast path)."""
        idx = [self.header.index(n) for n in names]
        if self._values is not None:
            k0 = idx[0] if idx else 0
            if idx == list(range(k0, k0 + len(idx))):
                return self._values[:, k0:k0 + len(idx)].copy()   # one memcpy
            # (fancy indexing on axis 1 gives F order: the kernels would copy it again)
            out = np.empty((len(self._values), len(idx)))
            for j, k in enumerate(idx):
                out[:, j] = self._values[:, k]
            return out
        return np.column_stack([self.column(n) for n in names]) if names else \
            np.empty((len(self), 0))

    def _column_slow(self, name: str, cells: list[str], allow_empty: bool) -> np.ndarray:
        out = np.empty(len(cells))
        for i, cell in enumerate(cells):
            row = self.row_number(i)
            if cell == "":
                if allow_empty:
                    out[i] = np.nan
                    continue
                raise InputError("empty cell, a number is required", file=self.path, row=row,
                                 column=name)
            v = _parse_number(cell)
            if v is None:
                raise InputError(f"expected a number, got {_show(cell)}{_hint(cell)}",
                                 file=self.path, row=row, column=name)
            if not math.isfinite(v):
                raise InputError(f"expected a finite number, got {_show(cell)}", file=self.path,
                                 row=row, column=name)
            if abs(v) > MAX_MAGNITUDE:
                raise InputError(f"the number {_show(cell)} is out of range (magnitude over "
                                 f"{MAX_MAGNITUDE:g})", file=self.path, row=row, column=name)
            out[i] = v
        return out

    def integer_column(self, name: str, default: int | None = None) -> np.ndarray:
        """An integer column, shape (N,); empty cells take ``default`` (error if None)."""
        k = self.header.index(name)
        out = np.empty(len(self.rows), dtype=np.int64)
        for i, r in enumerate(self.rows):
            cell = r[k]
            if cell == "" and default is not None:
                out[i] = default
                continue
            v = _parse_number(cell)
            if v is None or not math.isfinite(v) or v != round(v):
                raise InputError(f"expected an integer, got {_show(cell)}", file=self.path,
                                 row=self.row_number(i), column=name)
            if abs(v) > _MAX_INTEGER:
                raise InputError(f"the integer {_show(cell)} is too large (over 2**53)",
                                 file=self.path, row=self.row_number(i), column=name)
            out[i] = int(round(v))
        return out


def _parse_number(cell: str) -> float | None:
    if len(cell) > MAX_CELL_CHARS:
        return None
    try:
        return float(cell)
    except (ValueError, OverflowError):
        return None


def _show(cell: str) -> str:
    """A cell for a message: quoted, cut to 40 characters."""
    if len(cell) <= 40:
        return repr(cell)
    return f"{cell[:30]!r}... ({len(cell)} characters)"


def _hint(cell: str) -> str:
    if "," in cell:
        return " (a decimal comma? hipcal reads '.' as the decimal point)"
    return ""


_SEPARATORS = {";": "';'", "\t": "tabs", "|": "'|'"}


def read_table(path: str | os.PathLike[str], *, text: str | None = None) -> Table:
    """Read a CSV file with a header row.

    Parameters
    ----------
    path : path-like
        File to read; ``"-"`` reads standard input.
    text : str, optional
        Use this text instead of reading ``path`` (``path`` still names it in errors).

    Any line ending (LF, CRLF, CR) and a leading UTF-8 byte-order mark are accepted.
    Blank lines carry nothing, but they count in the row numbers of messages, as
    a spreadsheet counts them.

    Raises
    ------
    InputError
        File missing or unreadable, empty, no data rows, no header (a first line
        of numbers), duplicate or empty column names, another separator than ','
        (a European ';' CSV), or a row with the wrong number of cells.
    """
    name = "<stdin>" if str(path) == "-" else str(path)
    fast = None
    if text is None:
        try:
            if str(path) == "-":
                text = sys.stdin.read()
            else:
                # bytes first: a plain numeric file is parsed from them, never decoded
                data = Path(path).read_bytes()
                fast = _read_numeric(data)
                if fast is None:
                    text = data.decode("utf-8-sig")
                del data
        except FileNotFoundError:
            raise InputError("no such file", file=name) from None
        except IsADirectoryError:
            raise InputError("is a directory, expected a CSV file", file=name) from None
        except UnicodeDecodeError:
            raise InputError("not a text (UTF-8) file", file=name) from None
        except OSError as exc:
            raise InputError(f"cannot read: {exc.strerror}", file=name) from None
    if fast is None:
        if text.startswith("\ufeff"):
            text = text[1:]
        if "\x00" in text:
            raise InputError("not a text file (it holds NUL bytes)", file=name)
        if "\r" in text:
            text = text.replace("\r\n", "\n").replace("\r", "\n")
        fast = _read_numeric(text)
    if fast is not None:
        _check_header(fast.header, name)
        return Table(name, tuple(fast.header), _buf=fast.buf, _starts=fast.starts,
                     _values=fast.values)
    numbered = _split_lines(text, name)
    if not numbered:
        raise InputError("empty file, expected a header row and data rows", file=name)
    first, header = numbered[0]
    _check_header(header, name)
    width = len(header)
    rows = [tuple(cells) for _, cells in numbered[1:]]
    line_rows = tuple(i - first for i, _ in numbered[1:])
    if any(len(r) != width for r in rows):
        k = next(k for k, r in enumerate(rows) if len(r) != width)
        found = "; it has ';' in it (a European CSV?)" if any(";" in c for c in rows[k]) else ""
        raise InputError(f"{len(rows[k])} cells, the header has {width}{found}", file=name,
                         row=line_rows[k])
    if not rows:
        raise InputError("no data rows below the header", file=name)
    plain = line_rows == tuple(range(1, len(rows) + 1))
    return Table(name, tuple(header), tuple(rows), None if plain else line_rows)


def _check_header(header: list[str], name: str) -> None:
    """Refuse a header that is not one row of distinct column names (naming ``name``)."""
    if len(header) == 1:
        for sep, shown in _SEPARATORS.items():
            if sep in header[0]:
                raise InputError(
                    f"the header is one column {_show(header[0])}: the cells are separated "
                    f"by {shown}; hipcal reads CSV with ',' between cells and '.' as the "
                    "decimal point (save it so, e.g. as 'CSV UTF-8, comma delimited')",
                    file=name)
    numeric = [h for h in header if _is_number(h)]
    if numeric:
        raise InputError(f"the first line must be a header of column names, got the number "
                         f"{_show(numeric[0])} (a file without a header?)", file=name)
    if any(h == "" for h in header):
        raise InputError("empty column name in the header", file=name)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InputError(f"duplicate column(s) {', '.join(dup)} in the header", file=name)


@dataclass(frozen=True, eq=False)
class _Numeric:
    """What :func:`_read_numeric` read: header cells, the text's ASCII bytes, the N + 1
    offsets (int64) of its data lines (as :class:`Table` keeps them), values (N, W)."""

    header: list[str]
    buf: bytes
    starts: np.ndarray
    values: np.ndarray


#: Bytes scanned for line ends at a time (bounds the boolean temporary to 4 MB).
_SCAN_CHUNK = 1 << 22
#: Bytes that send a text to the general path: quotes, blanks, and what read_table
#: normalises or refuses (CR line ends, NUL) when reading the bytes of a file.
_NOT_FAST = (b'"', b" ", b"\t", b"\x0b", b"\x0c", b"\r", b"\x00")


def _line_starts(buf: bytes, lo: int, hi: int) -> np.ndarray:
    """Offsets (int64) of the lines of ``buf[lo:hi]`` (separated by '\\n'), then hi + 1."""
    a = np.frombuffer(buf, dtype=np.uint8)
    parts = [np.array([lo], dtype=np.int64)]
    for k in range(lo, hi, _SCAN_CHUNK):
        parts.append(np.flatnonzero(a[k:min(k + _SCAN_CHUNK, hi)] == 10) + (k + 1))
    parts.append(np.array([hi + 1], dtype=np.int64))
    return np.concatenate(parts).astype(np.int64, copy=False)


#: From this many rows on, the fast path parses by :func:`hipcal.csvio_numba.parse_rows`
#: (the same doubles, 4x faster than np.loadtxt): a command on so many rows runs its
#: kinematics compiled anyway (hipcal.backend), smaller tables never load numba.
_COMPILED_PARSE_MIN_ROWS = 65_536


def _parse_compiled(data: bytes, starts: np.ndarray, width: int) -> np.ndarray | None:
    """The values (N, width) of the lines by the compiled parser (on the read-only bytes:
    the signature jit.warm() compiles), or None where it does not apply (a small table,
    no numba, a cell it does not read): np.loadtxt then."""
    from hipcal import jit

    n = len(starts) - 1
    if n < _COMPILED_PARSE_MIN_ROWS or not jit.available():
        return None
    from hipcal import csvio_numba

    out = np.empty((n, width))
    ok = csvio_numba.parse_rows(np.frombuffer(data, dtype=np.uint8), starts, out) == 0
    return out if ok else None


def _read_numeric(data: bytes | str) -> _Numeric | None:
    """The fast path for a plain numeric table (LF line ends), from the file's bytes
    (or a text): a :class:`_Numeric`, or None to take the general path.

    Taken only when the general path would read exactly these cells and accept every
    one of them: ASCII text without quotes, blanks, CR or NUL, no blank lines, data
    lines of no more than :data:`MAX_CELL_CHARS` characters, every cell a finite number
    within :data:`MAX_MAGNITUDE` (numpy's parser accepts a subset of what ``float``
    does and gives the same doubles). Anything else -- including every error -- goes
    through the general path, which says what is wrong and where. No str is made per
    line: the line ends are found on the bytes, parsed compiled or by numpy as a stream.
    """
    if isinstance(data, str):
        if not data.isascii():
            return None
        data = data.encode("ascii")
    if not data.isascii() or any(ch in data for ch in _NOT_FAST):
        return None
    head = data.find(b"\n")
    if head <= 0:                   # one line, or an empty first line
        return None
    end = len(data)
    while end > head and data[end - 1] == 10:  # trailing newlines end the text
        end -= 1
    if end == head:                 # no data lines
        return None
    starts = _line_starts(data, head + 1, end)
    length = np.diff(starts)        # of each line, its '\n' included
    if length.min() == 1 or length.max() > MAX_CELL_CHARS + 1:   # a blank or long line
        return None
    header = data[:head].decode("ascii").split(",")
    values = _parse_compiled(data, starts, len(header))
    if values is None:
        stream = io.BytesIO(data)       # shares the bytes, no copy
        stream.seek(head + 1)
        try:
            # max_rows: the result is allocated once (not grown), fewer page faults
            values = np.loadtxt(stream, delimiter=",", comments=None, dtype=float, ndmin=2,
                                max_rows=len(starts) - 1)
        except ValueError:
            return None
    # finite and within MAX_MAGNITUDE, without (N, W) temporaries (a NaN makes min NaN)
    if values.shape != (len(starts) - 1, len(header)) or values.size == 0 or \
            not (-MAX_MAGNITUDE <= values.min() and values.max() <= MAX_MAGNITUDE):
        return None
    return _Numeric(header, data, starts, values)


def _split_lines(text: str, name: str = "") -> list[tuple[int, list[str]]]:
    """(line index, stripped cells) of every non-blank line of CSV ``text``.

    Blank lines carry nothing; they are dropped so that they do not count as rows.
    Text without quotes is split directly (5x faster than the csv module on large
    numeric tables); quoted text goes through :mod:`csv`.
    """
    if "\r" in text:  # (read_table has done this already)
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    if '"' in text:
        reader = csv.reader(io.StringIO(text))
        numbered = []
        try:
            for cells in reader:
                numbered.append((reader.line_num - 1, cells))
        except csv.Error as exc:
            reason = str(exc)
            if "field larger than field limit" in reason:
                reason = f"a quoted cell longer than {csv.field_size_limit()} characters"
            raise InputError(f"line {reader.line_num}: not valid CSV: {reason}",
                             file=name or None) from None
        lines_idx = numbered
    else:
        lines_idx = list(enumerate(ln.split(",") for ln in text.split("\n")))
    if " " in text or "\t" in text or "\x0b" in text or "\x0c" in text:
        lines_idx = [(i, [c.strip() for c in ln]) for i, ln in lines_idx]
    return [(i, ln) for i, ln in lines_idx if any(ln)]


def read_text_file(path: str | os.PathLike[str]) -> str:
    """The text of a UTF-8 file (a leading byte-order mark dropped), with an
    :class:`InputError` naming the file if unreadable."""
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError("no such file", file=str(path)) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a file", file=str(path)) from None
    except UnicodeDecodeError:
        raise InputError("not a text (UTF-8) file", file=str(path)) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=str(path)) from None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def format_number(v: float, digits: int = 10) -> str:
    """Format a float for CSV: fixed number of decimals, no '-0'."""
    s = f"{v:.{digits}f}"
    if s.startswith("-") and float(s) == 0.0:
        s = s[1:]
    return s


def check_writable(path: str | os.PathLike[str] | None) -> None:
    """Raise :class:`InputError` before any work if ``path`` cannot become a file
    (``None`` and ``"-"`` mean standard output and always pass).

    See :func:`hipcal.outputs.check_output`: the folder must exist and be writable
    (a real probe), a directory or device is refused, a FIFO or ``/dev/null`` is
    written directly.
    """
    check_output(path)


def _signed_zero(digits: int) -> str:
    """How ``%.{digits}f`` prints a negative number that rounds to zero."""
    return "-0." + "0" * digits if digits else "-0"


def _format_column(c: Sequence[object], digits: int) -> tuple[list[str], bool]:
    """Cells of one column as text, floats with ``digits`` decimals (no '-0'), others as is;
    and whether every cell is plain (needs no CSV quoting)."""
    fmt = f"%.{digits}f"
    # A negative number that rounds to zero prints as '-0.000…'; drop the sign, as
    # format_number does.
    zero = _signed_zero(digits)
    if isinstance(c, np.ndarray) and c.dtype.kind == "f":
        return [v[1:] if v == zero else v for v in (fmt % x for x in c.tolist())], True
    # Other cells as text, as the csv module writes them (str of ints and labels).
    cells = [fmt % v if isinstance(v, float | np.floating) else "" if v is None else str(v)
             for v in c]
    cells = [v[1:] if v == zero else v for v in cells]
    # One scan of the joined text instead of one per cell (a carried-through column of
    # 10^5 cells); non-str cells (ints) are plain.
    text = "\x1f".join(v for v in cells if isinstance(v, str))
    plain = not any(ch in text for ch in ',"\n\r')
    return cells, plain


#: Rows formatted in one pass by :func:`format_rows` (bounds its temporaries).
_FORMAT_BLOCK = 65_536
#: From this many rows on, a table of float columns is formatted by the compiled twin
#: (:mod:`hipcal.csvio_numba`, the same bytes): numba is loaded by then for the
#: kinematics of ``ik``/``fk`` (hipcal.backend), and Python's ``%`` costs ~0.25 us a cell.
_COMPILED_MIN_ROWS = 16_384


def _format_compiled(columns: Sequence[Sequence[object]], digits: int,
                     prefix: Sequence[str] | bytes | None) -> bytes | None:
    """:func:`format_rows` by :func:`hipcal.csvio_numba.format_block`, or None where it
    does not apply (small or non-float table, other digits, non-ASCII prefix, a value
    outside its range): the caller formats in Python then."""
    from hipcal import jit

    if not columns or not all(isinstance(c, np.ndarray) and c.ndim == 1 and
                              c.dtype in (np.float64, np.float32) for c in columns):
        return None
    n = len(columns[0])
    if n < _COMPILED_MIN_ROWS or any(len(c) != n for c in columns) or \
            (not isinstance(prefix, bytes | None) and len(prefix) != n) or \
            not jit.available():
        return None
    from hipcal import csvio_numba

    if digits != csvio_numba.DIGITS:
        return None
    if prefix is not None and not isinstance(prefix, bytes):
        prefix = ("\n".join(prefix) + "\n").encode("utf-8")      # as Table.row_block
    if prefix is None:
        pre = np.empty(0, dtype=np.uint8)
    elif not prefix.isascii():
        return None
    else:
        # (the kernel checks that it holds n lines; a copy: it takes writeable arrays)
        pre = np.frombuffer(prefix, dtype=np.uint8).copy()
    values = np.ascontiguousarray(np.column_stack(columns), dtype=np.float64)
    out = np.empty(csvio_numba.upper_bound(pre.size, n, values.shape[1]), dtype=np.uint8)
    size = csvio_numba.format_block(pre, values, out)
    if size < 0:
        return None
    return out[:size].tobytes()


def format_rows(columns: Sequence[Sequence[object]], digits: int = 10, *,
                prefix: Sequence[str] | bytes | None = None, as_bytes: bool = False
                ) -> str | bytes | None:
    """The data rows of a table as CSV text (no header), as :func:`write_table` writes
    them: floats with ``digits`` decimals (no '-0'), other cells as text.

    None when a cell needs CSV quoting (a ',' or '"' in it), or a text cell holds what
    the '-0' rule would rewrite: :func:`write_table` then writes cell by cell. Float
    array columns are formatted whole, one ``%`` pass per block of rows (several times
    faster than cell by cell). ``prefix``: text that starts each row, cells already
    joined (:meth:`Table.row_texts` of carried-through columns), then a ','; or those
    rows as one UTF-8 text, each ended by '\\n' (:meth:`Table.row_block`).
    ``as_bytes``: the text encoded (UTF-8), for :func:`write_text_blocks`; a large float
    table is then formatted without a str in between (:mod:`hipcal.csvio_numba`).
    """
    fast = _format_compiled(columns, digits, prefix)
    if fast is not None:
        return fast if as_bytes else fast.decode("ascii")
    text = _format_rows_text(columns, digits, prefix)
    return text.encode("utf-8") if as_bytes and text is not None else text


def _format_rows_text(columns: Sequence[Sequence[object]], digits: int,
                      prefix: Sequence[str] | bytes | None) -> str | None:
    """:func:`format_rows` in Python (``%``), the twin of the compiled path."""
    if isinstance(prefix, bytes):
        prefix = prefix.decode("utf-8").split("\n")
        if prefix.pop() != "":
            raise ValueError("a prefix of bytes must end each row with '\\n'")
    zero = _signed_zero(digits)
    cells: list[str] = []
    args: list[Sequence[object]] = []
    if prefix is not None:
        cells.append("%s")
        args.append(prefix)
    for c in columns:
        if isinstance(c, np.ndarray) and c.dtype.kind == "f":
            cells.append(f"%.{digits}f")
            args.append(c)
            continue
        text, plain = _format_column(c, digits)
        joined = "\x1f".join(v for v in text if isinstance(v, str))
        if not plain or zero in joined:
            return None
        cells.append("%s")
        args.append(text)
    if not args:
        return ""
    n = len(args[0])
    line = ",".join(cells) + "\n"
    out = []
    for k0 in range(0, n, _FORMAT_BLOCK):
        part = [a[k0:k0 + _FORMAT_BLOCK] for a in args]
        part = [a.tolist() if isinstance(a, np.ndarray) else a for a in part]
        flat = itertools.chain.from_iterable(zip(*part, strict=True))
        out.append((line * len(part[0])) % tuple(flat))
    text = "".join(out)
    # Only a whole float cell can read '-0.000' (text cells holding it were refused; the
    # prefix must not hold it: row_texts() says None then).
    return text.replace(zero, zero[1:]) if zero in text else text


def _table_text(header: Sequence[str], columns: Sequence[Sequence[object]], digits: int) -> str:
    rows = format_rows(columns, digits)
    if rows is not None:
        return ",".join(header) + "\n" + rows
    formatted = [_format_column(c, digits) for c in columns]
    cols = [f[0] for f in formatted]
    if not all(f[1] for f in formatted):
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(header)
        w.writerows(zip(*cols, strict=True))
        return buf.getvalue()
    # Plain cells need no quoting: join them directly.
    body = [",".join(r) for r in zip(*cols, strict=True)]
    return "\n".join([",".join(header), *body]) + "\n"


def write_table(path: str | os.PathLike[str] | None, header: Sequence[str],
                columns: Sequence[Sequence[object]], *, digits: int = 10) -> None:
    """Write columns under a header; ``None`` or ``"-"`` writes to standard output.

    Files are written atomically: a failure leaves any earlier file untouched.
    """
    write_text_blocks(path, [_table_text(header, columns, digits)])


def write_text_blocks(path: str | os.PathLike[str] | None,
                      blocks: Iterable[str | bytes]) -> None:
    """Write the concatenation of ``blocks`` (e.g. a header line and blocks of
    :func:`format_rows`, text or UTF-8 bytes): atomically to a file, or to standard
    output (``None``, ``"-"``)."""
    if path is None or str(path) == "-":
        for b in blocks:
            # as text: whatever sys.stdout is (a pipe, a StringIO) and its encoding
            sys.stdout.write(b.decode("utf-8") if isinstance(b, bytes) else b)
    else:
        # block by block into the temporary file: the whole table is never held at once
        atomic_write_bytes(path, (b if isinstance(b, bytes) else b.encode("utf-8")
                                  for b in blocks))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and rename
    (:func:`hipcal.outputs.atomic_write_text`)."""
    _outputs.atomic_write_text(path, text)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes | Iterable[bytes]) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and rename
    (:func:`hipcal.outputs.atomic_write_bytes`: FIFOs and devices are written directly)."""
    _outputs.atomic_write_bytes(path, data)
