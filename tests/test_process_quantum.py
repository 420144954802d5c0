"""``gyrofree process`` stores the estimates it adds at a stated quantum (default 1e-7) with the worst-case
angle error it implies in their metadata, and copies every channel of its input bit for bit — one stored
lossless stays lossless, one stored at 1e-7 stays at 1e-7 (issue 11, "derived orientations at a stated
quantum")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers.small_archive import N, build
from helpers.stored_estimates import assert_stored_at, rotation_angle
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import toolkit
from toolkit.archive.quantum import Quantum
from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.cli.main import app
from toolkit.errors import ParameterError
from toolkit.model import ImuBlock, OrientationBlock, RecordingInfo, SensorInfo, split_rows
from toolkit.processing import process

FS = 100.0


def _meta(a: Archive, topic: str) -> dict[str, str]:
    return next(c.metadata for c in a.channels() if c.topic == topic)


def test_estimates_are_within_the_stated_angle_error_of_the_float64_estimate(small_archive, tmp_path: Path) -> None:
    src, d = small_archive
    out = tmp_path / "out.mcap"
    rep = process(src, out, ["seed", "triad"], sensors=["A"])
    assert (rep.quantum, rep.angle_error_max_rad) == ("1e-07", "2e-07")
    with Archive(out) as a:
        for name in ("seed", "triad"):
            want = toolkit.estimate(name, d["acc"], d["mag"], FS)  # whole arrays, float64: computed apart
            got = a.read_orientation("A", name)
            assert np.array_equal(got.t_ns, d["t"])
            worst = assert_stored_at(got.q, want)
            assert 0 < worst <= 2 * math.asin(1e-7) and math.degrees(worst) < 1.2e-5
            meta = _meta(a, f"/s1/A/orientation/{name}")
            assert meta["quantum"] == "1e-07" and float(meta["angle_error_max_rad"]) == pytest.approx(2e-7, rel=1e-3)
            storage = a.sensor_stats["A"]["storage"][f"orientation/{name}"]
            assert storage.keys() <= {*map(str, range(8)), "float64"}
            assert storage.get("float64", 0) == 4 * 100  # the 1-s message with NaN rows stays lossless
        # the copied reference keeps what its input said: stored exact (lossless where no decimals fit)
        assert _meta(a, "/s1/A/orientation/reference")["quantum"] == "exact"


def _two_references(path: Path) -> dict[str, np.ndarray]:
    """Sensors ``S`` and ``T``: acc + mag of the real trial, a reference stored lossless (float64 quaternions
    no decimals fit, NaN rows among them) and an ``optical`` one stored at 1e-7, as ``convert`` stores
    references."""
    from helpers.estimators_data import xsens_trial

    x = xsens_trial()
    t = 1_700_000_000_000_000_000 + np.arange(N, dtype=np.int64) * 10_000_000
    rng = np.random.default_rng(11)
    q = rng.normal(size=(N, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[40:45] = np.nan
    info = RecordingInfo(subject="p", start_ns=int(t[0]), converter="test")
    sensors = [SensorInfo(s, nominal_rate_hz=FS, channels=("acc", "mag"), orientation_sources=("reference",))
               for s in ("S", "T")]
    with ArchiveWriter(path, info, sensors, quantum=Quantum(sources=(("S", "optical", 7), ("T", "optical", 7)))) as w:
        for sl in split_rows(N, t, 1.0):
            for s in ("S", "T"):
                w.write(ImuBlock(s, t[sl], acc=x["acc"][sl], mag=x["mag"][sl]))
                w.write(OrientationBlock(s, "reference", t[sl], q[sl]))
                w.write(OrientationBlock(s, "optical", t[sl], q[sl]))
    return {"acc": x["acc"][:N], "mag": x["mag"][:N]}


def test_copied_channels_stay_bit_identical_through_process(tmp_path: Path) -> None:
    src = tmp_path / "in.mcap"
    d = _two_references(src)
    first, second, third = tmp_path / "p1.mcap", tmp_path / "p2.mcap", tmp_path / "p3.mcap"
    process(src, first, ["seed"])
    process(first, second, ["triad"])  # the seed estimates, at 1e-7, are now copied channels too
    process(second, third, [("seed", {"window_s": 0.3})], sensors=["S"])  # S's seed replaced, T's copied
    with Archive(src) as a, Archive(first) as b, Archive(second) as c, Archive(third) as e:
        stored = {name: a.read_orientation("S", name).q for name in ("reference", "optical")}
        assert stored["reference"].dtype == np.float64
        assert a.sensor_stats["S"]["storage"]["orientation/reference"] == {"float64": 4 * N}
        assert set(a.sensor_stats["S"]["storage"]["orientation/optical"]) <= {*map(str, range(8)), "float64"}
        for out in (b, c):
            for name, q in stored.items():
                assert out.read_orientation("S", name).q.tobytes() == q.tobytes(), name
                assert (out.sensor_stats["S"]["storage"][f"orientation/{name}"]
                        == a.sensor_stats["S"]["storage"][f"orientation/{name}"])
            imu_in, imu_out = a.read_imu("S"), out.read_imu("S")
            assert imu_out.acc.tobytes() == imu_in.acc.tobytes() and imu_out.mag.tobytes() == imu_in.mag.tobytes()
        seed = b.read_orientation("S", "seed").q
        assert c.read_orientation("S", "seed").q.tobytes() == seed.tobytes()
        assert_stored_at(seed, toolkit.estimate("seed", d["acc"], d["mag"], FS))
        assert_stored_at(c.read_orientation("S", "triad").q, toolkit.estimate("triad", d["acc"], d["mag"], FS))
        # T's seed, copied through the run that recomputed S's (same source name), is still the first run's
        assert e.read_orientation("T", "seed").q.tobytes() == b.read_orientation("T", "seed").q.tobytes()
        assert_stored_at(e.read_orientation("S", "seed").q,
                         toolkit.estimate("seed", d["acc"], d["mag"], FS, window_s=0.3))
        assert e.read_orientation("S", "optical").q.tobytes() == stored["optical"].tobytes()
        # each copy's metadata keeps the quantum its values were first stored at
        for out in (b, c, e):
            assert (_meta(out, "/p/T/orientation/optical")["quantum"],
                    float(_meta(out, "/p/T/orientation/optical")["angle_error_max_rad"])) == ("1e-07", 2e-7)
            assert _meta(out, "/p/S/orientation/reference")["quantum"] == "exact"
        for out in (c, e):
            assert _meta(out, "/p/T/orientation/seed")["quantum"] == "1e-07"


def test_quantum_option_chooses_the_estimates_quantum(small_archive, tmp_path: Path) -> None:
    src, d = small_archive
    want = toolkit.estimate("seed", d["acc"], d["mag"], FS)
    for text, decimals in (("orientation=1e-6", 6), ("orientation=exact", None)):
        out = tmp_path / f"{decimals}.mcap"
        r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "--sensor", "A",
                                     "--quantum", text])
        assert r.exit_code == 0, r.output
        with Archive(out) as a:
            got = a.read_orientation("A", "seed").q
            meta = _meta(a, "/s1/A/orientation/seed")
        if decimals is None:
            assert got.tobytes() == want.tobytes()  # lossless float64
            assert (meta["quantum"], meta["angle_error_max_rad"]) == ("exact", "")
            assert "estimates stored at exact" in r.output
        else:
            assert_stored_at(got, want, decimals)
            assert meta["quantum"] == "1e-06" and float(meta["angle_error_max_rad"]) == pytest.approx(2e-6, rel=1e-3)
            assert "estimates stored at 1e-06 (angle error at most 2e-06 rad, 0.000115 degrees)" in r.output


def test_the_quantum_changes_evaluate_by_far_less_than_1e_4_degrees(small_archive, tmp_path: Path) -> None:
    src, _ = small_archive
    exact, stored = tmp_path / "exact.mcap", tmp_path / "q7.mcap"
    process(src, exact, ["seed", "triad"], sensors=["A"], quantum=Quantum())
    process(src, stored, ["seed", "triad"], sensors=["A"])
    with Archive(exact) as a, Archive(stored) as b:
        for name in ("seed", "triad"):  # every sample's error against the reference moves by at most 2e-7 rad
            ref = a.read_orientation("A", "reference").q
            ea = rotation_angle(a.read_orientation("A", name).q, ref)
            eb = rotation_angle(b.read_orientation("A", name).q, ref)
            ok = np.isfinite(ea)
            assert np.array_equal(ok, np.isfinite(eb)) and np.abs(ea[ok] - eb[ok]).max() <= 2 * math.asin(1e-7)
    ra, rb = toolkit.evaluate(exact).evaluation.overall, toolkit.evaluate(stored).evaluation.overall
    compared = 0
    for name in ("seed", "triad"):
        for key, va in ra[name].items():
            if isinstance(va, float) and key.endswith("_deg") and math.isfinite(va):
                assert abs(rb[name][key] - va) < 1e-4, (name, key)
                compared += 1
    assert compared >= 4


# -- the option ------------------------------------------------------------------------------------------------

VALUES = ["exact", "1e-7", "1e-6", "0.001", "1", "1e0", "1e-15", "1e-16", "2e-6", "0", "-1", "1e3", "nan", "inf",
          "", "abc", "EXACT", "0.0000010", "1e-09"]


def _oracle(text: str) -> tuple[bool, str | None]:
    """Whether ``process --quantum text`` is accepted, and the estimates' quantum it gives — by the option's
    rules read independently: comma-separated ``CHANNEL=V`` (the last of a channel wins), V ``exact`` or 10^-d
    with 0 ≤ d ≤ 15, CHANNEL ``orientation`` (the estimates), or acc/gyr/mag ending as ``exact`` (process copies
    them exactly: nothing else can be asked); anything else (no ``=``, another name or value) is refused."""
    final = {"orientation": "1e-07"}
    for part in text.split(","):
        if not part.strip():
            continue
        name, sep, value = (s.strip() for s in part.partition("="))
        if sep != "=" or name not in ("orientation", "acc", "gyr", "mag"):
            return False, None
        d = next((d for d in range(16) if _is_float(value) and float(value) == float(f"1e-{d}")), None)
        if value != "exact" and d is None:
            return False, None
        final[name] = "exact" if value == "exact" else f"{10.0**-d:g}"
    if any(final.get(c, "exact") != "exact" for c in ("acc", "gyr", "mag")):
        return False, None
    return True, final["orientation"]


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("tiny") / "in.mcap"
    build(p)
    return p


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(parts=st.lists(st.tuples(st.sampled_from(["orientation", "orientation", "acc", "mag", "gyr", "speed", ""]),
                                st.sampled_from(["=", "=", " = ", ":", ""]), st.sampled_from(VALUES)),
                      min_size=1, max_size=3),
       sep=st.sampled_from([",", ", "]))
def test_the_quantum_option_is_accepted_exactly_when_the_rules_say(tiny: Path, tmp_path_factory, parts, sep) -> None:
    text = sep.join(f"{n}{s}{v}" for n, s, v in parts)
    ok, quantum = _oracle(text)
    out = tmp_path_factory.mktemp("q") / "out.mcap"
    r = CliRunner().invoke(app, ["process", str(tiny), "-o", str(out), "-e", "triad", "--sensor", "A",
                                 "--quantum", text, "-q"])
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    if not ok:
        assert r.exit_code == 2 and "--quantum" in r.output and "Traceback" not in r.output, (text, r.output)
        assert not out.exists() and not list(out.parent.iterdir())  # no partial output
        return
    assert r.exit_code == 0, (text, r.output)
    with Archive(out) as a:
        assert _meta(a, "/s1/A/orientation/triad")["quantum"] == quantum


def test_process_refuses_a_quantum_for_copied_channels() -> None:
    with pytest.raises(ParameterError, match="only orientation="):
        Quantum.parse("acc=1e-6").for_estimates([("A", "seed")])
    q = Quantum.parse("orientation=1e-5").for_estimates([("A", "seed"), ("A", "triad")], [("B", "seed", "1e-07")])
    assert [q.limit("orientation", "A", s) for s in ("seed", "triad", "reference", "")] == [5, 5, -1, -1]
    assert q.limit("orientation", "B", "seed") == -1  # copied: exact, whatever its name
    assert q.orientation_metadata("B", "seed") == {"quantum": "1e-07", "angle_error_max_rad": "2e-07"}
    assert q.orientation_metadata("A", "seed") == {"quantum": "1e-05", "angle_error_max_rad": "2e-05"}
    assert q.limit("acc") == q.limit("gyr") == q.limit("mag") == -1


def test_the_cli_names_the_option_and_what_was_typed(small_archive, tmp_path: Path) -> None:
    src, _ = small_archive
    out = tmp_path / "o.mcap"
    for text, says in (("acc=1e-3, orientation=1e-6", "only orientation="), ("orientation=3e-4", "power of ten")):
        r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "--sensor", "A",
                                     "--quantum", text])
        assert r.exit_code == 2 and "--quantum" in r.output and says in r.output, r.output
        assert "Traceback" not in r.output and not list(tmp_path.glob("o.mcap*"))
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "--sensor", "A",
                                 "--quantum", "acc=1e-3"])
    assert "'acc=1e-3'" in " ".join(r.output.split())  # as typed, not as re-formatted


def test_info_says_what_each_channel_is_stored_at(small_archive, tmp_path: Path) -> None:
    # the quantum each channel's metadata declares, as info shows it (table) and gives it (--json): the estimate
    # at the default 1e-7 with its bound 2·asin(1e-7) = 2.0e-7 rad, one at 1e-6 (2.0e-6 rad), the imu per field
    import json

    src, _ = small_archive
    out = tmp_path / "q.mcap"
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(out), "-e", "seed", "-e", "triad", "--sensor", "A"])
    assert r.exit_code == 0, r.output
    fine = tmp_path / "q6.mcap"
    r = CliRunner().invoke(app, ["process", str(src), "-o", str(fine), "-e", "seed", "--sensor", "A",
                                 "--quantum", "orientation=1e-6"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["info", str(out), "--json"])
    assert r.exit_code == 0, r.output
    ch = {c["topic"]: c for c in json.loads(r.output)["channels"]}
    for name in ("seed", "triad"):
        assert (ch[f"/s1/A/orientation/{name}"]["quantum"], ch[f"/s1/A/orientation/{name}"]["angle_error_max_rad"]) \
            == ("1e-07", "2e-07")
    with Archive(src) as a:
        imu = json.loads(_meta(a, "/s1/A/imu")["quantum"])
    assert ch["/s1/A/imu"]["quantum"] == imu and set(imu) == {"acc", "gyr", "mag"}
    assert not any("quantum" in c for c in ch.values() if c["kind"] == "transform")
    r = CliRunner().invoke(app, ["info", str(fine)], env={"COLUMNS": "250"})
    assert r.exit_code == 0, r.output
    row = next(line for line in r.output.splitlines() if "/s1/A/orientation/seed" in line)
    assert "1e-06 (≤ 2e-06 rad)" in row
    assert "stored at" in r.output
