"""Reading a written ``.rrd`` back for the view tests (rerun.chunk.RrdReader)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader


class Rrd:
    """Every chunk of the recording store by entity path, and the blueprint store's chunks."""

    def __init__(self, path: Path):
        reader = RrdReader(path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.temporal: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        self.static: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for c in reader.stream(store=self.recordings[0]):
            (self.static if c.is_static else self.temporal)[c.entity_path].append(c.to_record_batch())
        self.blueprint: list[pa.RecordBatch] = []
        if self.blueprints:
            self.blueprint = [c.to_record_batch() for c in reader.stream(store=self.blueprints[0])]

    @property
    def entities(self) -> set[str]:
        return set(self.temporal) | set(self.static)

    def rows(self, path: str) -> int:
        return sum(b.num_rows for b in self.temporal.get(path, []))

    def column(self, path: str, component: str) -> tuple[np.ndarray, list]:
        """``(t_ns, values)`` of a temporal component, sorted by time (values as Python lists)."""
        ts, vals = [], []
        for b in self.temporal[path]:
            if component not in b.schema.names:
                continue
            ts.append(b.column("time").cast(pa.int64()).to_numpy())
            vals += b.column(component).to_pylist()
        t = np.concatenate(ts) if ts else np.empty(0, np.int64)
        order = np.argsort(t, kind="stable")
        return t[order], [vals[i] for i in order]

    def scalars(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_ns, (n, k) float array)`` of a Scalars entity (None -> NaN)."""
        t, v = self.column(path, "Scalars:scalars")
        arr = np.array([[np.nan if x is None else x for x in row] for row in v], dtype=float)
        return t, arr.reshape(len(t), -1)

    def static_value(self, path: str, component: str) -> list:
        """The last static value of a component (a list of instances)."""
        out = None
        for b in self.static.get(path, []):
            if component in b.schema.names:
                out = b.column(component).to_pylist()[-1]
        if out is None:
            raise KeyError(f"{path}: no static {component}")
        return out

    def blueprint_values(self, component: str) -> list:
        """Every value of a blueprint component (view names, origins, ...), flattened."""
        out: list = []
        for b in self.blueprint:
            if component in b.schema.names:
                for v in b.column(component).to_pylist():
                    out += v if isinstance(v, list) else [v]
        return out
