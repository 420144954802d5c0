"""BROAD benchmark trials (Laidig et al., *Data* 6(7):72, 2021): HDF5, one IMU with optical ground truth.

One file is one trial of one IMU on a hand-held board, sampled at the attribute ``sampling_rate``
(285.714 Hz).  Datasets:

* ``imu_acc`` m/s² (with gravity), ``imu_gyr`` rad/s, ``imu_mag`` µT — all in the sensor frame;
* ``opt_quat`` (w, x, y, z) sensor -> ENU from optical motion capture whose y axis is already aligned with
  magnetic north (checked on trials 02 and 07 to ~2°), NaN where markers were occluded;
* ``movement`` (bool): the samples the benchmark scores;
* ``opt_pos`` m (board position; not part of the archive model and not converted).

The archive gets ``/<subject>/imu/imu`` (mag divided by its robust magnitude, unit and scale kept in
metadata), ``/<subject>/imu/orientation/reference`` (``opt_quat`` with its NaN rows kept as missing) and
the event track ``movement``: half-open intervals ``[first, last + one period)`` of consecutive samples
where the mask is true.  The trial's description and groups from ``trials.json`` (when it lies next to the
file) and the file's own ``info`` attribute go into the recording metadata.

Time: the files hold no absolute time.  Sample ``i`` is at ``start + round(i · 1e9 / sampling_rate)`` ns,
with ``start`` = ``--start`` when given (clock source ``--start``), else the documented fallback
:data:`FALLBACK_START_NS` = 2021-07-01T00:00:00Z, the month BROAD was published (clock source
``fallback:broad-publication``): the relative time is exact, the absolute date is not.

Samples are read from the file one block at a time (h5py slices), so memory does not grow with the trial;
only the magnetometer scale (the median of ‖m‖) reads ``imu_mag`` whole first (n × 3 floats: 1.3 MB for a
3-minute trial; BROAD trials last at most 6 minutes).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from converters.registry import ConvertOptions, register, source_file
from toolkit import __version__
from toolkit.archive.topics import sanitize_name
from toolkit.conventions import check_log_time, robust_field_scale
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, EventBlock, ImuBlock, OrientationBlock, Recording, RecordingInfo, SensorInfo

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
REQUIRED = ("imu_acc", "imu_gyr", "imu_mag", "opt_quat", "movement")
FALLBACK_START_NS = 1_625_097_600_000_000_000
"""2021-07-01T00:00:00Z: start time used when neither the file nor ``--start`` gives one."""
SENSOR = "imu"
MOVEMENT_TRACK = "movement"


def _open(path: Path):  # noqa: ANN202 - h5py.File
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise InputFormatError(path, f"not a readable HDF5 file ({e})") from None


def _looks_like_broad(f) -> bool:  # noqa: ANN001 - h5py.File
    return all(k in f for k in REQUIRED) and "sampling_rate" in f.attrs


def _trial_description(path: Path) -> dict | None:
    """The trial's entry in ``trials.json`` next to the file (``None`` when absent or not listed)."""
    meta = path.parent / "trials.json"
    if not meta.is_file():
        return None
    try:
        trials = json.loads(meta.read_text(encoding="utf-8")).get("trials", {})
    except (ValueError, OSError, AttributeError):
        return None
    entry = trials.get(path.stem)
    return dict(entry) if isinstance(entry, dict) else None


class BroadConverter:
    name = "broad"
    description = "BROAD benchmark trial (HDF5 with imu_acc/imu_gyr/imu_mag/opt_quat/movement)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """HDF5 magic (at offset 0 or a power-of-two offset ≥ 512), then BROAD's datasets and attribute."""
        if not any(head[o : o + 8] == HDF5_MAGIC for o in (0, 512, 1024, 2048, 4096, 8192, 16384, 32768)):
            return False
        try:
            import h5py

            with h5py.File(path, "r") as f:
                return _looks_like_broad(f)
        except (OSError, ValueError):
            return False

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"broad: one trial file per archive (got {len(paths)}: "
                            f"{', '.join(p.name for p in paths)}); convert each trial on its own")
        path = Path(paths[0])
        with _open(path) as f:
            if not _looks_like_broad(f):
                missing = [k for k in REQUIRED if k not in f] + (["attribute sampling_rate"]
                                                                 if "sampling_rate" not in f.attrs else [])
                raise InputFormatError(path, f"not a BROAD trial: missing {', '.join(missing)}; expected datasets "
                                       f"{', '.join(REQUIRED)} and attribute sampling_rate")
            fs = float(f.attrs["sampling_rate"])
            if not np.isfinite(fs) or fs <= 0:
                raise InputFormatError(path, f"attribute sampling_rate is {fs!r}; expected a positive rate in Hz")
            n = int(f["imu_acc"].shape[0])
            for k in REQUIRED:
                shape = f[k].shape
                want = (n, 4) if k == "opt_quat" else (n,) if k == "movement" else (n, 3)
                if shape != want:
                    raise InputFormatError(path, f"dataset {k} has shape {shape}; expected {want}")
            info_text = f.attrs.get("info", "")
            if isinstance(info_text, bytes):
                info_text = info_text.decode("utf-8", "replace")
            mag_scale = robust_field_scale(f["imu_mag"][()]) if n else 1.0

        if options.start_ns is not None:
            start_ns, clock = check_log_time(options.start_ns, "--start"), "--start"
        else:
            start_ns, clock = FALLBACK_START_NS, "fallback:broad-publication"
        trial = _trial_description(path)
        info = RecordingInfo(
            subject=sanitize_name(options.subject or "broad"),
            session=path.stem,
            start_ns=start_ns,
            clock_source=clock,
            frame="ENU",
            source_frame={"header": "ENU (opt_quat wrt. ENU, y aligned with magnetic north)",
                          "detected": "ENU", "assumed": False},
            units={"acc": "m/s^2", "gyr": "rad/s", "mag": "normalised (|m| ~ 1)"},
            converter=self.name,
            converter_version=__version__,
            sources=[source_file(path)],
            extra={"trial": path.stem, "trial_description": trial, "file_info": str(info_text),
                   "sampling_rate_hz": fs, "samples": n,
                   "not_converted": ["opt_pos"],
                   "time_fallback": "sample i at start + round(i*1e9/sampling_rate) ns; no absolute time in file"},
        )
        if trial is None:
            info.warnings.append("trials.json not found next to the file (or trial not listed): no description")
        sensor = SensorInfo(
            name=SENSOR,
            device_id="",
            product="myon aktos-t",
            nominal_rate_hz=fs,
            channels=("acc", "gyr", "mag"),
            orientation_sources=("reference",),
            extra={"mag_unit": "uT", "mag_scale": mag_scale, "reference": "OptiTrack opt_quat (optical)"},
        )
        return Recording(info, [sensor], _blocks(path, n, fs, start_ns, mag_scale, options.block_s))


def _sample_times(start_ns: int, fs: float, i0: int, i1: int) -> np.ndarray:
    return start_ns + np.rint(np.arange(i0, i1, dtype=np.float64) * (1e9 / fs)).astype(np.int64)


def _blocks(path: Path, n: int, fs: float, start_ns: int, mag_scale: float, block_s: float) -> Iterator[Block]:
    per = max(1, int(round(block_s * fs)))
    period_ns = int(round(1e9 / fs))
    open_start: int | None = None  # start time of a movement interval still open at the block end
    last_true_ns = 0
    with _open(path) as f:
        for i0 in range(0, n, per):
            i1 = min(i0 + per, n)
            t = _sample_times(start_ns, fs, i0, i1)
            acc = np.asarray(f["imu_acc"][i0:i1], dtype=np.float64)
            gyr = np.asarray(f["imu_gyr"][i0:i1], dtype=np.float64)
            mag = np.asarray(f["imu_mag"][i0:i1], dtype=np.float64) / mag_scale
            yield ImuBlock(SENSOR, t, acc, gyr, mag)
            q = np.asarray(f["opt_quat"][i0:i1], dtype=np.float64)
            q[~np.all(np.isfinite(q), axis=1)] = np.nan
            yield OrientationBlock(SENSOR, "reference", t, q)
            mov = np.asarray(f["movement"][i0:i1], dtype=bool)
            starts, ends, open_start, last_true_ns = _intervals(mov, t, open_start, last_true_ns, period_ns)
            if starts:
                yield EventBlock(MOVEMENT_TRACK, np.array(starts, np.int64), np.array(ends, np.int64),
                                 [MOVEMENT_TRACK] * len(starts), SENSOR)
    if open_start is not None:
        yield EventBlock(MOVEMENT_TRACK, np.array([open_start], np.int64), np.array([last_true_ns + period_ns]),
                         [MOVEMENT_TRACK], SENSOR)


def _intervals(mov: np.ndarray, t: np.ndarray, open_start: int | None, last_true_ns: int,
               period_ns: int) -> tuple[list[int], list[int], int | None, int]:
    """Close the movement intervals that end in this block; carry one that is still open."""
    starts: list[int] = []
    ends: list[int] = []
    if mov.size == 0:
        return starts, ends, open_start, last_true_ns
    prev = open_start is not None
    edges = np.diff(np.concatenate([[prev], mov]).astype(np.int8))
    rises = np.flatnonzero(edges == 1)
    falls = np.flatnonzero(edges == -1)
    cur = open_start
    fi = 0
    if cur is not None:
        if falls.size:
            starts.append(cur)
            ends.append(int(t[falls[0] - 1]) + period_ns if falls[0] > 0 else last_true_ns + period_ns)
            fi = 1
            cur = None
    for r in rises:
        s = int(t[r])
        if fi < falls.size and falls[fi] > r:
            starts.append(s)
            ends.append(int(t[falls[fi] - 1]) + period_ns)
            fi += 1
        else:
            cur = s
    if mov[-1]:
        last_true_ns = int(t[-1])
    return starts, ends, cur, last_true_ns


register(BroadConverter())
