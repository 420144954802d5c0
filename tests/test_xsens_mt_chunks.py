"""The archive an MT Manager export becomes does not depend on the size of the chunks it is read in.

Exports are derived from the real ``MT_012005D6_031-000`` files (rows dropped, duplicated, swapped, counters
moved to wrap at 65536, a reboot; tab, CRLF, trailing-delimiter and space dialects) and written to an archive
once read in the default 8 MiB chunks and once in small ones: the archive bytes must be the same (samples,
block windows, gap events, counts, warnings).  The rows read ahead are made few, so that most rows stream.
"""

from __future__ import annotations

import hashlib
import tempfile
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path

import numpy as np
from helpers.converted import apply_row_ops, write_archive
from helpers.counter_oracles import unwrap_by_loop
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from converters import xsens_mt
from converters.registry import ConvertOptions
from converters.xsens_mt import LATE_PACKETS, XsensMtConverter
from toolkit.model import EventBlock, ImuBlock

DATA = Path(__file__).parent / "data" / "xsens-mtmanager"
SYN = DATA / "synthetic"
EPOCH_2000 = 946_684_800_000_000_000


def archive_sha(paths: list[Path], chunk_bytes: int | None, **options) -> str:
    """sha256 of the archive the exports ``paths`` become read in ``chunk_bytes`` (None: the default)."""
    conv = XsensMtConverter() if chunk_bytes is None else XsensMtConverter(chunk_bytes=chunk_bytes)
    rec = conv.convert(paths, ConvertOptions(**options))
    with tempfile.TemporaryDirectory() as tmp:
        return hashlib.sha256(write_archive(rec, Path(tmp) / "a.mcap").read_bytes()).hexdigest()


@contextmanager
def few_rows_ahead(n: int = 100):
    """Decide the time base, rate and heading from the first ``n`` rows, so that the rest streams."""
    names = ("WINDOW_ROWS", "HEADING_SAMPLES", "RATIO_SAMPLES")
    saved = {k: getattr(xsens_mt, k) for k in names}
    try:
        for k in names:
            setattr(xsens_mt, k, n)
        yield
    finally:
        for k, v in saved.items():
            setattr(xsens_mt, k, v)


def test_gap_events_do_not_depend_on_the_read_chunk_size() -> None:
    # two runs of dropped packets, 1 s apart: one events message per block window, however the file is read
    path = SYN / "WRAP_031-000_00B421AF.txt"
    for block_s in (10.0, 0.25):
        whole = archive_sha([path], None, block_s=block_s)
        for chunk in (1024, 2048, 4096):
            assert archive_sha([path], chunk, block_s=block_s) == whole, (chunk, block_s)


# -------------------------------------------------------------------------------------------------------
# exports derived from the real trial
# -------------------------------------------------------------------------------------------------------

TRIAL = {name: DATA / f"MT_012005D6_031-000_{name}.txt" for name in ("00B421AF", "00B42263")}
DIALECTS = ("tab", "crlf", "trailing", "space")


@lru_cache(maxsize=4)
def real_rows(name: str) -> tuple[tuple[str, ...], tuple[str, ...], tuple[tuple[str, ...], ...]]:
    """Header lines, column names and the cells of every data row of a real export (plain str.split)."""
    lines = TRIAL[name].read_text().split("\n")[:-1]
    i = next(k for k, ln in enumerate(lines) if ln.startswith("PacketCounter"))
    return tuple(lines[:i]), tuple(lines[i].split("\t")), tuple(tuple(ln.split("\t")) for ln in lines[i + 1:])


def derived_export(path: Path, name: str, ops: list[str], first: int, shift: int, reboot: int | None,
                   dialect: str, stf0: int | None = None) -> list[int]:
    """Write rows ``first``.. of a real export as ``path``, row ``i`` kept, dropped, written twice or swapped
    with the next one (``ops[i]``), the counters moved by ``shift`` (mod 65536: a wrap) and restarting at 7 from
    kept row ``reboot`` on, in ``dialect``; with ``stf0``, SampleTimeFine filled (``stf0`` + 100 ticks a packet,
    wrapping its 32 bits; it goes on through the PacketCounter's reboot); returns the PacketCounter and
    SampleTimeFine cells written."""
    head, cols, rows = real_rows(name)
    rows = [list(r) for r in rows[first:first + len(ops)]]
    counters = [(int(r[0]) + shift) % 65536 for r in rows]
    if reboot is not None:
        counters = counters[:reboot] + [(7 + j) % 65536 for j in range(len(counters) - reboot)]
    for i, (r, c) in enumerate(zip(rows, counters, strict=True)):
        r[0] = f"{c:05d}"
        if stf0 is not None:  # (the real rows are consecutive packets)
            r[1] = str((stf0 + 100 * i) % 2**32)
    out = apply_row_ops(rows, ops)
    delim, eol = (" ", "\n") if dialect == "space" else ("\t", "\r\n" if dialect == "crlf" else "\n")
    end = delim if dialect == "trailing" else ""
    lines = [*head, delim.join(cols) + end]
    lines += [delim.join(c for c in r if c or dialect != "space") + end for r in out]  # space: empty cells collapse
    path.write_bytes((eol.join(lines) + eol).encode())
    return [(int(r[0]), r[1]) for r in out]


def gap_events(paths: list[Path], chunk_bytes: int, block_s: float) -> list[tuple[int, int, str]]:
    rec = XsensMtConverter(chunk_bytes=chunk_bytes).convert(paths, ConvertOptions(block_s=block_s))
    return [(s, e, label) for b in rec.blocks if isinstance(b, EventBlock)
            for s, e, label in zip(b.start_ns.tolist(), b.end_ns.tolist(), b.label, strict=True)]


OPS = st.sampled_from(["keep"] * 12 + ["drop", "twice", "swap"])
CHUNKS = st.integers(1024, 24_000)
BLOCK_S = st.sampled_from([0.03, 0.25, 10.0])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=150, max_size=400), first=st.integers(0, 2000), shift=st.integers(0, 65535),
       reboot=st.one_of(st.none(), st.integers(120, 140)), dialect=st.sampled_from(DIALECTS), chunk=CHUNKS,
       block_s=BLOCK_S, stf0=st.one_of(st.none(), st.integers(0, 2**32 - 1)))
def test_a_derived_export_becomes_the_same_archive_in_any_chunks(ops, first, shift, reboot, dialect, chunk, block_s,
                                                                 stf0):
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead():
        path = Path(tmp) / "trial_00B421AF.txt"
        written = derived_export(path, "00B421AF", ops, first, shift, reboot, dialect, stf0)
        assert archive_sha([path], chunk, block_s=block_s) == archive_sha([path], None, block_s=block_s)
        # the gap events are those of the counter unwrapped one row at a time, timed at 100 Hz from the fallback
        # start (or by SampleTimeFine, 10 kHz ticks, unwrapped the same way)
        by_loop = unwrap_by_loop([c for c, _ in written], 16, LATE_PACKETS)
        ticks, tick_ns = (by_loop.unwrapped, 10_000_000) if stf0 is None else (
            unwrap_by_loop([int(v) for _, v in written], 32, 10_000).unwrapped, 100_000)
        kept = [(u, s) for u, s, k in zip(ticks, by_loop.step, by_loop.keep, strict=True) if k]
        t = [EPOCH_2000 + (u - ticks[0]) * tick_ns for u, _ in kept]
        expected = [(t[i - 1], t[i], f"{s - 1} packets dropped") for i, (_, s) in enumerate(kept) if s > 1]
        assert gap_events([path], chunk, block_s) == expected
        base = XsensMtConverter().convert([path], ConvertOptions()).sensors[0].extra["time_base"]
        assert base == ("PacketCounter" if stf0 is None else "SampleTimeFine")


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.tuples(st.lists(OPS, min_size=150, max_size=300), st.lists(OPS, min_size=150, max_size=300)),
       firsts=st.tuples(st.integers(0, 60), st.integers(0, 60)), shift=st.integers(0, 65535), chunk=CHUNKS,
       block_s=BLOCK_S)
def test_two_exports_of_a_trial_become_the_same_archive_in_any_chunks(ops, firsts, shift, chunk, block_s):
    """Two sensors of one trial starting at different counters, with their own gaps, on one axis."""
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead():
        paths = [Path(tmp) / f"trial_{name}.txt" for name in TRIAL]
        for path, name, o, f in zip(paths, TRIAL, ops, firsts, strict=True):
            derived_export(path, name, o, f, shift, None, "tab")
        assert archive_sha(paths, chunk, block_s=block_s) == archive_sha(paths, None, block_s=block_s)


# -------------------------------------------------------------------------------------------------------
# block windows against chunk edges: rows of one byte length, so that a chunk holds a known number of rows
# -------------------------------------------------------------------------------------------------------

ROW_BYTES = 33
"""``00123\\t0.123000\\t0.000000\\t9.810000\\n``"""


def fixed_width_export(path: Path, counters: list[int]) -> None:
    """A short-header 100 Hz export of ``PacketCounter`` and ``Acc_*``, every data row :data:`ROW_BYTES` long."""
    lines = ["// Start Time: Unknown", "// Update Rate: 100.0Hz", "PacketCounter\tAcc_X\tAcc_Y\tAcc_Z"]
    lines += [f"{c % 65536:05d}\t{c % 1000 / 1000:.6f}\t{c % 7 / 7:.6f}\t9.810000" for c in counters]
    path.write_text("\n".join(lines) + "\n")
    assert all(len(ln) + 1 == ROW_BYTES for ln in lines[3:])


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(rows_per_chunk=st.integers(32, 45), rows_per_block=st.integers(1, 90), chunks=st.integers(1, 6),
       last=st.integers(0, 3), start=st.integers(0, 65535), gone=st.lists(st.integers(1, 300), max_size=3),
       ahead=st.sampled_from([30, 100, 30_000]))
def test_block_windows_at_chunk_edges_hold_exactly_their_samples(rows_per_chunk, rows_per_block, chunks, last, start,
                                                                 gone, ahead):
    """Chunks of exactly ``rows_per_chunk`` rows (the last holding ``last`` rows, 1 included), windows of
    ``rows_per_block`` packets (``rows_per_block == rows_per_chunk``: every chunk ends on a window edge; samples
    on the edges), whole windows or single rows missing: each block holds the samples of its window, in order,
    and the gap events are those of the missing packets."""
    counters = [start + i for i in range(rows_per_chunk * chunks + last)]
    dropped = {c for g in gone for c in range(start + g, start + g + (rows_per_block if g % 2 else 1))}
    counters = [c for c in counters if c == start or c not in dropped]
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead(ahead):
        path = Path(tmp) / "edges_00B421AF.txt"
        fixed_width_export(path, counters)
        block_ns = rows_per_block * 10_000_000
        rec = XsensMtConverter(chunk_bytes=rows_per_chunk * ROW_BYTES).convert(
            [path], ConvertOptions(block_s=block_ns / 1e9))
        blocks = [b for b in rec.blocks if isinstance(b, ImuBlock | EventBlock)]
    t = [EPOCH_2000 + (c - start) * 10_000_000 for c in counters]
    windows: dict[int, list[int]] = {}
    for ti in t:
        windows.setdefault((ti - EPOCH_2000) // block_ns, []).append(ti)
    events = [(a, b, f"{(b - a) // 10_000_000 - 1} packets dropped") for a, b in zip(t[:-1], t[1:], strict=True)
              if b - a > 10_000_000]
    expected: list[tuple] = []
    for k, ts in windows.items():
        expected += [("gaps", *e) for e in events if (e[1] - EPOCH_2000) // block_ns == k]
        expected.append(("imu", ts))
    got = [("imu", b.t_ns.tolist()) if isinstance(b, ImuBlock) else ("gaps", *e)
           for b in blocks for e in ([None] if isinstance(b, ImuBlock) else
                                     zip(b.start_ns.tolist(), b.end_ns.tolist(), b.label, strict=True))]
    assert got == expected
    acc = np.concatenate([b.acc for b in blocks if isinstance(b, ImuBlock)])
    np.testing.assert_array_equal(acc[:, 0], [float(f"{c % 1000 / 1000:.6f}") for c in counters])


def test_the_rate_from_sample_time_fine_is_that_of_the_first_steps_in_any_chunks() -> None:
    """No update-rate line: the rate is the median SampleTimeFine step of the first RATIO_SAMPLES steps, exactly
    those (60 steps of 100 ticks, then 101 ticks: 100 Hz from the first 100 steps, not 99.0 Hz from the file)."""
    head, cols, rows = real_rows("00B421AF")
    stf = [0, *(100 * min(i, 60) + 101 * max(0, i - 60) for i in range(1, 400))]
    lines = ["//  DeviceId: 00B421AF", "\t".join(cols)]
    lines += ["\t".join([r[0], str(s), *r[2:]]) for r, s in zip(rows[:400], stf, strict=True)]
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead(100):
        path = Path(tmp) / "stf_00B421AF.txt"
        path.write_text("\n".join(lines) + "\n")
        for chunk in (1024, 4096, None):
            conv = XsensMtConverter() if chunk is None else XsensMtConverter(chunk_bytes=chunk)
            s = conv.convert([path], ConvertOptions()).sensors[0]
            assert (s.nominal_rate_hz, s.extra["sample_time_fine_ticks_per_packet"]) == (100.0, 100.0), chunk


def test_a_chunk_whose_rows_are_all_dropped_streams_on() -> None:
    """A stuck PacketCounter (one packet repeated over whole chunks, from the second on) drops every row of those
    chunks: the blocks go on after them as in one chunk (it was an UnboundLocalError)."""
    counters = [*range(1000, 1010), *[1009] * 80, *range(1010, 1150)]
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead(30):
        path = Path(tmp) / "stuck_00B421AF.txt"
        fixed_width_export(path, counters)
        whole = archive_sha([path], None, block_s=0.25)
        for rows_per_chunk in (32, 40):
            assert archive_sha([path], rows_per_chunk * ROW_BYTES, block_s=0.25) == whole
        rec = XsensMtConverter(chunk_bytes=32 * ROW_BYTES).convert([path], ConvertOptions(block_s=0.25))
        t = np.concatenate([b.t_ns for b in rec.blocks if isinstance(b, ImuBlock)])
    np.testing.assert_array_equal(t, EPOCH_2000 + np.arange(150) * 10_000_000)
    assert rec.sensors[0].extra["repeated_packets"] == 80


def test_after_a_sample_time_fine_reboot_the_samples_go_on_one_packet_later() -> None:
    """PacketCounter and SampleTimeFine both restart (a sensor reboot) at row 150: on the SampleTimeFine axis the
    row after it comes one packet (10 ms at 100 Hz) after the row before, as the warning says (it came one 0.1 ms
    tick later), whether the reboot is among the rows read ahead or streamed after them."""
    head, cols, rows = real_rows("00B421AF")
    cells = [(5000 + i, 3_000_000 + 100 * i) if i < 150 else (10 + i - 150, 700 + 100 * (i - 150)) for i in range(400)]
    lines = [*head, "\t".join(cols)]
    lines += ["\t".join([f"{pc:05d}", str(stf), *r[2:]]) for r, (pc, stf) in zip(rows, cells, strict=False)]
    with tempfile.TemporaryDirectory() as tmp, few_rows_ahead(100):
        path = Path(tmp) / "reboot_00B421AF.txt"
        path.write_text("\n".join(lines) + "\n")
        for chunk in (2048, None):
            conv = XsensMtConverter() if chunk is None else XsensMtConverter(chunk_bytes=chunk)
            rec = conv.convert([path], ConvertOptions(block_s=0.25))
            t = np.concatenate([b.t_ns for b in rec.blocks if isinstance(b, ImuBlock)])
            assert rec.sensors[0].extra["time_base"] == "SampleTimeFine"
            np.testing.assert_array_equal(t, EPOCH_2000 + np.arange(400) * 10_000_000)
        assert archive_sha([path], 2048, block_s=0.25) == archive_sha([path], None, block_s=0.25)
