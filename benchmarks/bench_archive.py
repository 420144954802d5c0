"""Archive write and read throughput against a plain ``numpy.save``/``numpy.load`` of the same arrays.

Data: the IMU samples (t, acc, gyr, mag) of a simulated 5-sensor recording at 50 Hz (``hours`` long),
held in memory as the simulator yields them (blocks of 8192 samples per sensor).  Measured side by side,
interleaved, best of ``repeats`` (wall and CPU time):

* ``archive write`` — :class:`toolkit.archive.writer.ArchiveWriter` (archive v2 at ``simulate``'s quantum,
  compiled encoder, own MCAP writer, zstd on a worker thread), fsynced at close; also fed 1-second blocks, as
  a converter may;
* ``mcap.Writer, 1 message per call (before)`` — the foundation's path: ``mcap.writer.Writer`` with one
  ``add_message`` per 1-s block serialised by the generated protobuf class;
* ``numpy.save`` — every sensor's four arrays into one ``.npy`` stream, fsynced;
* ``archive read to numpy`` — :meth:`Archive.read_imu` of every sensor (compiled chunk decoder);
* ``mcap reader, message by message (before)`` — ``mcap``'s ``iter_messages`` + the generated protobuf class
  per message, columns to numpy;
* ``numpy.load`` — the arrays back from the ``.npy`` stream.

A "sample" is one time step of one sensor (acc + gyr + mag + timestamp, 80 bytes).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.timing import interleaved


def _simulate(hours: float) -> tuple[Any, list, dict[str, dict[str, np.ndarray]]]:
    from toolkit.model import ImuBlock
    from toolkit.simulate import SimConfig, Simulator

    sim = Simulator(SimConfig(sensors=5, duration_s=hours * 3600.0, rate_hz=50.0, seed=1))
    blocks = [b for b in sim.blocks() if isinstance(b, ImuBlock)]
    arrays = {}
    for name in (m.name for m in sim.models):
        mine = [b for b in blocks if b.sensor == name]
        arrays[name] = {k: np.concatenate([getattr(b, k) for b in mine]) for k in ("t_ns", "acc", "gyr", "mag")}
    return sim, blocks, arrays


def _one_second_blocks(blocks: list) -> list:
    from toolkit.model import ImuBlock

    out = []
    for b in blocks:
        for i in range(0, len(b), 50):
            out.append(ImuBlock(b.sensor, b.t_ns[i : i + 50], b.acc[i : i + 50], b.gyr[i : i + 50],
                                b.mag[i : i + 50]))
    return out


def run(hours: float = 1.0, repeats: int = 3) -> dict[str, Any]:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    from toolkit.archive.codec import blocks as codec
    from toolkit.archive.codec.schemas import file_descriptor_set, message_class
    from toolkit.archive.quantum import SIMULATED
    from toolkit.archive.reader import Archive
    from toolkit.archive.writer import ArchiveWriter

    imu_message = message_class(codec.IMU_SCHEMA_V1)

    def encode_imu(b: Any) -> bytes:
        m = imu_message(sensor=b.sensor, timestamp_ns=b.t_ns.tolist())
        for ch in ("acc", "gyr", "mag"):
            for j, axis in enumerate("xyz"):
                getattr(m, f"{ch}_{axis}").extend(getattr(b, ch)[:, j].tolist())
        return m.SerializeToString()

    sim, blocks, arrays = _simulate(hours)
    small = _one_second_blocks(blocks)
    n = sum(len(a["t_ns"]) for a in arrays.values())
    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-"))
    arch, arch_small, before, npy = (tmp / "a.mcap", tmp / "b.mcap", tmp / "before.mcap", tmp / "a.npy")

    def write(path: Path, bl: list) -> None:
        with ArchiveWriter(path, sim.info(), sim.sensor_infos(), force=True, quantum=SIMULATED) as w:
            for b in bl:
                w.write(b)

    def write_before() -> None:
        with open(before, "wb") as f:
            w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.ZSTD, index_types=IndexType.ALL)
            w.start()
            sid = w.register_schema(codec.IMU_SCHEMA, "protobuf", file_descriptor_set(codec.IMU_SCHEMA))
            cids = {name: w.register_channel(f"/sim/{name}/imu", "protobuf", sid) for name in arrays}
            for b in small:
                w.add_message(cids[b.sensor], log_time=int(b.t_ns[0]), data=encode_imu(b),
                              publish_time=int(b.t_ns[0]))
            w.finish()
            f.flush()
            os.fsync(f.fileno())

    def np_save() -> None:
        with open(npy, "wb") as f:
            for a in arrays.values():
                for k in ("t_ns", "acc", "gyr", "mag"):
                    np.save(f, a[k])
            f.flush()
            os.fsync(f.fileno())

    def read() -> None:
        with Archive(arch) as a:
            for name in arrays:
                a.read_imu(name)

    def read_before() -> None:
        with open(before, "rb") as f:
            reader = make_reader(f)
            for name in arrays:
                parts = [imu_message.FromString(m.data) for _, _, m in
                         reader.iter_messages(topics=[f"/sim/{name}/imu"])]
                np.concatenate([np.asarray(p.timestamp_ns, dtype=np.int64) for p in parts])
                for k in ("acc", "gyr", "mag"):
                    np.concatenate([np.stack([np.asarray(getattr(p, f"{k}_{x}")) for x in "xyz"], axis=1)
                                    for p in parts])

    def np_load() -> None:
        with open(npy, "rb") as f:
            for _ in arrays:
                for _ in range(4):
                    np.load(f)

    write(arch, blocks[:10])  # compile the kernels outside the timing
    read()
    w = interleaved({"archive write": lambda: write(arch, blocks),
                     "archive write (1-s blocks in)": lambda: write(arch_small, small),
                     "mcap.Writer, 1 message per call (before)": write_before,
                     "numpy.save": np_save}, repeats)
    r = interleaved({"archive read to numpy": read,
                     "mcap reader, message by message (before)": read_before,
                     "numpy.load": np_load}, repeats)
    # check that what was timed is right: the archive returns exactly the arrays
    with Archive(arch) as a:
        for name, arr in arrays.items():
            got = a.read_imu(name)  # at the simulate quantum: within half a quantum of what was written
            assert np.array_equal(got.t_ns, arr["t_ns"])
            for k in ("acc", "gyr", "mag"):
                half = 0.5 * 10.0 ** -SIMULATED.limit(k)
                assert np.max(np.abs(getattr(got, k) - arr[k])) <= half * (1 + 1e-9)
    sizes = {"archive write": arch.stat().st_size, "archive write (1-s blocks in)": arch_small.stat().st_size,
             "mcap.Writer, 1 message per call (before)": before.stat().st_size, "numpy.save": npy.stat().st_size}
    table: dict[str, dict[str, Any]] = {}
    for group, base in ((w, "numpy.save"), (r, "numpy.load")):
        for name, t in group.items():
            table[name] = {
                "samples/s (wall)": n / t.wall,
                "samples/s (CPU)": n / t.cpu,
                "x numpy (wall)": group[base].wall / t.wall,
                "MB": sizes[name] / 1e6 if name in sizes else None,
            }
    for p in (arch, arch_small, before, npy):
        p.unlink(missing_ok=True)
    tmp.rmdir()
    write_rate = table["archive write"]["samples/s (wall)"]
    read_rate = table["archive read to numpy"]["samples/s (wall)"]
    return {
        "title": "Archive write / read throughput",
        "data": f"IMU of a simulated 5-sensor recording, {hours:g} h at 50 Hz ({n:,} samples, 80 B each)",
        "results": table,
        "goals": {
            "write >= 3e6 samples/s (wall)": f"{write_rate:,.0f}: {'met' if write_rate >= 3e6 else 'not met'}",
            "read to numpy >= 1e7 samples/s (wall)": f"{read_rate:,.0f}: {'met' if read_rate >= 1e7 else 'not met'}",
        },
    }


if __name__ == "__main__":
    from benchmarks.run import render_result

    print(render_result("bench_archive", run()))
