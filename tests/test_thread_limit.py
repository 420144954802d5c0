"""``OMP_NUM_THREADS=1`` (what Dask sets in every worker process) keeps gyrofree's helper threads off: the
archive is written and read on the caller's thread alone, with the same bytes, the same samples, and a bad
chunk CRC still found.  Run in child processes, as the limit is read when the modules load."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.archive.reader import Archive
from toolkit.archive.verify import scan
from toolkit.thread_pool import available_cores

WRITE_AND_READ = """
import sys, threading
import numpy as np
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.errors import UserError
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo

out, bad = sys.argv[1], sys.argv[2]
t0, n = 1_700_000_000 * 10**9, 60_000
rng = np.random.default_rng(4)
t = t0 + np.arange(n, dtype=np.int64) * 10_000_000
acc, mag = rng.standard_normal((n, 3)), rng.standard_normal((n, 3))
with ArchiveWriter(out, RecordingInfo(subject="P1", start_ns=t0), [SensorInfo("S1", nominal_rate_hz=100.0)],
                   chunk_size=64 * 1024) as w:
    for i in range(0, n, 500):
        w.write(ImuBlock("S1", t[i:i + 500], acc[i:i + 500], None, mag[i:i + 500]))
    writing = {th.name.rstrip("_0123456789") for th in threading.enumerate()}  # the writer's, while it is open
with Archive(out) as a:
    imu = a.read_imu("S1")
assert np.array_equal(imu.t_ns, t) and np.array_equal(imu.acc, acc) and np.array_equal(imu.mag, mag)
try:
    with Archive(bad) as a:
        a.read_imu("S1")
    print("no error")
except UserError as e:
    print(e)
print(sorted(writing | {th.name.rstrip("_0123456789") for th in threading.enumerate()}))
"""


def _child(env: dict[str, str], *args: Path) -> list[str]:
    r = subprocess.run([sys.executable, "-c", WRITE_AND_READ, *map(str, args)], capture_output=True, text=True,
                       env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


@pytest.mark.parametrize("value", ["1", "2", "1000", "0", "many", None])
def test_available_cores_is_the_affinity_at_most_omp_num_threads(monkeypatch: pytest.MonkeyPatch,
                                                                 value: str | None) -> None:
    if value is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", value)
    cpus = len(os.sched_getaffinity(0))
    assert available_cores() == {"1": 1, "2": min(2, cpus), "1000": cpus}.get(value or "", cpus)


def test_one_thread_gives_the_same_bytes_samples_and_crc_check(tmp_path: Path) -> None:
    base = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    # a damaged copy: one chunk's stored CRC changed, its compressed records intact
    _child({**base, "OMP_NUM_THREADS": "1"}, tmp_path / "src.mcap", tmp_path / "src.mcap")
    data = bytearray((tmp_path / "src.mcap").read_bytes())
    chunk = scan(tmp_path / "src.mcap").chunks[1]
    data[chunk.offset + 33] ^= 0x01  # opcode, length, start, end, uncompressed size (1 + 4 * 8 bytes), then CRC
    (tmp_path / "bad.mcap").write_bytes(bytes(data))

    threaded = _child({**base, "OMP_NUM_THREADS": "2"}, tmp_path / "threaded.mcap", tmp_path / "bad.mcap")
    single = _child({**base, "OMP_NUM_THREADS": "1"}, tmp_path / "single.mcap", tmp_path / "bad.mcap")
    assert (tmp_path / "threaded.mcap").read_bytes() == (tmp_path / "single.mcap").read_bytes()
    assert single[0] == threaded[0] and "CRC of the chunk's contents does not match" in single[0], single
    assert ast.literal_eval(single[1]) == ["MainThread"], single
    if len(os.sched_getaffinity(0)) > 1:  # the helpers exist where a second core does
        assert any(n.startswith(("gyrofree-", "mcap-zstd", "archive-encode")) for n in ast.literal_eval(threaded[1])), \
            threaded
    with Archive(tmp_path / "single.mcap") as a:
        assert a.read_imu("S1").t_ns.size == 60_000 and np.isfinite(a.read_imu("S1").acc).all()
