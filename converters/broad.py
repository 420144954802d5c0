"""BROAD benchmark trials (Laidig et al., *Data* 6(7):72, 2021): HDF5, one IMU with optical ground truth.

One file is one trial of one IMU at the attribute ``sampling_rate``: ``imu_acc`` m/s², ``imu_gyr`` rad/s and
``imu_mag`` µT in the sensor frame; ``opt_quat`` (w, x, y, z) sensor -> ENU from optical motion capture (NaN
where occluded) -> ``orientation/reference``; ``movement`` -> the event track ``movement`` (half-open
intervals of consecutive true samples).  ``trials.json`` beside the file describes the trial.  The files hold
no absolute time: sample ``i`` is at ``start + round(i · 1e9 / sampling_rate)`` with the documented fallback
start :data:`FALLBACK_START_NS` (2021-07-01, when BROAD was published) unless ``start_ns``.  Datasets are read
in blocks, so memory does not grow with the trial.  Details: docs/formats.md.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from converters.boundary import Facts, build, check_rate, frame_override, seconds_per_block, start_time
from converters.csv_stream import RobustMagnitude, cut_blocks
from converters.registry import ConvertOptions, register
from converters.runs import RunTracker
from toolkit.errors import InputFormatError, UserError
from toolkit.model import Block, EventBlock, Recording, SensorInfo

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
SHAPES = {"imu_acc": (3,), "imu_gyr": (3,), "imu_mag": (3,), "opt_quat": (4,), "movement": ()}
"""The datasets a trial must hold and the shape of one row of each."""
FALLBACK_START_NS = 1_625_097_600_000_000_000
"""2021-07-01T00:00:00Z: start time used when neither the file nor ``start_ns`` gives one."""
SENSOR = "imu"
MAG_SCALE_ROWS = 1 << 16
"""Rows of ``imu_mag`` read at a time for its robust magnitude."""
MOVEMENT_TRACK = "movement"


def _open(path: Path):  # noqa: ANN202 - h5py.File
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise InputFormatError(path, f"an HDF5 file that cannot be opened: truncated or damaged ({e})") from None


def _check_stored(path: Path, dset) -> None:  # noqa: ANN001 - h5py.Dataset
    """Refuse a dataset that declares more rows than the file stores (missing chunks would read as zeros)."""
    if dset.chunks is None or dset.size == 0:
        return  # contiguous: reading past the end of the file fails, and says so (see _read)
    expected = int(np.prod([-(-n // c) for n, c in zip(dset.shape, dset.chunks, strict=True)]))
    if (stored := dset.id.get_num_chunks()) < expected:
        raise InputFormatError(path, f"dataset {dset.name.lstrip('/')} declares {dset.shape[0]:,} rows but the file "
                               f"stores {stored:,} of its {expected:,} chunks: truncated or damaged")


def _read(path: Path, f, name: str, i0: int, i1: int) -> np.ndarray:  # noqa: ANN001 - h5py.File
    """Rows ``i0:i1`` of dataset ``name``; a damaged dataset (a corrupt compressed chunk) is an input error."""
    try:
        return np.asarray(f[name][i0:i1], dtype=bool if name == "movement" else np.float64)
    except (OSError, ValueError) as e:
        raise InputFormatError(path, f"dataset {name} rows {i0}-{i1 - 1} cannot be read: the file is damaged "
                               f"({e})") from None


def _missing(f) -> list[str]:  # noqa: ANN001 - h5py.File
    """What a BROAD trial needs that ``f`` lacks."""
    return [k for k in SHAPES if k not in f] + ([] if "sampling_rate" in f.attrs else ["attribute sampling_rate"])


def _trial_description(path: Path) -> dict | None:
    """The trial's entry in ``trials.json`` next to the file (``None`` when absent or not listed)."""
    try:
        entry = json.loads((path.parent / "trials.json").read_text(encoding="utf-8")).get("trials", {})[path.stem]
    except (ValueError, OSError, AttributeError, KeyError, TypeError):
        return None
    return dict(entry) if isinstance(entry, dict) else None


def _check_trial(path: Path, f) -> tuple[float, int, float]:  # noqa: ANN001 - h5py.File
    """``(sampling rate Hz, rows, robust |imu_mag| µT)`` of a trial whose datasets agree; else an input error."""
    if missing := _missing(f):
        raise InputFormatError(path, f"not a BROAD trial: missing {', '.join(missing)}; expected datasets "
                               f"{', '.join(SHAPES)} and attribute sampling_rate")
    try:
        fs = check_rate(float(f.attrs["sampling_rate"]), path, "attribute sampling_rate")
    except (TypeError, ValueError):
        raise InputFormatError(path, "attribute sampling_rate: expected a rate in Hz") from None
    n = int(f["imu_acc"].shape[0])
    for k, row in SHAPES.items():
        if f[k].shape != (n, *row):
            raise InputFormatError(path, f"dataset {k} has shape {f[k].shape}; expected {(n, *row)}")
        _check_stored(path, f[k])
    magnitude = RobustMagnitude()
    for i0 in range(0, n, MAG_SCALE_ROWS):  # in blocks: memory does not grow with the trial
        magnitude.add(_read(path, f, "imu_mag", i0, min(n, i0 + MAG_SCALE_ROWS)))
    try:
        return fs, n, magnitude.value() if n else 1.0
    except ValueError:
        raise InputFormatError(path, "dataset imu_mag has no finite, non-zero sample to scale by") from None


class BroadConverter:
    name = "broad"
    description = "BROAD benchmark trial (HDF5 with imu_acc/imu_gyr/imu_mag/opt_quat/movement)"

    def sniff(self, path: Path, head: bytes) -> bool:
        """HDF5 magic (at offset 0 or a power-of-two offset ≥ 512), then BROAD's datasets and attribute."""
        if not any(head[o : o + 8] == HDF5_MAGIC for o in (0, 512, 1024, 2048, 4096, 8192, 16384, 32768)):
            return False
        with _open(path) as f:  # HDF5 is no other format's: one that cannot be opened is refused as damaged
            return not _missing(f)

    def convert(self, paths: list[Path], options: ConvertOptions) -> Recording:
        if len(paths) != 1:
            raise UserError(f"broad: one trial file per archive (got {len(paths)}: "
                            f"{', '.join(p.name for p in paths)}); convert each trial on its own")
        path = Path(paths[0])
        frame_override(options)  # checked like everywhere, though BROAD's reference is ENU by definition
        with _open(path) as f:
            fs, n, mag_scale = _check_trial(path, f)
            info_text = f.attrs.get("info", "")
        if isinstance(info_text, bytes):
            info_text = info_text.decode("utf-8", "replace")
        warnings: list[str] = []
        start_ns, clock = start_time(options, None, FALLBACK_START_NS, "fallback:broad-publication", warnings)
        if (trial := _trial_description(path)) is None:
            warnings.append("trials.json not found next to the file (or trial not listed): no description")
        sensor = SensorInfo(name=SENSOR, product="myon aktos-t", nominal_rate_hz=fs, channels=("acc", "gyr", "mag"),
                            orientation_sources=("reference",), extra={
                                "mag_unit": "uT", "mag_scale": mag_scale, "reference": "OptiTrack opt_quat (optical)"})
        return build(Facts(
            self.name, [path], [sensor], _blocks(path, n, fs, start_ns, mag_scale, options.block_s), {SENSOR: path},
            start_ns, clock, {"header": "ENU (opt_quat wrt. ENU, y aligned with magnetic north)", "detected": "ENU",
                              "assumed": False}, warnings, subject="broad", session=path.stem,
            extra={"trial": path.stem, "trial_description": trial, "file_info": str(info_text), "sampling_rate_hz": fs,
                   "samples": n, "not_converted": ["opt_pos"],
                   "time_fallback": "sample i at start + round(i*1e9/sampling_rate) ns; no absolute time in file"}),
            options)


def _blocks(path: Path, n: int, fs: float, start_ns: int, mag_scale: float, block_s: float) -> Iterator[Block]:
    """The trial's IMU and reference blocks (the field divided by ``mag_scale``), and its movement intervals."""
    per = seconds_per_block(fs, block_s, fs)
    movement = RunTracker(0, int(round(1e9 / fs)), ends_after_last=True)
    with _open(path) as f:
        for i0 in range(0, n, per):
            i1 = min(i0 + per, n)
            t = start_ns + np.rint(np.arange(i0, i1, dtype=np.float64) * (1e9 / fs)).astype(np.int64)
            acc, gyr, mag, q = (_read(path, f, k, i0, i1) for k in ("imu_acc", "imu_gyr", "imu_mag", "opt_quat"))
            q[~np.all(np.isfinite(q), axis=1)] = np.nan
            yield from cut_blocks(t, per, [(SENSOR, acc, gyr, mag / mag_scale, q)])
            yield from _movement(*movement.feed(_read(path, f, "movement", i0, i1).astype(np.int64), t))
    yield from _movement(*movement.finish())


def _movement(starts: np.ndarray, ends: np.ndarray, _: np.ndarray) -> Iterator[EventBlock]:
    if starts.size:
        yield EventBlock(MOVEMENT_TRACK, starts, ends, [MOVEMENT_TRACK] * starts.size, SENSOR)


register(BroadConverter())
