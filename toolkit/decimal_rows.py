"""Compiled (numba, nogil) tokenizer of delimited text rows of plain decimals (the MT Manager text reader's).

A plain cell ``-?digits(.digits)?`` of at most 15 digits is ``±k / 10^d`` (its digits without the point, its
decimals): two exact doubles and one IEEE rounding, the very double ``float()`` gives for the text.  An empty
cell or ``NaN`` is NaN.  Anything else (exponents, ``+``, other words, more digits, a wrong number of cells, a
blank line, more rows than ``out`` holds) is declined, for the caller's general parser.
"""

from __future__ import annotations

import numpy as np
from numba import njit

POW10 = np.array([10.0**k for k in range(16)])


@njit(cache=True, nogil=True)
def parse_rows(buf, delim, n_cells, slot_of, out):  # noqa: ANN001, ANN201
    """Parse the rows of ``buf`` (uint8; each ends in ``\n`` or ``\r\n``) into ``out[slot_of[c], row]`` (cell
    ``c``'s slot, -1: not converted).  Returns the rows parsed, or ``-1 - offset`` of the byte it declines.

    The last byte must be ``\n`` (else the whole buffer is declined): every scan within a line stops at it, so
    no scan checks the buffer's end."""
    n = buf.size
    if n == 0:
        return 0
    if buf[n - 1] != 10:
        return -n
    p = 0
    row = 0
    while p < n:
        if buf[p] == 10 or buf[p] == 13 or row == out.shape[1]:  # a blank line (or a bare CR), or no room
            return -1 - p
        for c in range(n_cells):
            s = slot_of[c]
            start = p
            if s < 0:
                b = buf[p]
                while b != delim and b != 10 and b != 13:
                    p += 1
                    b = buf[p]
            else:
                neg = buf[p] == 45  # '-'
                p += neg
                k = 0
                first = p
                d = np.uint8(buf[p] - 48)  # (wraps: a non-digit is 10 or more)
                while d < 10:  # the whole part
                    k = k * 10 + d
                    p += 1
                    d = np.uint8(buf[p] - 48)
                digits = p - first
                dec = -1  # decimals after a point (-1: no point)
                if buf[p] == 46 and digits > 0:  # '.', then the decimals
                    p += 1
                    point = p
                    d = np.uint8(buf[p] - 48)
                    while d < 10:
                        k = k * 10 + d
                        p += 1
                        d = np.uint8(buf[p] - 48)
                    dec = p - point
                    digits += dec
                if digits > 15:
                    return -1 - p
                if digits and dec != 0:
                    v = k / POW10[max(dec, 0)]
                    out[s, row] = -v if neg else v
                elif p == start:  # empty, or NaN
                    if buf[p] == 78 and buf[p + 1] == 97 and buf[p + 2] == 78:  # (a line ends after it)
                        p += 3
                    out[s, row] = np.nan
                else:
                    return -1 - start
            # the cell ends here: at a delimiter before the next cell, at the line's end after the last
            end = delim if c < n_cells - 1 else 10
            if end == 10 and buf[p] == 13:
                p += 1
            if buf[p] != end:
                return -1 - p
            p += 1
        row += 1
    return row
