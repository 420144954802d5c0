"""The overview's compiled folds give numpy's bits: :meth:`Envelope.add` against the numpy folds it replaced
(``np.minimum/maximum/add.reduceat`` then ``.at``), its pairwise sums against ``np.add.reduceat`` on runs of
every length around numpy's block size, and the row norms against :func:`toolkit.conventions.row_norm`."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.conventions import row_norm
from toolkit.view.bins_kernel import row_norms
from toolkit.view.overview import Envelope


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _numpy_envelope(start: int, interval: int, n_bins: int, blocks: list[tuple[np.ndarray, np.ndarray]]) -> Envelope:
    env = Envelope(start, interval, n_bins)
    for t, v in blocks:
        env.add_numpy(t, v)  # the numpy folds, as Envelope.add ran them before the kernel
    return env


def _same(a: Envelope, b: Envelope) -> None:
    for name in ("min", "max", "sum"):
        np.testing.assert_array_equal(_bits(getattr(a, name)), _bits(getattr(b, name)), err_msg=name)
    np.testing.assert_array_equal(a.count, b.count)


values = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e3, 1e3),
                   st.sampled_from([0.0, -0.0, np.nan, np.inf, -np.inf, 5e-324, 1e308]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 40), values), min_size=1, max_size=400), st.integers(1, 60),
       st.integers(1, 12), st.integers(-50, 50), st.integers(1, 5))
def test_fold_equals_the_numpy_folds(steps: list[tuple[int, float]], interval: int, n_bins: int, start: int,
                                     pieces: int) -> None:
    t = np.cumsum([s for s, _ in steps]).astype(np.int64)
    v = np.array([x for _, x in steps])
    cuts = np.linspace(0, t.size, pieces + 1).astype(int)
    blocks = [(t[a:b], v[a:b]) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    env = Envelope(start, interval, n_bins)
    for tb, vb in blocks:
        env.add(tb, vb)
    _same(env, _numpy_envelope(start, interval, n_bins, blocks))


def test_long_runs_sum_as_reduceat() -> None:
    """Runs of 1 to 3,000 values in one bin (the pairwise sum splits above 128): the same sums."""
    rng = np.random.default_rng(7)
    for n in [*range(1, 300), 511, 512, 513, 1000, 1024, 1031, 2047, 3000]:
        v = rng.standard_normal(n) * 10.0 ** rng.uniform(-8, 8, n)
        t = np.arange(n, dtype=np.int64)
        env = Envelope(0, 10**6, 1)
        env.add(t, v)
        _same(env, _numpy_envelope(0, 10**6, 1, [(t, v)]))
        assert env.sum[0].tobytes() == np.add.reduceat(v, [0])[0].tobytes()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(values, min_size=3, max_size=3), min_size=1, max_size=60))
def test_row_norms_are_row_norm(rows: list[list[float]]) -> None:
    v = np.array(rows, dtype=np.float64)
    got, want = row_norms(v), row_norm(v)
    nan = np.isnan(v).any(axis=1)
    np.testing.assert_array_equal(_bits(got[~nan]), _bits(want[~nan]))
    assert np.isnan(got[nan]).all() and np.isnan(want[nan]).all()


def test_norm_envelope_of_a_strided_block() -> None:
    """A column-sliced block (not C-contiguous) folds as its copy does."""
    rng = np.random.default_rng(3)
    v = rng.standard_normal((5000, 6))[:, 1:4] * 9.81
    t = np.arange(5000, dtype=np.int64) * 20_000_000
    a, b = Envelope(0, 10**9, 100), Envelope(0, 10**9, 100)
    a.add_norms(t, v)
    b.add_numpy(t, row_norm(v))
    _same(a, b)
