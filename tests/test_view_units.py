"""The view's building blocks: gap breaking, overview envelopes, batching/pairing, the body chain, placements."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.model import ImuBlock, OrientationBlock
from toolkit.streams import OrientationCursor, batch_imu, nearest, paired_orientations
from toolkit.view.body import SEGMENTS, body_mapping, bone_count, pose_strips, segment_for
from toolkit.view.gaps import GapTracker, break_lines, find_gaps
from toolkit.view.orientation import Decimator, to_rerun_xyzw
from toolkit.view.overview import Envelope, Overview, auto_interval_ns

P = 10_000_000  # 100 Hz


# -- gaps -----------------------------------------------------------------------------------------------------
@st.composite
def sample_times(draw: st.DrawFn) -> np.ndarray:
    steps = draw(st.lists(st.sampled_from([1, 1, 1, 1, 2, 3, 50]), min_size=1, max_size=200))
    t0 = draw(st.integers(0, 10**12))
    return t0 + P * np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


@given(sample_times())
def test_break_lines_properties(t: np.ndarray) -> None:
    v = np.arange(t.size, dtype=float)[:, None] * [1.0, 2.0]
    t2, v2 = break_lines(t, v, P)
    nan = np.isnan(v2).all(axis=1)
    # Every original row is kept, in order; one NaN row per step longer than 1.5 periods, strictly inside it.
    np.testing.assert_array_equal(t2[~nan], t)
    np.testing.assert_array_equal(v2[~nan], v)
    assert nan.sum() == np.count_nonzero(np.diff(t) > 1.5 * P)
    assert np.all(np.diff(t2) > 0)
    # No two consecutive finite points are further apart than 1.5 periods: no line across a gap.
    finite_pairs = ~nan[:-1] & ~nan[1:]
    assert np.all(np.diff(t2)[finite_pairs] <= 1.5 * P)


@given(sample_times(), st.integers(1, 6))
def test_gap_tracker_matches_whole_series(t: np.ndarray, pieces: int) -> None:
    tracker = GapTracker(P)
    for part in np.array_split(t, pieces):
        tracker.push(part)
    before, after = find_gaps(t, P)
    got_b, got_a = tracker.gaps()
    np.testing.assert_array_equal(got_b, before)
    np.testing.assert_array_equal(got_a, after)
    assert tracker.missing_ns == int(np.sum(after - before - P))


def test_gap_across_pieces_breaks_line() -> None:
    t2, v2 = break_lines(np.array([5 * P, 6 * P]), np.ones(2), P, prev_ns=1 * P)
    assert t2.tolist() == [2 * P, 5 * P, 6 * P] and np.isnan(v2[0]) and v2[1] == 1.0


# -- overview -------------------------------------------------------------------------------------------------
@settings(max_examples=60)
@given(sample_times(), st.integers(1, 5), st.sampled_from([3 * P, 10 * P, 77 * P]))
def test_envelope_equals_direct_bin_statistics(t: np.ndarray, pieces: int, interval: int) -> None:
    rng = np.random.default_rng(t.size)
    v = rng.normal(size=t.size)
    v[rng.random(t.size) < 0.1] = np.nan
    n_bins = int((t[-1] - t[0]) // interval) + 1
    env = Envelope(int(t[0]), interval, n_bins)
    for sl in np.array_split(np.arange(t.size), pieces):
        env.add(t[sl], v[sl])
    table = env.table()
    b = (t - t[0]) // interval
    for k in range(n_bins):  # the direct definition, bin by bin
        x = v[(b == k) & np.isfinite(v)]
        if x.size == 0:
            assert np.isnan(table[k]).all()
        else:
            np.testing.assert_allclose(table[k], [x.min(), x.mean(), x.max()], rtol=1e-12, atol=1e-12)


def test_envelope_drops_samples_outside_the_span() -> None:
    env = Envelope(1000, 10, 2)
    env.add(np.array([990, 1000, 1019, 1020]), np.array([100.0, 1.0, 2.0, 100.0]))
    np.testing.assert_array_equal(env.table(), [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])


def test_auto_interval() -> None:
    s = 10**9
    assert auto_interval_ns(30 * s) == s
    assert auto_interval_ns(3600 * s) == 2 * s  # 1800 bins
    assert auto_interval_ns(7 * 86400 * s) == 60 * s  # a week: 10 080 one-minute bins
    ov = Overview(0, 7 * 86400 * s)
    assert ov.n_bins == 10080 and ov.end >= 7 * 86400 * s


def test_coverage_counts_expected_samples() -> None:
    s = 10**9
    ov = Overview(0, 3 * s, s)
    t = np.concatenate([np.arange(0, s, P), np.arange(2 * s, 2 * s + s // 2, P)])
    ov.add_samples("/c", t, 100.0)
    env, rate = ov.counts["/c"]
    np.testing.assert_array_equal(env.count / (rate * 1.0), [1.0, 0.0, 0.5])


# -- batches --------------------------------------------------------------------------------------------------
def test_batch_imu_keeps_every_sample_and_fills_missing_channels() -> None:
    blocks = [ImuBlock("s", np.arange(i * 10, i * 10 + 10, dtype=np.int64), np.full((10, 3), i),
                       None if i % 2 else np.zeros((10, 3)), None) for i in range(7)]
    out = list(batch_imu(blocks, rows=25))
    assert [len(b) for b in out] == [30, 30, 10]
    t = np.concatenate([b.t_ns for b in out])
    np.testing.assert_array_equal(t, np.arange(70))
    assert out[0].mag is None
    assert np.isnan(out[0].gyr[10:20]).all() and (out[0].gyr[:10] == 0).all()


@given(st.lists(st.booleans(), min_size=5, max_size=300), st.lists(st.booleans(), min_size=5, max_size=300),
       st.integers(1, 17), st.integers(1, 23))
def test_paired_orientations_is_the_intersection(keep_e: list[bool], keep_r: list[bool], be: int, br: int) -> None:
    te = np.flatnonzero(keep_e).astype(np.int64)
    tr = np.flatnonzero(keep_r).astype(np.int64)
    qe = np.stack([te, te + 1, te + 2, te + 3], axis=1).astype(float)
    qr = -qe[:0] if tr.size == 0 else np.stack([tr, -tr, tr, -tr], axis=1).astype(float)

    def blocks(t: np.ndarray, q: np.ndarray, size: int) -> list[OrientationBlock]:
        return [OrientationBlock("s", "x", t[i:i + size], q[i:i + size]) for i in range(0, t.size, size)]

    got = list(paired_orientations(blocks(te, qe, be), blocks(tr, qr, br), rows=7))
    t = np.concatenate([g[0] for g in got]) if got else np.empty(0, np.int64)
    expect = np.intersect1d(te, tr)
    np.testing.assert_array_equal(t, expect)
    if got:
        np.testing.assert_array_equal(np.concatenate([g[1] for g in got])[:, 0], expect)
        np.testing.assert_array_equal(np.concatenate([g[2] for g in got])[:, 1], -expect)


def test_orientation_cursor_windows() -> None:
    t = np.arange(0, 100, dtype=np.int64)
    blocks = [OrientationBlock("s", "x", t[i:i + 13], np.ones((len(t[i:i + 13]), 4))) for i in range(0, 100, 13)]
    cur = OrientationCursor(blocks, "s", "x")
    parts = [cur.take_until(e) for e in (10, 10, 55, 200, 300)]
    assert [None if p is None else (int(p.t_ns[0]), int(p.t_ns[-1])) for p in parts] == [
        (0, 9), None, (10, 54), (55, 99), None]


def test_decimator_first_sample_per_bin_across_blocks() -> None:
    d = Decimator(25.0)  # 40-ms bins
    t = np.arange(0, 200, 10, dtype=np.int64) * 1_000_000  # 100 Hz for 0.2 s
    picked = np.concatenate([t[:7][d.select(t[:7])], t[7:][d.select(t[7:])]])
    np.testing.assert_array_equal(picked, np.arange(0, 200, 40) * 1_000_000)


def test_rerun_quaternion_order() -> None:
    np.testing.assert_array_equal(to_rerun_xyzw(np.array([[1.0, 2.0, 3.0, 4.0]])), [[2.0, 3.0, 4.0, 1.0]])


# -- body -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("placement", "segment"), [
    ("pelvis", "pelvis"), ("femur_r", "femur_r"), ("calcn_l", "calcn_l"), ("Tibia_R", "tibia_r"),
    ("BACK", "torso"), ("RUA", "humerus_r"), ("RLA", "radius_r"), ("LUA", "humerus_l"), ("LLA", "radius_l"),
    ("L-SHOE", "calcn_l"), ("RightUpperLeg", "femur_r"), ("LeftForeArm", "radius_l"), ("T8", "torso"),
    ("Head", "head"), ("somewhere", None), ("", None),
])
def test_placement_names(placement: str, segment: str | None) -> None:
    assert segment_for(placement) == segment


def test_body_mapping_first_sensor_wins() -> None:
    assert body_mapping({"a": "BACK", "b": "T8", "c": "RUA", "d": "?"}) == {"torso": "a", "humerus_r": "c"}


def _bone_lengths(strips: np.ndarray) -> np.ndarray:
    return np.linalg.norm(strips[..., 1, :] - strips[..., 0, :], axis=-1)


def test_standing_pose_has_nominal_lengths() -> None:
    strips = pose_strips({}, 1)
    assert strips.shape == (1, bone_count(), 2, 3)
    names = [s.name for s in SEGMENTS for _ in s.bones]
    lengths = dict(zip(names, _bone_lengths(strips[0]), strict=True))
    assert lengths["femur_r"] == pytest.approx(0.43) and lengths["tibia_l"] == pytest.approx(0.42)
    assert strips[0, names.index("tibia_r"), 1, 2] == pytest.approx(1.0 - 0.05 - 0.43 - 0.42)  # ankle height


def test_knee_bend_moves_the_shank_forward() -> None:
    # Femur turned +90 deg about east (x): the thigh points north (+y); the shank (no sensor) follows it.
    rx = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])[None]
    strips = pose_strips({"femur_r": rx}, 1)[0]
    names = [s.name for s in SEGMENTS for _ in s.bones]
    hip, knee = strips[names.index("femur_r")]
    np.testing.assert_allclose(knee - hip, [0.0, 0.43, 0.0], atol=1e-12)
    _, ankle = strips[names.index("tibia_r")]
    np.testing.assert_allclose(ankle - knee, [0.0, 0.42, 0.0], atol=1e-12)


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1))
def test_rotations_keep_every_bone_length(seed: int) -> None:
    from toolkit.conventions import quat_normalize, quat_to_matrix

    rng = np.random.default_rng(seed)
    rots = {s.name: quat_to_matrix(quat_normalize(rng.normal(size=(4, 4)))) for s in SEGMENTS if rng.random() < 0.6}
    moved = pose_strips(rots, 4)
    nominal = np.broadcast_to(_bone_lengths(pose_strips({}, 1)), (4, bone_count()))
    np.testing.assert_allclose(_bone_lengths(moved), nominal, atol=1e-12)
    # Bones stay connected: a segment's proximal joint is where its parent's attachment point is.
    where: dict[tuple[str, str], tuple[int, int]] = {}
    k = 0
    for seg in SEGMENTS:
        for a, b in seg.bones:
            where.setdefault((seg.name, a), (k, 0))
            where.setdefault((seg.name, b), (k, 1))
            k += 1
    for seg in SEGMENTS:
        if seg.parent is None:
            continue
        i, j = where[(seg.name, "origin")]
        pi, pj = where[(seg.parent, seg.attach)]
        np.testing.assert_allclose(moved[:, i, j], moved[:, pi, pj], atol=1e-12)


def test_nearest_with_tolerance() -> None:
    src = np.array([0, 10, 20, 50], dtype=np.int64)
    idx, ok = nearest(src, np.array([-3, 4, 6, 35, 49, 80], dtype=np.int64), 5)
    assert idx.tolist() == [0, 0, 1, 2, 3, 3]
    assert ok.tolist() == [True, True, True, False, True, False]


def test_increasing_mask_drops_samples_that_go_back() -> None:
    """The mask batch_imu/batch_orientation drop samples by (toolkit.conventions.increasing_mask)."""
    from toolkit.conventions import increasing_mask

    t = np.array([5, 6, 7, 3, 4, 8, 8, 9], dtype=np.int64)
    assert increasing_mask(t, None).tolist() == [True, True, True, False, False, True, False, True]
    assert increasing_mask(t, 6).tolist() == [False, False, True, False, False, True, False, True]


def test_duplicated_blocks_are_dropped_and_pairing_finishes() -> None:
    from toolkit.streams import Dropped, batch_orientation

    t = np.arange(100, dtype=np.int64)
    blocks = [OrientationBlock("s", "x", t[i:i + 10], np.ones((10, 4))) for i in range(0, 100, 10)]
    dup = blocks[:5] + blocks[2:4] + blocks[5:]  # a writer that wrote two blocks twice
    dropped = Dropped()
    out = np.concatenate([b.t_ns for b in batch_orientation(dup, rows=15, dropped=dropped)])
    np.testing.assert_array_equal(out, t)
    assert dropped.samples == 20
    got = list(paired_orientations(dup, blocks, rows=15))
    np.testing.assert_array_equal(np.concatenate([g[0] for g in got]), t)


def test_the_last_partial_bin_is_not_a_coverage_dip() -> None:
    from toolkit.view.overview import Overview

    # 90.5 s at 10 Hz in 60-s bins: the second bin holds 30.5 s of data, 305 samples, all present.
    t = 1_700_000_000 * 10**9 + np.arange(905, dtype=np.int64) * 100_000_000
    ov = Overview(int(t[0]), int(t[-1]) + 1, 60 * 10**9)
    ov.add_samples("/overview/coverage/S", t, 10.0)
    np.testing.assert_allclose(ov.coverage("/overview/coverage/S"), [1.0, 1.0])
    # The same recording missing 61 samples of its last 30.5 s reads (305 - 61) / 305 there.
    ov = Overview(int(t[0]), int(t[-1]) + 1, 60 * 10**9)
    ov.add_samples("/overview/coverage/S", np.r_[t[:700], t[761:]], 10.0)
    np.testing.assert_allclose(ov.coverage("/overview/coverage/S"), [1.0, 244 / 305])


def test_event_intervals_mark_the_bins_they_touch() -> None:
    from toolkit.view.overview import Overview

    ov = Overview(0, 10 * 10**9, 10**9)
    # [0.5 s, 1.5 s) touches bins 0, 1; [3 s, 4 s) only bin 3; a zero-length event at 7.2 s bin 7; one past the
    # end nothing
    ov.add_intervals("/overview/events/S/d", np.array([500, 3000, 7200, 12000]) * 10**6,
                     np.array([1500, 4000, 7200, 13000]) * 10**6)
    assert np.flatnonzero(ov.events["/overview/events/S/d"]).tolist() == [0, 1, 3, 7]
