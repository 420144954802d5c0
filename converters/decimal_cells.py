"""Compiled (numba) tokenizer of delimited rows of plain decimal numbers, straight from the file's bytes.

A cell is ``-?digits(.digits)?``, ``NaN`` or empty (NaN).  Its digits without the point are an integer ``k``
and the digits after it its decimals ``d``; the value is ``±k / 10^d``: with ``k ≤ 2^53`` and ``d ≤ 22``
both are exact doubles and IEEE division rounds the quotient once, so it is the very double ``float()``
gives for the text (the printed ``-0.0`` included).  Anything else — exponents, ``+``, other words, more than
15 significant digits, a blank line, a bare CR, a row with another cell count — stops the tokenizer: the
caller then parses that piece the general way, with its errors.  Cells not asked for are only counted.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

POW10 = np.array([10.0**k for k in range(16)])


@njit(cache=True, nogil=True)
def count_lines(buf: NDArray[np.uint8]) -> int:
    """Number of ``\\n`` bytes."""
    n = 0
    for b in buf:
        n += b == 10
    return n


@njit(cache=True, nogil=True)
def parse_rows(buf, delim, n_cells, slot_of, out):  # noqa: ANN001, ANN201
    """Parse the ``\\n``-terminated rows of ``buf`` (uint8) into ``out[slot_of[c], row]`` (cell ``c``'s slot,
    -1: not converted).  Returns the rows parsed, or ``-1 - offset`` of the first byte it does not take."""
    n = buf.size
    p = 0
    row = 0
    while p < n:
        if buf[p] == 10 or buf[p] == 13:  # a blank line (or a bare CR)
            return -1 - p
        for c in range(n_cells):
            s = slot_of[c]
            if s < 0:
                while p < n and buf[p] != delim and buf[p] != 10 and buf[p] != 13:
                    p += 1
            else:
                start = p
                neg = p < n and buf[p] == 45  # '-'
                p += neg
                k = 0
                digits = 0
                dec = -1  # decimals seen after a point (-1: no point)
                while p < n:
                    b = buf[p]
                    if 48 <= b <= 57:
                        k = k * 10 + (b - 48)
                        digits += 1
                        dec += dec >= 0
                    elif b == 46 and dec < 0 and digits > 0:  # '.'
                        dec = 0
                    else:
                        break
                    p += 1
                    if digits > 15:
                        return -1 - p
                if digits and dec != 0:
                    d = max(dec, 0)
                    v = k / POW10[d]
                    out[s, row] = -v if neg else v
                elif p == start:
                    if p + 2 < n and buf[p] == 78 and buf[p + 1] == 97 and buf[p + 2] == 78:  # NaN
                        p += 3
                    out[s, row] = np.nan
                else:
                    return -1 - start
            # the cell must end here: a delimiter before the next cell, the line's end after the last
            if p >= n:
                return -1 - p
            b = buf[p]
            if c < n_cells - 1:
                if b != delim:
                    return -1 - p
                p += 1
            else:
                if b == 13 and p + 1 < n and buf[p + 1] == 10:
                    p += 1
                elif b != 10:
                    return -1 - p
                p += 1
        row += 1
    return row
