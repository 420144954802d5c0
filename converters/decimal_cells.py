"""Compiled (numba) tokenizer of delimited rows of plain decimal numbers, straight from the file's bytes.

A cell is ``-?digits(.digits)?``, ``NaN`` or empty (NaN).  Its digits without the point are an integer ``k``
and the digits after it its decimals ``d``; the value is ``±k / 10^d``: with at most 15 digits (``k < 2^53``)
both are exact doubles and IEEE division rounds the quotient once, so it is the very double ``float()``
gives for the text (the printed ``-0.0`` included).  Anything else — exponents, ``+``, other words, more than
15 significant digits, a blank line, a bare CR, a row with another cell count — stops the tokenizer: the
caller then parses that piece the general way, with its errors.  Cells not asked for are only counted.
"""

from __future__ import annotations

import numpy as np
from numba import njit

POW10 = np.array([10.0**k for k in range(16)])


@njit(cache=True, nogil=True)
def parse_rows(buf, delim, n_cells, slot_of, out):  # noqa: ANN001, ANN201
    """Parse the rows of ``buf`` (uint8; each ends in ``\\n`` or ``\\r\\n``) into ``out[slot_of[c], row]`` (cell
    ``c``'s slot, -1: not converted).  Returns the rows parsed, or ``-1 - offset`` of the byte it declines."""
    n = buf.size
    p = 0
    row = 0
    while p < n:
        if buf[p] == 10 or buf[p] == 13:  # a blank line (or a bare CR)
            return -1 - p
        for c in range(n_cells):
            s = slot_of[c]
            start = p
            if s < 0:
                while p < n and buf[p] != delim and buf[p] != 10 and buf[p] != 13:
                    p += 1
            else:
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
                    v = k / POW10[max(dec, 0)]
                    out[s, row] = -v if neg else v
                elif p == start:  # empty, or NaN
                    if p + 2 < n and buf[p] == 78 and buf[p + 1] == 97 and buf[p + 2] == 78:
                        p += 3
                    out[s, row] = np.nan
                else:
                    return -1 - start
            # the cell ends here: at a delimiter before the next cell, at the line's end after the last
            end = delim if c < n_cells - 1 else 10
            if end == 10 and p < n and buf[p] == 13:
                p += 1
            if p >= n or buf[p] != end:
                return -1 - p
            p += 1
        row += 1
    return row
