"""Compiled twins of :func:`hipcal.csvio.format_rows` and of the numeric fast path's
parser for large float tables (numba).

``"%.10f" % x`` costs ~0.25 us per cell in Python: on ``hipcal ik`` / ``fk`` of 10^5-10^6
rows the output's numbers cost more than the kernels that computed them (issue 13). This
loop writes the same bytes: each cell is the correctly rounded (round half to even, as
Python's ``%`` rounds the exact binary value) fixed-point text with 10 decimals, from
exact integer arithmetic on the double's mantissa and exponent, no float rounding
anywhere. Cells outside 2^-40 <= |x| < 1e7 (and not 0) are refused (the kernel returns
-1 and the caller formats in Python); below 2^-40 a cell rounds to 0 and is written
``0.0000000000`` (no '-0', as :func:`hipcal.csvio.format_number`).

:func:`parse_rows` reads the plain decimal cells of a large input table (``[+-]d.d``:
ik/fk's attitudes and modules) 4x faster than ``np.loadtxt`` and gives the same doubles:
a cell of at most 2^53 - 1 in its digits m and d <= 22 decimals is m / 10^d, both exact
doubles, and one IEEE division rounds it correctly (Clinger's fast path), as ``float``
does. Any other cell (exponents, more digits) leaves the table to ``np.loadtxt``.

Imported only for large tables, so that small commands never load numba.
"""

from __future__ import annotations

import numpy as np

from hipcal import jit

__all__ = ["format_block", "upper_bound", "parse_rows", "DIGITS", "MAX_ABS"]

#: Decimals the compiled path writes (the CSV default).
DIGITS = 10
#: Largest |x| the compiled path formats (10^7: the scaled value stays below 2^63).
MAX_ABS = 1e7

_njit = jit.Kernels(globals(), cache=True, nogil=True, error_model="numpy")


@_njit
def _scaled(x, bits):  # pragma: no cover - compiled
    """round_half_even(|x| 10^10) exactly, for 2^-40 <= |x| < 1e7 (0 below); ``bits`` is
    the IEEE-754 pattern of x (int64), its mantissa and exponent read off directly."""
    if abs(x) < 9.094947017729282e-13:        # 2^-40: |x| 10^10 < 0.01 rounds to 0
        return np.int64(0)
    # |x| = m 2^(E - 1075), m the 53-bit mantissa (x is normal in this range)
    m = (bits & 0xFFFFFFFFFFFFF) | 0x10000000000000
    # |x| 10^10 = m 5^10 2^(E - 1065): P = m 5^10 (< 2^77) in two limbs, then P / 2^k
    k = 1065 - ((bits >> 52) & 0x7FF)         # 19 <= k <= 82 in this range
    a = (m & 0xFFFFFFFF) * 9765625
    lo = a & 0xFFFFFFFF
    hi = (m >> 32) * 9765625 + (a >> 32)      # P = hi 2^32 + lo, hi < 2^46
    if k > 32:
        s = k - 32
        q = hi >> s
        half = (hi >> (s - 1)) & 1
        rest = lo != 0 or (hi & ((np.int64(1) << (s - 1)) - 1)) != 0
    elif k == 32:
        q = hi
        half = (lo >> 31) & 1
        rest = (lo & 0x7FFFFFFF) != 0
    else:
        q = (hi << (32 - k)) | (lo >> k)
        half = (lo >> (k - 1)) & 1
        rest = (lo & ((np.int64(1) << (k - 1)) - 1)) != 0
    if half == 1 and (rest or (q & 1) == 1):
        q += 1
    return q


@_njit
def _put_pairs(v, out, end, n_pairs, pairs):  # pragma: no cover - compiled
    """The last 2 n_pairs decimal digits of v (>= 0) ending before out[end]."""
    for j in range(n_pairs):
        d = v % 100
        v //= 100
        out[end - 2 * j - 2] = pairs[2 * d]
        out[end - 2 * j - 1] = pairs[2 * d + 1]


@_njit
def _put_cell(x, bits, out, pos, pairs):  # pragma: no cover - compiled
    """Write x with 10 decimals at out[pos:]; the position after it."""
    q = _scaled(x, bits)
    if bits < 0 and q != 0:
        out[pos] = 45                          # '-'
        pos += 1
    ip = q // 10000000000
    fp = q - ip * 10000000000
    # integer part: its digits, most significant first
    nd = 1
    t = ip
    while t >= 10:
        t //= 10
        nd += 1
    for j in range(nd - 1, -1, -1):
        out[pos + j] = 48 + ip % 10
        ip //= 10
    pos += nd
    out[pos] = 46                              # '.'
    _put_pairs(fp, out, pos + 11, 5, pairs)
    return pos + 11


@_njit
def format_block(prefix, values, out):  # pragma: no cover - compiled
    """Rows ``prefix line + ',' + cells`` (or the cells alone for an empty ``prefix``)
    into ``out`` (uint8, at least :func:`upper_bound` long); returns the bytes written,
    or -1 (nothing usable) when a value is outside the compiled range or ``prefix`` does
    not hold N lines.

    ``prefix`` (uint8) holds one line per row, each ended by '\\n'; ``values`` (N, K).
    """
    n, k = values.shape
    bits = values.view(np.int64)
    pairs = np.empty(200, dtype=np.uint8)     # "00" "01" ... "99"
    for d in range(100):
        pairs[2 * d] = 48 + d // 10
        pairs[2 * d + 1] = 48 + d % 10
    for r in range(n):
        for c in range(k):
            x = values[r, c]
            if not abs(x) < 1e7:             # NaN and inf too
                return -1
    pos = 0
    src = 0
    size = prefix.shape[0]
    with_prefix = size > 0
    for r in range(n):
        if with_prefix:
            while src < size and prefix[src] != 10:
                out[pos] = prefix[src]
                pos += 1
                src += 1
            if src == size:                    # fewer than n lines (or no last '\n')
                return -1
            src += 1
        for c in range(k):
            if c > 0 or with_prefix:
                out[pos] = 44                  # ','
                pos += 1
            pos = _put_cell(values[r, c], bits[r, c], out, pos, pairs)
        out[pos] = 10                          # '\n'
        pos += 1
    if with_prefix and src != size:            # more than n lines
        return -1
    return pos


def upper_bound(n_prefix: int, n: int, k: int) -> int:
    """Bytes :func:`format_block` may write: the prefix, then per cell ',' and at most
    '-' + 7 integer digits + '.' + 10 decimals, and a newline per row."""
    return n_prefix + n * (k * 20 + 1)


@_njit
def parse_rows(buf, starts, out):  # pragma: no cover - compiled
    """Parse the lines of ``buf`` (uint8; line r is ``buf[starts[r]:starts[r + 1] - 1]``)
    into ``out`` (N, W) float64: 0, or -1 (``out`` unusable) where a line is not W cells
    ``[+-]digits[.digits]`` (a digit at least) of fewer than 2^53 in their digits and
    at most 22 decimals. Such a cell is exactly m / 10^d, one correctly rounded division
    of exact doubles: the double ``float`` reads."""
    n, w = out.shape
    pow10 = np.empty(23)
    p10 = 1.0
    for d in range(23):                       # 10^0 .. 10^22, all exact in float64
        pow10[d] = p10
        p10 *= 10.0
    for r in range(n):
        p = starts[r]
        end = starts[r + 1] - 1
        for c in range(w):
            neg = False
            if p < end and (buf[p] == 45 or buf[p] == 43):    # '-' '+'
                neg = buf[p] == 45
                p += 1
            m = 0
            digits = 0
            decimals = 0
            dot = False
            while p < end:
                ch = buf[p]
                if 48 <= ch <= 57:
                    m = m * 10 + (ch - 48)    # < 2^57: no int64 overflow
                    if m >= 9007199254740992:  # 2^53: no longer exact
                        return -1
                    digits += 1
                    if dot:
                        decimals += 1
                elif ch == 46 and not dot:     # '.'
                    dot = True
                else:
                    break
                p += 1
            if digits == 0 or decimals > 22:
                return -1
            v = np.float64(m) / pow10[decimals]
            out[r, c] = -v if neg else v     # '-0' is -0.0, as float('-0')
            if c < w - 1:
                if p >= end or buf[p] != 44:   # ','
                    return -1
                p += 1
        if p != end:
            return -1
    return 0
