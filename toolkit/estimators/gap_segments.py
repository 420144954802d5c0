"""Offline estimators built on a streaming segment smoother: feeding it across time gaps (a gap longer than
the limit ends the smoother's segment) and the estimator skeleton around it (the first samples held back
until the local field is known, then everything streamed).  ``gyrofree`` and ``zerophase`` are such
estimators."""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from toolkit.estimators.base import Estimator


class SegmentSmoother(Protocol):
    """A streaming smoother: ``push`` rows (acc m/s², mag normalised, sensor frame) and get the quaternions
    ``(w, x, y, z)`` it has finished; ``flush`` ends the current segment and returns the rest."""

    def push(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def flush(self) -> NDArray[np.float64]: ...


def push_across_gaps(core: SegmentSmoother, t: NDArray[np.int64] | None, acc: NDArray[np.float64],
                     mag: NDArray[np.float64], last_t: int | None,
                     max_gap_ns: float) -> tuple[NDArray[np.float64], int | None]:
    """Push the rows to ``core``, flushing it at every step of ``t`` (int64 ns) longer than ``max_gap_ns``,
    the step from ``last_t`` (the previous block's last time) included.  Returns the finished quaternions
    and the new ``last_t``.  Without times the rows are pushed as one run."""
    if t is None or acc.shape[0] == 0:
        return core.push(acc, mag), last_t
    t = np.asarray(t, dtype=np.int64)
    prev = np.concatenate([[t[0] if last_t is None else last_t], t[:-1]])
    cuts = np.flatnonzero((t - prev).astype(np.float64) > max_gap_ns)
    out = []
    edges = [0, *cuts.tolist(), t.size]
    for i0, i1 in zip(edges[:-1], edges[1:], strict=True):
        if i0 in cuts:
            out.append(core.flush())
        if i1 > i0:
            out.append(core.push(acc[i0:i1], mag[i0:i1]))
    return (np.concatenate(out) if out else np.empty((0, 4))), int(t[-1])


class SegmentedEstimator(Estimator):
    """The streaming skeleton of an offline acc + mag estimator whose smoother needs the local field.

    Until the field's magnitude and dip are known (given as parameters, else learned by
    :meth:`learn_field` from the first ``init_s`` seconds) the samples are held back; then the smoother is
    made (:meth:`make_smoother`) and every block is pushed through it across time gaps longer than
    ``max_gap_s`` (each ends a segment).  A subclass validates its parameters and calls :meth:`begin`.
    """

    inputs: ClassVar[tuple[str, ...]] = ("acc", "mag")

    def check_parameters(self, positive: tuple[str, ...] = (), non_negative: tuple[str, ...] = ()) -> None:
        """Raise ValueError naming the first parameter of ``positive`` that is not > 0 or of ``non_negative``
        that is not >= 0 (NaN is neither), or a sample rate that is not a finite number > 0 Hz."""
        if not (self.fs > 0 and math.isfinite(self.fs)):
            raise ValueError(f"{self.name}: the sample rate must be > 0 Hz, not {self.fs}")
        for key in positive:
            if not float(self.params[key]) > 0.0:
                raise ValueError(f"{self.name}: {key} must be > 0, not {self.params[key]!r}")
        for key in non_negative:
            if not float(self.params[key]) >= 0.0:
                raise ValueError(f"{self.name}: {key} must be >= 0, not {self.params[key]!r}")

    def begin(self, max_gap_s: float, init_s: float, field: float, dip_deg: float) -> None:
        """Start streaming: ``max_gap_s`` (s) ends a segment, the field is learned from ``init_s`` (s) of
        samples unless ``field`` (normalised) and ``dip_deg`` (degrees) are both finite."""
        self._core: SegmentSmoother | None = None
        self._pre: list[tuple[NDArray[np.int64] | None, NDArray[np.float64], NDArray[np.float64]]] = []
        self._pre_n = 0
        self._last_t: int | None = None
        self._max_gap_ns = float(max_gap_s) * 1e9
        self._init_n = max(1, int(round(float(init_s) * self.fs)))
        self.field0, self.dip0 = float(field), float(dip_deg)
        if not (math.isnan(self.field0) or 0.0 < self.field0 < math.inf):  # NaN: learned
            raise ValueError(f"{self.name}: field must be a magnitude > 0 (normalised; NaN: learned), not {field!r}")
        if not (math.isnan(self.dip0) or -90.0 <= self.dip0 <= 90.0):
            raise ValueError(f"{self.name}: dip_deg must be from -90 to 90 degrees (NaN: learned), not {dip_deg!r}")
        if math.isfinite(self.field0) and math.isfinite(self.dip0):
            self._start(self.field0, self.dip0)

    @abstractmethod
    def learn_field(self, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> tuple[float, float]:
        """The local field's magnitude (normalised) and dip (degrees) from the first samples (the given
        parameters take precedence); NaN for what cannot be learned."""

    @abstractmethod
    def make_smoother(self, field: float, dip_deg: float) -> SegmentSmoother:
        """The smoother for a local field of magnitude ``field`` and dip ``dip_deg`` (either may be NaN)."""

    def _start(self, field: float, dip_deg: float) -> None:
        self.field0, self.dip0 = field, dip_deg
        self._core = self.make_smoother(field, dip_deg)

    def _feed(self, t: NDArray[np.int64] | None, acc: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[
            np.float64]:
        assert self._core is not None
        q, self._last_t = push_across_gaps(self._core, t, acc, mag, self._last_t, self._max_gap_ns)
        return q

    def _flush_pre(self) -> NDArray[np.float64]:
        acc = np.concatenate([b[1] for b in self._pre]) if self._pre else np.empty((0, 3))
        mag = np.concatenate([b[2] for b in self._pre]) if self._pre else np.empty((0, 3))
        have_t = bool(self._pre) and all(b[0] is not None for b in self._pre)
        t = np.concatenate([b[0] for b in self._pre]) if have_t else None  # type: ignore[misc]
        self._pre, self._pre_n = [], 0
        self._start(*self.learn_field(acc[: self._init_n], mag[: self._init_n]))
        return self._feed(t, acc, mag)

    def update(self, t_ns: NDArray[np.int64] | None, acc: NDArray[np.float64] | None,
               mag: NDArray[np.float64] | None, gyr: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Consume a block (acc m/s², mag normalised, sensor frame); return quaternions (k, 4) for the oldest
        k samples now final (k may be 0).  ``t_ns`` (ns) only finds time gaps (None: no gap detection)."""
        if acc is None or mag is None:
            raise ValueError(f"{self.name} needs acc and mag")
        a = np.asarray(acc, dtype=np.float64).reshape(-1, 3)
        m = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
        if a.shape != m.shape:
            raise ValueError(f"{self.name}: acc {a.shape} and mag {m.shape} must have the same number of rows")
        t = None if t_ns is None else np.asarray(t_ns, dtype=np.int64).reshape(-1)
        if t is not None and t.shape[0] != a.shape[0]:
            raise ValueError(f"{self.name}: {t.shape[0]} timestamps for {a.shape[0]} samples")
        if self._core is not None:
            return self._feed(t, a, m)
        self._pre.append((t, a, m))
        self._pre_n += a.shape[0]
        if self._pre_n >= self._init_n:
            return self._flush_pre()
        return np.empty((0, 4))

    def finish(self) -> NDArray[np.float64]:
        """The samples still held back (the smoother's last window, or all of a recording shorter than the
        field-learning stretch)."""
        head = self._flush_pre() if self._core is None else np.empty((0, 4))
        assert self._core is not None
        return np.concatenate([head, self._core.flush()])

    @classmethod
    def estimate_array(cls, acc: ArrayLike, mag: ArrayLike, fs: float, t_ns: ArrayLike | None = None,
                       **params: Any) -> NDArray[np.float64]:
        """All-at-once convenience: quaternions (n, 4) for acc (n, 3) m/s² and mag (n, 3) normalised;
        ``t_ns`` (n,) only to find time gaps (None: the samples are taken as contiguous)."""
        est = cls(fs, **params)
        t = None if t_ns is None else np.asarray(t_ns, dtype=np.int64)
        q = est.update(t, np.asarray(acc, dtype=np.float64), np.asarray(mag, dtype=np.float64), None)
        return np.concatenate([q, est.finish()])
