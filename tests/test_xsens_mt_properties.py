"""Hypothesis property tests of the MT Manager text parser: random exports written and parsed back.

Each example writes an export the way MT Manager does — a random header style, delimiter, subset of column
groups, zero-padded or plain counters with random gaps and a wrap, empty or ``NaN`` cells, CRLF, a BOM — and
checks that the converter reads back exactly the printed numbers, the counter's time axis and the gaps.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from converters.registry import ConvertOptions
from converters.xsens_mt import XsensMtConverter
from converters.xsens_mt_header import KNOWN_GROUPS, read_header, sniff
from converters.xsens_mt_table import MtTableReader
from toolkit.model import ImuBlock

DATA_GROUPS = {g: KNOWN_GROUPS[g] for g in ("acc", "gyr", "mag", "quat", "euler", "mat")}
DELIMS = ["\t", ",", ";", " "]


@st.composite
def exports(draw):
    delim = draw(st.sampled_from(DELIMS))
    style = draw(st.sampled_from(["short", "long", "none"]))
    groups = draw(st.lists(st.sampled_from(sorted(DATA_GROUPS)), min_size=1, max_size=6, unique=True))
    groups = [g for g in DATA_GROUPS if g in groups]  # MT Manager's column order
    with_stf = draw(st.booleans())
    stf0 = draw(st.one_of(st.none(), st.integers(0, 2**32 - 1))) if with_stf else None  # None: empty cells
    with_date = draw(st.booleans())
    with_utc = draw(st.booleans())
    n = draw(st.integers(min_value=1, max_value=60))
    start = draw(st.integers(min_value=0, max_value=65535))
    steps = draw(st.lists(st.integers(min_value=1, max_value=4), min_size=n - 1, max_size=n - 1))
    pad = draw(st.booleans())
    crlf = draw(st.booleans())
    bom = draw(st.booleans())
    nan_word = draw(st.sampled_from(["", "NaN"])) if delim != " " else "NaN"
    columns = ["PacketCounter"]
    columns += ["SampleTimeFine"] if with_stf else []
    columns += list(KNOWN_GROUPS["date"]) if with_date else []
    columns += list(KNOWN_GROUPS["utc"]) if with_utc else []
    data_cols = [c for g in groups for c in DATA_GROUPS[g]]
    columns += data_cols
    counters = [start]
    for s in steps:
        counters.append(counters[-1] + s)
    values = draw(st.lists(st.lists(st.one_of(
        st.floats(min_value=-100, max_value=100, allow_nan=False).map(lambda v: f"{v:.6f}"),
        st.just("NaN")), min_size=len(data_cols), max_size=len(data_cols)), min_size=n, max_size=n))
    return dict(delim=delim, style=style, groups=groups, columns=columns, data_cols=data_cols, counters=counters,
                values=values, pad=pad, crlf=crlf, bom=bom, nan_word=nan_word, stf0=stf0,
                chunk=draw(st.sampled_from([1024, 1 << 20])),
                block_s=draw(st.sampled_from([0.05, 1.0])))


def write_export(path: Path, ex: dict) -> None:
    lines = []
    if ex["style"] == "short":
        lines += ["// Start Time: Unknown", "// Update Rate: 100.0Hz", "// Filter Profile: human (46.1)",
                  "// Option Flags: AHS Disabled ICC Disabled ", "// Firmware Version: 4.0.2"]
    elif ex["style"] == "long":
        lines += ["// General information: ", "//  MT Manager version: 2022.2.0 ", "// Device information: ",
                  "//  DeviceId: 00B42D4B", "//  ProductCode: MTW2-3A7G6", "// Coordinate system: ENU"]
    d = ex["delim"]
    lines.append(d.join(ex["columns"]))
    n_time = len(ex["columns"]) - len(ex["data_cols"]) - 1
    c0 = ex["counters"][0]
    for c, vals in zip(ex["counters"], ex["values"], strict=True):
        raw = c % 65536
        cells = [f"{raw:05d}" if ex["pad"] else str(raw)] + [""] * n_time  # device left time cells empty
        if ex["stf0"] is not None:  # SampleTimeFine: 100 ticks of 10 kHz a packet at 100 Hz, 32-bit wrap
            cells[1] = str((ex["stf0"] + 100 * (c - c0)) % 2**32)
        cells += [v if v != "NaN" else ex["nan_word"] for v in vals]
        lines.append(d.join(cells))
    eol = "\r\n" if ex["crlf"] else "\n"
    body = eol.join(lines) + eol
    path.write_bytes((b"\xef\xbb\xbf" if ex["bom"] else b"") + body.encode())


def cell(v: str) -> float:
    return math.nan if v in ("", "NaN") else float(v)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(exports())
def test_random_exports_parse_back_exactly(ex: dict) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trial_00B42D4B.txt"
        write_export(path, ex)
        assert sniff(path.read_bytes()[:65536])
        header = read_header(path)
        assert header.columns == ex["columns"]
        # the table parser: every printed cell back exactly, NaN where empty/NaN
        chunks = list(MtTableReader(header, chunk_bytes=ex["chunk"]))
        got = {c: np.concatenate([ch.columns[c] for ch in chunks]) for c in ex["columns"]}
        raw = [c % 65536 for c in ex["counters"]]
        np.testing.assert_array_equal(got["PacketCounter"], raw)
        if ex["stf0"] is not None:
            c0 = ex["counters"][0]
            np.testing.assert_array_equal(got["SampleTimeFine"],
                                          [(ex["stf0"] + 100 * (c - c0)) % 2**32 for c in ex["counters"]])
        for j, name in enumerate(ex["data_cols"]):
            np.testing.assert_array_equal(got[name], [cell(r[j]) for r in ex["values"]])
        # the converter: time axis from the unwrapped counter, gaps counted
        stf_rate = ex["stf0"] is not None and len(ex["counters"]) > 1  # the rate follows from SampleTimeFine
        rate = None if ex["style"] == "short" or stf_rate else 100.0
        rec = XsensMtConverter(chunk_bytes=ex["chunk"]).convert(
            [path], ConvertOptions(rate_hz=rate, block_s=ex["block_s"]))
        s = rec.sensors[0]
        assert s.nominal_rate_hz == 100.0
        assert s.extra["time_base"] == ("SampleTimeFine" if ex["stf0"] is not None else "PacketCounter")
        steps = np.diff(ex["counters"])
        assert s.extra["gaps"] == int(np.count_nonzero(steps > 1))
        assert s.extra["dropped_packets"] == int(np.sum(steps[steps > 1] - 1))
        imu = [b for b in rec.blocks if isinstance(b, ImuBlock)]
        channels = [g for g in ex["groups"] if g in ("acc", "gyr", "mag")]
        if not channels:
            assert not imu
            return
        t = np.concatenate([b.t_ns for b in imu])
        np.testing.assert_array_equal(t - rec.info.start_ns,
                                      (np.array(ex["counters"]) - ex["counters"][0]) * 10_000_000)
        for ch in channels:
            arr = np.concatenate([getattr(b, ch) for b in imu])
            for k, name in enumerate(DATA_GROUPS[ch]):
                j = ex["data_cols"].index(name)
                np.testing.assert_array_equal(arr[:, k], [cell(r[j]) for r in ex["values"]])


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, 65535), steps=st.lists(st.integers(1, 3000), min_size=1, max_size=80),
       cuts=st.lists(st.integers(1, 79), max_size=5, unique=True))
def test_counter_unwrapper_in_chunks_equals_unwrap_counter(start, steps, cuts):
    """Forward-only counters (gaps < half the range): same as the whole-array oracles, however chunked."""
    from helpers.counter_oracles import unwrap_counter, unwrap_with_reboots

    from toolkit.conventions import CounterUnwrapper

    true = np.concatenate([[start], start + np.cumsum(steps)])
    raw = true % 65536
    cuts = sorted(c for c in cuts if c < raw.size)
    un = CounterUnwrapper(16, 64)
    parts = [un(raw[a:b]) for a, b in zip([0, *cuts], [*cuts, raw.size], strict=True)]
    u = np.concatenate([p[0] for p in parts])
    keep = np.concatenate([p[1] for p in parts])
    step = np.concatenate([p[2] for p in parts])
    # steps of 1..3000 packets are neither late packets (a step back) nor reboots (more than half the range)
    np.testing.assert_array_equal(u, true)
    np.testing.assert_array_equal(u, unwrap_counter(raw, 16))
    np.testing.assert_array_equal(u, unwrap_with_reboots(raw, 16).unwrapped)
    assert keep.all() and step.tolist() == [1, *steps]
    assert un.wraps == int(true[-1] >> 16) and un.reboots == 0 and un.late == 0
