"""Property tests of the compiled decimal tokenizer (:func:`toolkit.decimal_rows.parse_rows`) against Python's
``float()``: a plain decimal cell gives the very same double (bit for bit, ``-0.0`` included), ``NaN`` and
empty cells NaN, and anything else (exponents, ``+``, words, too many digits, a wrong cell count, blank
lines) is declined — never read as a wrong number — and then read by the general path like before."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from converters.xsens_mt_header import read_header
from converters.xsens_mt_table import MtTableReader
from toolkit.decimal_rows import parse_rows

PLAIN = re.compile(r"-?[0-9]+(\.[0-9]+)?")


def plain(cell: str) -> bool:
    return cell in ("", "NaN") or (PLAIN.fullmatch(cell) is not None and sum(ch.isdigit() for ch in cell) <= 15)


def value(cell: str) -> float:
    return math.nan if cell in ("", "NaN") else float(cell)


digits = st.text("0123456789", min_size=1, max_size=9)
decimal = st.builds(lambda sign, a, b: f"{sign}{a}{'.' + b if b else ''}", st.sampled_from(["", "-"]), digits,
                    st.one_of(st.just(""), digits))
odd_numbers = st.one_of(
    st.builds(lambda m, e: f"{m}e{e}", decimal, st.integers(-30, 30)),  # exponents
    st.builds(lambda m: "+" + m, decimal),
    st.text("0123456789", min_size=16, max_size=20),  # more digits than a double holds exactly
)
"""Cells the tokenizer declines that are mostly numbers all the same (``float()`` reads all but ``+-…``)."""
odd = st.one_of(odd_numbers,
                st.sampled_from(["nan", "inf", "-inf", "N/A", "1.", ".5", "-", "1.2.3", " 1", "1 ", "--1", "0x10"]))
cells = st.one_of(decimal, decimal, decimal, st.sampled_from(["", "NaN", "-0", "-0.000", "007", "0.000001"]), odd)


def bits(a: np.ndarray) -> np.ndarray:
    return np.where(np.isnan(a), np.nan, a).view(np.int64)  # one NaN pattern; -0.0 stays apart from 0.0


@settings(max_examples=300, deadline=None)
@given(rows=st.lists(st.lists(cells, min_size=3, max_size=3), min_size=1, max_size=8),
       delim=st.sampled_from(["\t", ",", ";"]), crlf=st.booleans(), skip=st.integers(0, 2))
def test_plain_cells_equal_float_and_others_are_declined(rows, delim, crlf, skip):
    eol = "\r\n" if crlf else "\n"
    text = "".join(delim.join(r) + eol for r in rows).encode()
    buf = np.frombuffer(text, dtype=np.uint8)
    slot_of = np.array([-1 if c == skip else (c if c < skip else c - 1) for c in range(3)])
    out = np.full((2, len(rows)), 7.0)
    n = parse_rows(buf, ord(delim), 3, slot_of, out)
    wanted = [[r[c] for c in range(3) if c != skip] for r in rows]
    if all(plain(c) for r in wanted for c in r) and all(delim not in c and "\r" not in c for r in rows for c in r):
        assert n == len(rows)
        expect = np.array([[value(c) for c in r] for r in wanted]).T
        np.testing.assert_array_equal(bits(out), bits(expect))
    else:
        assert n < 0


def test_wrong_cell_count_and_blank_lines_are_declined():
    slot_of = np.array([0, 1])
    for text in (b"1\t2\t3\n", b"1\n", b"1\t2\n\n3\t4\n", b"1\t2\r3\t4\n", b"1\t2"):
        assert parse_rows(np.frombuffer(text, dtype=np.uint8), 9, 2, slot_of, np.empty((2, 3))) < 0


def _parses(cell: str) -> bool:
    try:
        return math.isfinite(float(cell)) and "." not in (cell[0], cell[-1]) and not cell.startswith(("-.", "+."))
    except ValueError:
        return False


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.lists(st.one_of(decimal, odd_numbers.filter(_parses)),
                              min_size=3, max_size=3), min_size=1, max_size=6))
def test_reader_gives_float_values_whatever_path(tmp_path_factory, rows):
    """Through :class:`MtTableReader`: a chunk with exponents falls back to the general parse, same values."""
    path = Path(tmp_path_factory.mktemp("cells")) / "cells_00B42D4B.txt"
    body = "".join(f"{i}\t" + "\t".join(r) + "\n" for i, r in enumerate(rows))
    path.write_text("// Update Rate: 100.0Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n" + body)
    chunks = list(MtTableReader(read_header(path)))
    for k, name in enumerate(("Acc_X", "Acc_Y", "Acc_Z")):
        got = np.concatenate([c.columns[name] for c in chunks])
        np.testing.assert_array_equal(bits(got), bits(np.array([float(r[k]) for r in rows])))


def test_a_chunk_of_shorter_rows_than_the_chunk_before(tmp_path, monkeypatch):
    """The reader sizes a chunk's columns from the rows of the chunk before; a chunk of many more (shorter)
    rows is parsed again with room for every line (by the tokenizer, not the general parse), same values."""
    import converters.xsens_mt_table as table

    calls = []
    monkeypatch.setattr(table, "parse_rows", lambda *a: calls.append(a[-1].shape[1]) or parse_rows(*a))
    monkeypatch.setattr(table.pacsv, "read_csv", None)  # (the general parse is not called)
    path = tmp_path / "long_rows_00B42D4B.txt"
    short, long = ["0\t1\t2"] * 300, ["-123456.123456789\t98765.4321\t0.000000001"] * 300
    body = "".join(f"{i}\t{r}\n" for i, r in enumerate(long + short))
    path.write_text("// Update Rate: 100.0Hz\nPacketCounter\tAcc_X\tAcc_Y\tAcc_Z\n" + body)
    chunks = list(MtTableReader(read_header(path), chunk_bytes=1024))
    assert sum(c.n for c in chunks) == 600 and len(calls) > len(chunks)  # a chunk was parsed twice
    got = np.concatenate([c.columns["Acc_X"] for c in chunks])
    np.testing.assert_array_equal(bits(got), bits(np.array([float(r.split("\t")[0]) for r in long + short])))
    assert [c.first_line for c in chunks] == [3 + sum(c.n for c in chunks[:k]) for k in range(len(chunks))]
