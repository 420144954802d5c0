"""Time-segmented magnetometer calibration: a magnet (hard + soft iron) that appears at t1 and disappears at
t2 is found to within one window, each stretch's correction is recovered to the noise level, a stretch too
short or too still warns and stays uncalibrated, a recording without a change gives today's single fit, and
the stretches round-trip through the archive record (old one-calibration records still read)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers.calibration_data import B_HARD, D_SOFT, FIELD_ENU, FS, recording, rotations, sensor_frame
from helpers.stored_estimates import assert_stored_at
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import toolkit
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.calibration import segments as seg
from toolkit.calibration.mag import MagCalibrationWarning, fit_mag_calibration
from toolkit.calibration.record import read_records, to_message, write_record
from toolkit.calibration.segments import ChangePointDetector, fit_segmented_mag_calibration
from toolkit.conventions import GRAVITY
from toolkit.model import ImuBlock, RecordingInfo, SensorInfo
from toolkit.processing import process

T0 = 1_700_000_000 * 10**9
D_MAGNET = np.array([[1.06, -0.04, 0.02], [-0.04, 0.97, 0.03], [0.02, 0.03, 1.02]])
B_MAGNET = np.array([-0.35, 0.6, 0.9])
N = 36_000  # 360 s at 100 Hz
T1_S, T2_S = 120.3, 240.7
NOISE = 0.004


def times(n: int) -> np.ndarray:
    return T0 + np.arange(n, dtype=np.int64) * int(1e9 / FS)


def magnet_recording(n: int = N, t1_s: float = T1_S, t2_s: float = T2_S, b2: np.ndarray = B_MAGNET,
                     d2: np.ndarray = D_MAGNET, noise: float = NOISE, yaw_from_s: float | None = None,
                     seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, acc, raw mag, true mag): the sensor tumbles; raw = D_SOFT m + B_HARD, and from t1 to t2 a magnet
    on the sensor makes it d2 m + b2; from ``yaw_from_s`` on the sensor only turns about the vertical."""
    r = rotations(n)
    if yaw_from_s is not None:
        k = int(yaw_from_s * FS)
        r[k:] = rotations(n - k, kind="yaw") @ r[k]
    m = sensor_frame(r, FIELD_ENU)
    acc = sensor_frame(r, np.array([0.0, 0.0, GRAVITY]))
    t = times(n)
    on = (t >= T0 + int(t1_s * 1e9)) & (t < T0 + int(t2_s * 1e9))
    raw = np.where(on[:, None], m @ d2.T + b2, m @ D_SOFT.T + B_HARD)
    raw = raw + noise * np.random.default_rng(seed).standard_normal(raw.shape)
    return t, acc, raw, m


def _fit(*args: np.ndarray) -> tuple[seg.SegmentedMagCalibration, list[str]]:
    t, acc, raw = args
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cal = fit_segmented_mag_calibration(acc, raw, FS, t_ns=t)
    return cal, [str(x.message) for x in w if issubclass(x.category, MagCalibrationWarning)]


def test_magnet_on_and_off_found_and_each_stretch_recovered() -> None:
    t, acc, raw, m = magnet_recording()
    cal, msgs = _fit(t, acc, raw)
    assert msgs == []
    # the change points are window boundaries: within one window (WINDOW_S) of the true times
    found = [(c.t_ns - T0) / 1e9 for c in cal.change_points]
    assert len(found) == 2
    assert abs(found[0] - T1_S) <= seg.WINDOW_S and abs(found[1] - T2_S) <= seg.WINDOW_S
    # the magnet's norm step: the explained norm error is of the order of |b2 - B_HARD| / sqrt(3)
    assert all(c.step > 5 * seg.STEP_TOL for c in cal.change_points)
    assert [s.start_ns for s in cal.segments] == [None, *[c.t_ns for c in cal.change_points]]
    assert [s.end_ns for s in cal.segments] == [*[c.t_ns for c in cal.change_points], None]
    # each stretch: the exact answer b and W = D⁻¹ (D symmetric, |m| = 1), to the noise level
    for s, (d, b) in zip(cal.segments, [(D_SOFT, B_HARD), (D_MAGNET, B_MAGNET), (D_SOFT, B_HARD)], strict=True):
        assert s.calibration is not None and s.reason == ""
        assert s.calibration.model == "hard+soft-iron"
        np.testing.assert_allclose(s.calibration.offset, b, atol=NOISE)
        np.testing.assert_allclose(s.calibration.soft_iron, np.linalg.inv(d), atol=NOISE)
    # applied per stretch, the field is the true one up to the noise (away from the change points' windows)
    corrected = cal.apply(t, raw)
    far = np.ones(t.size, dtype=bool)
    for c in cal.change_points:
        far &= np.abs(t - c.t_ns) > seg.WINDOW_S * 1e9
    err = np.linalg.norm(corrected[far] - m[far], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 2 * NOISE * np.sqrt(3)
    # one calibration over the whole recording cannot do this: it is refused, or it leaves the field far off
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MagCalibrationWarning)
        single = fit_mag_calibration(acc, raw, FS, t_ns=t)
    if single is not None:
        assert np.sqrt(np.mean(np.linalg.norm(single.apply(raw[far]) - m[far], axis=1) ** 2)) > 20 * NOISE


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(t1=st.floats(60.0, 150.0), length=st.floats(60.0, 150.0),
       direction=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(
           lambda v: np.linalg.norm(v) > 0.3),
       size=st.floats(0.2, 1.5))
# the window a change falls in holds samples of both sides: a neighbouring stretch must not split off
# the 10 s before it to bend its ellipsoid through them (found 254.5 s here before the guard)
@example(t1=130.375, length=134.375, direction=(-1.0, -1.0, 0.0), size=1.5)
def test_change_points_found_within_one_window(t1: float, length: float, direction: tuple[float, float, float],
                                               size: float) -> None:
    b2 = B_HARD + size * np.asarray(direction) / np.linalg.norm(direction)
    t, _, raw, _ = magnet_recording(t1_s=t1, t2_s=t1 + length, b2=b2, d2=D_SOFT)
    det = ChangePointDetector()
    det.add(raw, t)
    found = np.array([(c.t_ns - T0) / 1e9 for c in det.finish()])
    true = np.array([t1, t1 + length])
    # every change is found within a minimum stretch (typically within one window: the fixed cases above),
    # and a further split, if any, only cuts off a few seconds next to a change (a short arc that one quadric
    # bends through on both sides of the change): at most one per change, within two minimum stretches of it
    assert np.all(np.min(np.abs(found[:, None] - true[None, :]), axis=0) <= seg.MIN_SEGMENT_S), found
    assert found.size <= 4
    assert np.all(np.min(np.abs(found[:, None] - true[None, :]), axis=1) <= 2 * seg.MIN_SEGMENT_S), found


def test_damaged_rows_are_not_summed_and_warn_nothing() -> None:
    # a damaged or saturated export can carry finite values far beyond any field (1e200 squared twice
    # overflows); such rows are left out like NaN rows, so the change points are those of the clean rows
    t, _, raw, _ = magnet_recording()
    clean = ChangePointDetector()
    clean.add(raw, t)
    damaged = raw.copy()
    damaged[1::97] = [1e200, -1e200, 3.0]
    damaged[6::97] = np.nan
    keep = np.ones(t.size, dtype=bool)
    keep[1::97] = keep[6::97] = False
    expected = ChangePointDetector()
    expected.add(raw[keep], t[keep])
    det = ChangePointDetector()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        det.add(damaged, t)
        found = det.finish()
    assert found == expected.finish()
    assert [c.t_ns for c in found] == [c.t_ns for c in clean.finish()]
    # the whole fit too: a damaged acc row is not quasi-static, a damaged mag row is in no cell
    t, acc, raw, _ = magnet_recording()
    bad_acc, bad_mag = acc.copy(), raw.copy()
    bad_acc[1::97], bad_mag[1::97] = 1e200, 1e200
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("ignore", MagCalibrationWarning)
        cal = fit_segmented_mag_calibration(bad_acc, bad_mag, FS, t_ns=t)
    assert [c.t_ns for c in cal.change_points] == [c.t_ns for c in clean.finish()]


def test_no_change_is_one_stretch_identical_to_the_single_fit() -> None:
    acc, raw, _ = recording(30_000, D_SOFT, B_HARD, NOISE)
    t = times(raw.shape[0])
    cal, msgs = _fit(t, acc, raw)
    assert msgs == [] and cal.change_points == () and len(cal.segments) == 1
    single = fit_mag_calibration(acc, raw, FS, t_ns=t)
    assert single is not None and cal.segments[0].calibration is not None
    assert cal.segments[0].calibration.as_dict() == single.as_dict()
    np.testing.assert_array_equal(cal.apply(t, raw), single.apply(raw))
    # an undisturbed recording, distorted or not, has no step: its best split explains only the noise
    det = ChangePointDetector()
    det.add(raw, t)
    assert det.finish(step_tol=0.0, max_segments=2)[0].step < 0.1 * seg.STEP_TOL


def test_a_magnet_attached_while_the_sensor_only_yaws_is_too_still_and_left_uncalibrated() -> None:
    # the sensor tumbles for 150 s, then only turns about the vertical; the magnet arrives at 200 s.  After
    # 150 s the field traces circles, which a quadric fits on either side of any time, so the change is placed
    # where the tumbling ends (150 s) or where the magnet comes (200 s); either way the stretch holding the
    # magnet's samples is too still to fit: it warns and passes its samples as stored, never a wrong fit
    t, acc, raw, _ = magnet_recording(n=30_000, t1_s=200.0, t2_s=1e9, yaw_from_s=150.0)
    cal, msgs = _fit(t, acc, raw)
    found = [round((c.t_ns - T0) / 1e9, 1) for c in cal.change_points]
    assert len(found) == 1 and (abs(found[0] - 150.0) <= seg.WINDOW_S or abs(found[0] - 200.0) <= seg.WINDOW_S)
    first, second = cal.segments
    assert first.calibration is not None
    np.testing.assert_allclose(first.calibration.offset, B_HARD, atol=NOISE)
    assert second.calibration is None and "too still" in second.reason and "stretch 2 of 2" in second.reason
    assert len(msgs) == 1 and msgs[0] == second.reason
    rows = t >= cal.change_points[0].t_ns
    np.testing.assert_array_equal(cal.apply(t, raw)[rows], raw[rows])


def test_a_stretch_too_short_to_fit_warns() -> None:
    # the magnet stays 5.2 s: too short a stretch to fit (MIN_SPAN_S of samples, less the guard bands).  Its
    # start is found to the window; its end less precisely (a quadric bends through a short arc and a bit of
    # what follows it), but within half a minimum stretch; the stretch warns and passes its samples as stored
    t, acc, raw, _ = magnet_recording(t1_s=150.0, t2_s=155.2)
    cal, msgs = _fit(t, acc, raw)
    found = [(c.t_ns - T0) / 1e9 for c in cal.change_points]
    assert len(found) == 2 and abs(found[0] - 150.0) <= seg.WINDOW_S
    assert abs(found[1] - 155.2) <= seg.MIN_SEGMENT_S / 2
    short = cal.segments[1]
    assert short.calibration is None and "stretch 2 of 3" in short.reason and "left uncalibrated" in short.reason
    assert msgs == [short.reason]
    rows = (t >= cal.change_points[0].t_ns) & (t < cal.change_points[1].t_ns)
    np.testing.assert_array_equal(cal.apply(t, raw)[rows], raw[rows])
    for s in (cal.segments[0], cal.segments[2]):
        assert s.calibration is not None
        np.testing.assert_allclose(s.calibration.offset, B_HARD, atol=NOISE)


def test_streaming_in_random_blocks_equals_all_at_once_and_memory_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    t, acc, raw, _ = magnet_recording()
    whole, _ = _fit(t, acc, raw)
    det = ChangePointDetector()
    rng = np.random.default_rng(5)
    i = 0
    while i < t.size:
        j = min(t.size, i + int(rng.integers(1, 4000)))
        det.add(raw[i:j], t[i:j])
        i = j
    assert det.finish() == list(whole.change_points)
    # fewer windows allowed: they are merged (the window doubles), and the changes are still found, at the
    # coarser resolution
    monkeypatch.setattr(seg, "MAX_WINDOWS", 100)
    det = ChangePointDetector()
    for i in range(0, t.size, 1000):
        det.add(raw[i:i + 1000], t[i:i + 1000])
    cps = det.finish()
    assert det.ids.size <= 100 and det.win_ns == 8 * int(seg.WINDOW_S * 1e9)
    assert len(cps) == 2
    assert abs((cps[0].t_ns - T0) / 1e9 - T1_S) <= 4.0 and abs((cps[1].t_ns - T0) / 1e9 - T2_S) <= 4.0


def test_segments_are_capped() -> None:
    # the magnet comes and goes every 30 s: 12 changes, at most MAX_SEGMENTS stretches
    t, acc, raw, m = magnet_recording()
    on = ((t - T0) // 30_000_000_000) % 2 == 1
    raw2 = np.where(on[:, None], m @ D_MAGNET.T + B_MAGNET, m @ D_SOFT.T + B_HARD)
    det = ChangePointDetector()
    det.add(raw2, t)
    assert len(det.finish(max_segments=4)) == 3
    assert len(det.finish()) == 11


def _archive(path: Path, t: np.ndarray, acc: np.ndarray, mag: np.ndarray) -> Path:
    sensor = SensorInfo("S1", nominal_rate_hz=FS, channels=("acc", "mag"))
    with ArchiveWriter(path, RecordingInfo(subject="P1", start_ns=T0), [sensor]) as w:
        for i in range(0, t.size, 1000):
            w.write(ImuBlock("S1", t[i:i + 1000], acc[i:i + 1000], None, mag[i:i + 1000]))
    return path


def test_process_auto_calibrates_each_stretch_and_stores_them(tmp_path: Path) -> None:
    t, acc, raw, _ = magnet_recording()
    src = _archive(tmp_path / "magnet.mcap", t, acc, raw)
    out = tmp_path / "magnet.est.mcap"
    rep = process(src, out, [("triad", {})], mag_calibration="auto")
    assert len(rep.calibration) == 1 and "S1: mag calibration in 3 stretches" in rep.calibration[0]
    assert "[2] 120.5 s - 240.5 s: hard+soft-iron, offset (-0.350, +0.600, +0.900)" in rep.calibration[0]
    stored = read_records([out])["S1"]
    fitted, _ = _fit(t, acc, raw)
    assert fitted.delay is not None and fitted.delay.delay_s == 0.0  # no delay here: estimated, not stored
    assert {**stored.as_dict(), "delay": None} == {**fitted.as_dict(), "delay": None}
    # the mag axes' misalignment is estimated and stored, not applied (toolkit.calibration.latency.APPLY_ROTATION)
    assert stored.delay is not None and stored.delay.delay_s == 0.0 and stored.delay.rotation is None
    np.testing.assert_allclose(stored.delay.rotation_estimate_rad, fitted.delay.rotation_estimate_rad, rtol=1e-6,
                               atol=1e-12)  # the same sums, added in other blocks
    with open(out, "rb") as fh:  # the official reader decodes the stretches from the embedded schema
        (_, _, _, msg), = make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
            topics=["/P1/S1/calibration/mag"])
    assert msg.model == "segmented" and list(msg.offset) == [] and len(msg.segments) == 3
    assert [s.start_ns for s in msg.segments] == [0, *[c.t_ns for c in fitted.change_points]]
    assert list(msg.segments[1].calibration.offset) == list(fitted.segments[1].calibration.offset)
    with Archive(out) as a:
        q = a.read_orientation("S1", "triad").q
    assert_stored_at(q, toolkit.estimate("triad", acc, fitted.apply(t, raw), FS), atol=1e-12)


def test_an_old_one_calibration_record_reads_as_one_stretch(tmp_path: Path) -> None:
    acc, raw, _ = recording(20_000, D_SOFT, B_HARD, NOISE)
    t = times(raw.shape[0])
    cal = fit_mag_calibration(acc, raw, FS, t_ns=t)
    assert cal is not None
    path = tmp_path / "old.mcap"
    with ArchiveWriter(path, RecordingInfo(subject="P1", start_ns=T0), [SensorInfo("S1", nominal_rate_hz=FS)]) as w:
        w.write(ImuBlock("S1", t[:10], acc[:10], None, raw[:10]))
        # the record exactly as written before stretches existed: the plain message, no segments
        w.write_message("/P1/S1/calibration/mag", to_message("S1", cal, "/P1/S1/imu"), int(cal.start_ns or 0),
                        sensor="S1", metadata={"gyrofree.kind": "calibration", "gyrofree.calibrates": "mag"})
    back = read_records([path])["S1"]
    assert len(back.segments) == 1 and back.segments[0].start_ns is None and back.segments[0].end_ns is None
    assert back.segments[0].calibration is not None and back.segments[0].calibration.as_dict() == cal.as_dict()
    np.testing.assert_array_equal(back.apply(t, raw), cal.apply(raw))
    # and a one-stretch calibration is written as exactly that message
    again = tmp_path / "again.mcap"
    with ArchiveWriter(again, RecordingInfo(subject="P1", start_ns=T0), [SensorInfo("S1", nominal_rate_hz=FS)]) as w:
        w.write(ImuBlock("S1", t[:10], acc[:10], None, raw[:10]))
        write_record(w, "P1", "S1", seg.SegmentedMagCalibration.single(cal))
    for p in (path, again):
        with open(p, "rb") as fh:
            (_, _, message), = make_reader(fh).iter_messages(topics=["/P1/S1/calibration/mag"])
        assert message.data == to_message("S1", cal, "/P1/S1/imu").SerializeToString()


def test_a_recording_without_a_change_is_read_once_for_the_fit() -> None:
    # the first pass fits the whole recording as one stretch alongside the change points' sums: without a
    # change point that is the fit, and only the delay's pass reads it again; with change points the
    # stretches need a second pass
    reads = []

    def streamed(acc: np.ndarray, raw: np.ndarray, t: np.ndarray):  # noqa: ANN202
        def blocks():  # noqa: ANN202
            reads.append(1)
            for i in range(0, t.size, 5000):
                yield acc[i : i + 5000], raw[i : i + 5000], t[i : i + 5000]
        return blocks

    acc, raw, _ = recording(20_000, D_SOFT, B_HARD, NOISE)
    t = times(raw.shape[0])
    one = seg.fit_streamed(streamed(acc, raw, t), FS)
    assert len(one.segments) == 1 and one.calibrated and len(reads) == 2  # the fit, then the delay
    whole = fit_mag_calibration(acc, raw, FS, t_ns=t)
    assert one.segments[0].calibration is not None and whole is not None
    assert one.segments[0].calibration.as_dict() == whole.as_dict()
    reads.clear()
    t, acc, raw, _ = magnet_recording()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MagCalibrationWarning)
        three = seg.fit_streamed(streamed(acc, raw, t), FS)
    assert len(three.segments) == 3 and len(reads) == 3
