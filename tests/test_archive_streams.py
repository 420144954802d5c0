"""Property tests of the archive's whole write and read path on random block streams: interleaved sensors and
channels, blocks of 1 sample to several kernel batches, gaps, values with 0 to 15 decimals, NaN, ±inf, -0.0,
subnormals and huge values, exact and declared quanta, chunks far smaller than a message.

Every stream is written twice, with the encoder thread (its encodes made to finish late at random) and
encoding in line: the bytes must be the same.  Read back with :class:`~toolkit.archive.reader.Archive`, every
value is bit for bit what was written (within half the declared quantum where one is), every time is; nothing
is lost or repeated at a message, batch, chunk or file boundary; the official ``mcap`` reader reads every
message with consecutive sequence numbers, and the schema's own rules (``helpers.archive_v2_oracle``) decode
each to the same samples.  Time windows (on a sample, between samples, before the first, after the last) give
exactly the samples inside them, whichever way they are read; a day or hour split holds every sample once."""

from __future__ import annotations

import contextlib
import random
import threading
import time
from pathlib import Path
from unittest import mock

import numpy as np
from helpers.archive_v2_oracle import imu_message, orientation_message
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from toolkit.archive import writer as writer_module
from toolkit.archive.codec import blocks_v2
from toolkit.archive.container import mcap_writer
from toolkit.archive.quantum import Quantum
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter, SplitArchiveWriter
from toolkit.model import EventBlock, ImuBlock, OrientationBlock, RecordingInfo, SensorInfo

T0 = 1_704_067_200 * 10**9 + 123_456_789  # 2024-01-01, odd ns
LATE = 9_000_000_000 * 10**9  # year 2255: order-2 residuals of the times overflow int64 on the way
SPECIAL = np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324, -2.2e-308, 1e300, 2.0**60, 1e-9, 123456789.123])
SENSORS = [SensorInfo("S1", nominal_rate_hz=100.0, channels=("acc", "gyr", "mag"), orientation_sources=("reference",)),
           SensorInfo("S2", nominal_rate_hz=100.0, channels=("acc", "mag"))]
IMU_TOPICS = {"S1": "imu1", "S2": "imu2"}
ORIENTATION = {"S1": "reference", "S2": "seed"}


def _values(rng: np.random.Generator, n: int, width: int) -> np.ndarray:
    """``(n, width)`` values of one block: printed with 0 to 15 decimals, float64 noise, large rounded values or
    a constant; sometimes a few odd values among them."""
    mode = int(rng.integers(0, 4))
    if mode == 0:
        d = int(rng.integers(0, 16))
        v = np.array([float(f"{x:.{d}f}") for x in rng.normal(0, 10, n * width)]).reshape(n, width)
    elif mode == 1:
        v = rng.normal(0, 1, (n, width))
    elif mode == 2:
        v = np.round(rng.normal(0, 1e6, (n, width)), int(rng.integers(0, 4)))
    else:
        v = np.full((n, width), float(rng.normal()))
    if rng.random() < 0.3:
        k = int(rng.integers(1, 4))
        v.reshape(-1)[rng.integers(0, n * width, k)] = rng.choice(SPECIAL, k)
    return v


def _stream(seed: int, steps: int, late: bool = False) -> list[ImuBlock | OrientationBlock | EventBlock]:
    """Blocks of two sensors' imu and orientation channels and an event track, interleaved at random: mostly
    1 to 80 samples, some of hundreds, a few of more than one kernel batch (16384); steps of 1 ns to 10 ms,
    gaps of 1 ns to an hour; S1 drops its gyroscope now and then (another message layout)."""
    rng = np.random.default_rng(seed)
    nxt: dict[str, int] = {}
    out: list[ImuBlock | OrientationBlock | EventBlock] = []
    for _ in range(steps):
        kind = str(rng.choice(["imu1", "imu1", "imu2", "ori1", "ori2", "events"]))
        r = rng.random()
        n = (int(rng.integers(1, 4)) if r < 0.3 else int(rng.integers(1, 80)) if r < 0.8
             else int(rng.integers(100, 700)) if r < 0.98 else int(rng.integers(16_000, 20_000)))
        t = nxt.get(kind, (LATE if late else T0) + int(rng.integers(0, 10**9)))
        if rng.random() < 0.1:
            t += int(rng.choice([1, 10**6, 10**9, 3 * 10**9, 3600 * 10**9]))
        step = int(rng.choice([10_000_000, 1_000_000, 9_999_999, 1]))
        ts = t + np.concatenate([[0], np.cumsum(rng.integers(step, step + 1 + step // 10, n - 1))]).astype(np.int64)
        nxt[kind] = int(ts[-1]) + step
        if kind == "imu1":
            out.append(ImuBlock("S1", ts, _values(rng, n, 3), None if rng.random() < 0.2 else _values(rng, n, 3),
                                _values(rng, n, 3)))
        elif kind == "imu2":
            out.append(ImuBlock("S2", ts, _values(rng, n, 3), None, _values(rng, n, 3)))
        elif kind == "events":
            m = int(rng.integers(1, 4))
            out.append(EventBlock("labels", ts[:1] + np.arange(m), ts[:1] + 5 + np.arange(m),
                                  [f"l{i}" for i in range(m)], "S1"))
        else:
            sensor = "S1" if kind == "ori1" else "S2"
            q = rng.normal(size=(n, 4))
            q = q / np.linalg.norm(q, axis=1, keepdims=True) if rng.random() < 0.7 else _values(rng, n, 4)
            if rng.random() < 0.2:
                q[rng.integers(0, n)] = np.nan
            out.append(OrientationBlock(sensor, ORIENTATION[sensor], ts, q))
    return out


def _late_encodes(seed: int) -> contextlib.AbstractContextManager:
    """Encodes on the encoder thread finish after a random delay (0-3 ms), so the writer meets them done and not
    done in every order."""
    real = blocks_v2.encode_payloads
    pick = random.Random(seed)

    def slow(*args: object) -> tuple:
        if threading.current_thread().name.startswith("archive-encode") and pick.random() < 0.5:
            time.sleep(pick.random() * 0.003)
        return real(*args)

    return mock.patch.object(blocks_v2, "encode_payloads", slow)


def _write(path: Path, blocks: list, chunk: int, quantum: Quantum, *, in_line: bool, seed: int = 0) -> bytes:
    with contextlib.ExitStack() as stack:
        if in_line:  # as at one core (OMP_NUM_THREADS=1): no encoder or compressor thread
            stack.enter_context(mock.patch.object(writer_module, "available_cores", lambda: 1))
            stack.enter_context(mock.patch.object(mcap_writer, "available_cores", lambda: 1))
        else:
            stack.enter_context(_late_encodes(seed))
        with ArchiveWriter(path, RecordingInfo(subject="P", start_ns=T0), SENSORS, chunk_size=chunk,
                           quantum=quantum) as w:
            assert (w._encoder is None) == in_line
            for b in blocks:
                w.write(b)
    return path.read_bytes()


def _expected(blocks: list, sensor: str, kind: str) -> tuple[np.ndarray, dict[str, np.ndarray | None]]:
    """The times and columns written on one channel, NaN where a block lacked a column."""
    if kind == "imu":
        mine = [b for b in blocks if isinstance(b, ImuBlock) and b.sensor == sensor]
        cols = {}
        for ch in ("acc", "gyr", "mag"):
            parts = [getattr(b, ch) for b in mine]
            cols[ch] = None if all(p is None for p in parts) else np.concatenate(
                [np.full((len(b), 3), np.nan) if p is None else p for b, p in zip(mine, parts, strict=True)])
    else:
        mine = [b for b in blocks if isinstance(b, OrientationBlock) and b.sensor == sensor]
        cols = {"q": np.concatenate([b.q for b in mine]) if mine else None}
    return (np.concatenate([b.t_ns for b in mine]) if mine else np.empty(0, np.int64)), cols


def _assert_stored(got: np.ndarray, want: np.ndarray, limit: int) -> None:
    """Exact channels bit for bit; at a declared quantum within half of it, except the non-finite values (a
    message column holding one is stored as float64: bit for bit)."""
    if limit < 0:
        assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist()
        return
    finite = np.isfinite(want)
    assert got[~finite].view(np.uint64).tolist() == want[~finite].view(np.uint64).tolist()
    w = want[finite]
    assert np.all(np.abs(got[finite] - w) <= 0.5 * 10.0**-limit * (1 + 1e-9) + 2.3e-16 * np.abs(w))


def _assert_reads_back(path: Path, blocks: list, quantum: Quantum) -> None:
    with Archive(path) as a:
        for s in SENSORS:
            t, cols = _expected(blocks, s.name, "imu")
            if t.size:
                got = a.read_imu(s.name)
                np.testing.assert_array_equal(got.t_ns, t)
                assert a.sensor_stats[s.name]["samples"] == t.size
                for ch, want in cols.items():
                    if want is None:
                        assert getattr(got, ch) is None
                    else:
                        _assert_stored(getattr(got, ch), want, quantum.limit(ch))
            t, cols = _expected(blocks, s.name, "orientation")
            if t.size:
                got = a.read_orientation(s.name, ORIENTATION[s.name])
                np.testing.assert_array_equal(got.t_ns, t)
                _assert_stored(got.q, cols["q"], quantum.limit("orientation", s.name, ORIENTATION[s.name]))
        want_events = [(int(x), lab) for b in blocks if isinstance(b, EventBlock) for x, lab in zip(b.start_ns, b.label,
                                                                                                     strict=True)]
        got_events = [(int(x), lab) for b in a.iter_events() for x, lab in zip(b.start_ns, b.label, strict=True)]
        assert got_events == want_events
        every = sum(len(b) for b in a.iter_blocks() if not isinstance(b, EventBlock))
        assert every == sum(len(b) for b in blocks if not isinstance(b, EventBlock))


def _assert_official_reader_agrees(path: Path, blocks: list) -> None:
    """The ``mcap`` package reads every message (CRCs checked): per channel, sequences 0, 1, 2, ... in file order,
    log times rising, each block message's log time its first sample's; decoded by the schema's rules, they hold
    every sample written."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        seqs: dict[int, list[int]] = {}
        logs: dict[int, list[int]] = {}
        samples: dict[str, list[np.ndarray]] = {}
        n = 0
        for schema, channel, m in r.iter_messages(log_time_order=False):
            n += 1
            seqs.setdefault(channel.id, []).append(m.sequence)
            logs.setdefault(channel.id, []).append(m.log_time)
            if schema.name.endswith(("ImuBlock", "OrientationBlock")):
                d = (imu_message if schema.name.endswith("ImuBlock") else orientation_message)(m.data)
                assert int(d["t_ns"][0]) == m.log_time == m.publish_time
                samples.setdefault(channel.topic, []).append(d["t_ns"])
    assert n == summary.statistics.message_count == sum(summary.statistics.channel_message_counts.values())
    for cid, s in seqs.items():
        assert s == list(range(len(s))), summary.channels[cid].topic
        assert logs[cid] == sorted(logs[cid])
    for s in SENSORS:
        for kind, topic in (("imu", f"/P/{s.name}/imu"), ("orientation", f"/P/{s.name}/orientation/"
                                                                          f"{ORIENTATION[s.name]}")):
            t, _ = _expected(blocks, s.name, kind)
            got = np.concatenate(samples[topic]) if topic in samples else np.empty(0, np.int64)
            np.testing.assert_array_equal(got, t)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 60),
       chunk=st.sampled_from([100, 700, 4096, 16384, 1 << 20]), late=st.booleans(),
       quantum=st.sampled_from([Quantum(), Quantum(acc=3, gyr=9, mag=0, orientation=7), Quantum(acc=15, gyr=6)]))
def test_any_block_stream_reads_back_exactly_and_gives_the_same_bytes_with_or_without_the_encoder_thread(
        tmp_path_factory, seed: int, steps: int, chunk: int, late: bool, quantum: Quantum) -> None:
    tmp = tmp_path_factory.mktemp("stream")
    blocks = _stream(seed, steps, late)
    threaded = _write(tmp / "threaded.mcap", blocks, chunk, quantum, in_line=False, seed=seed)
    assert _write(tmp / "in-line.mcap", blocks, chunk, quantum, in_line=True) == threaded
    _assert_reads_back(tmp / "threaded.mcap", blocks, quantum)
    _assert_official_reader_agrees(tmp / "threaded.mcap", blocks)


def _windows(rng: np.random.Generator, t: np.ndarray) -> list[tuple[int | None, int | None]]:
    """Windows with ends on a sample, one ns either side of one, at random, before the first sample, after the
    last; open at either end; empty and reversed ones too."""
    first, last = int(t[0]), int(t[-1])

    def end() -> int:
        s = int(t[rng.integers(0, t.size)])
        return int(rng.choice([s, s + 1, s - 1, first - 10**9, first, last, last + 1, last + 10**9,
                               int(rng.integers(first - 10**9, last + 10**9))]))

    out: list[tuple[int | None, int | None]] = [(None, None)]
    for _ in range(4):
        a, b = end(), end()
        out += [(min(a, b), max(a, b)), (a, a), (max(a, b), min(a, b)), (None, b), (a, None)]
    return out


def _assert_windows(paths: Path | list[Path], blocks: list, seed: int) -> None:
    rng = np.random.default_rng(seed)
    with Archive(paths) as a:
        for s in SENSORS:
            for kind in ("imu", "orientation"):
                t, _ = _expected(blocks, s.name, kind)
                if not t.size:
                    continue
                whole = a.read_imu(s.name) if kind == "imu" else a.read_orientation(s.name, ORIENTATION[s.name])
                values = whole.acc if kind == "imu" else whole.q
                for lo, hi in _windows(rng, t):
                    sel = np.ones(t.size, dtype=bool)
                    if lo is not None:
                        sel &= t >= lo
                    if hi is not None:
                        sel &= t < hi
                    if kind == "imu":
                        got = a.read_imu(s.name, lo, hi)
                        np.testing.assert_array_equal(got.t_ns, t[sel])
                        if got.acc is not None or sel.any():
                            assert got.acc.view(np.uint64).tolist() == values[sel].view(np.uint64).tolist()
                        reads = [list(a.iter_imu(s.name, lo, hi, per_chunk=p)) for p in (False, True)]
                    else:
                        got = a.read_orientation(s.name, ORIENTATION[s.name], lo, hi)
                        np.testing.assert_array_equal(got.t_ns, t[sel])
                        assert got.q.view(np.uint64).tolist() == values[sel].view(np.uint64).tolist()
                        reads = [list(a.iter_orientation(s.name, ORIENTATION[s.name], lo, hi, per_chunk=p))
                                 for p in (False, True)]
                    reads += [[b for b in a.iter_blocks(lo, hi, per_chunk=p) if not isinstance(b, EventBlock)
                               and b.sensor == s.name and isinstance(b, ImuBlock) == (kind == "imu")
                               and getattr(b, "source", ORIENTATION[s.name]) == ORIENTATION[s.name]]
                              for p in (False, True)]
                    for read in reads:
                        assert all(len(b) for b in read)
                        got_t = np.concatenate([b.t_ns for b in read]) if read else np.empty(0, np.int64)
                        np.testing.assert_array_equal(got_t, t[sel])


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 40), chunk=st.sampled_from([700, 4096, 1 << 20]))
def test_time_windows_hold_exactly_the_samples_inside_them(tmp_path_factory, seed: int, steps: int,
                                                           chunk: int) -> None:
    tmp = tmp_path_factory.mktemp("windows")
    blocks = _stream(seed, steps)
    _write(tmp / "a.mcap", blocks, chunk, Quantum(), in_line=False, seed=seed)
    _assert_windows(tmp / "a.mcap", blocks, seed)


def _shifted(b: ImuBlock | OrientationBlock | EventBlock, dt: int) -> ImuBlock | OrientationBlock | EventBlock:
    if isinstance(b, ImuBlock):
        return ImuBlock(b.sensor, b.t_ns + dt, b.acc, b.gyr, b.mag)
    if isinstance(b, OrientationBlock):
        return OrientationBlock(b.sensor, b.source, b.t_ns + dt, b.q)
    return EventBlock(b.track, b.start_ns + dt, b.end_ns + dt, b.label, b.sensor)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), steps=st.integers(1, 40), split=st.sampled_from(["day", "hour"]),
       before=st.integers(1, 5 * 10**9), chunk=st.sampled_from([700, 1 << 20]))
def test_a_split_recording_holds_every_sample_once_in_the_file_of_its_period(
        tmp_path_factory, seed: int, steps: int, split: str, before: int, chunk: int) -> None:
    """The stream starts up to 5 s before a UTC midnight or full hour, so blocks straddle the boundary."""
    tmp = tmp_path_factory.mktemp("split")
    period = {"day": 86_400 * 10**9, "hour": 3_600 * 10**9}[split]
    blocks = _stream(seed, steps)
    first = min(int(b.start_ns[0] if isinstance(b, EventBlock) else b.t_ns[0]) for b in blocks)
    blocks = [_shifted(b, (first // period + 1) * period - before - first) for b in blocks]
    with SplitArchiveWriter(tmp / "r.mcap", RecordingInfo(subject="P", start_ns=T0), SENSORS, split=split,
                            chunk_size=chunk) as w:
        for b in blocks:
            w.write(b)
    _assert_reads_back(tmp, blocks, Quantum())
    for p in w.paths:
        with Archive(p) as a:
            periods = {int(x) for b in a.iter_blocks(per_chunk=True) if not isinstance(b, EventBlock)
                       for x in np.unique(b.t_ns // period)}
            assert len(periods) <= 1, p.name
        with open(p, "rb") as f:
            r = make_reader(f, validate_crcs=True)
            assert sum(1 for _ in r.iter_messages()) == r.get_summary().statistics.message_count
    _assert_windows(w.paths, blocks, seed)
