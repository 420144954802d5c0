"""Regenerate the bad-input corpus from the real Xsens MT Manager fixture (run from the repository root).

    .venv/bin/python tests/data/bad/make_corpus.py

Every text file is derived from the first 60 data rows of
``tests/data/xsens-mtmanager/MT_012005D6_031-000_00B421AF.txt`` (OpenSim, Apache-2.0) with one defect each;
``dot-*.csv`` are derived the same way from the first 60 data rows of
``tests/data/xsens-dot/Pelvis_20210820_202113_836.csv`` (MIT).  ``corpus.json`` says what each file is and
what gyrofree must do with it (``refuse``: exit 2 with a message naming the file and, where given, the line;
``warn``: convert and record a warning; ``same``: convert to exactly the samples of the clean crop;
``same-or-refuse`` / ``warn-or-refuse``: either of those).  The output is deterministic.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE.parent / "xsens-mtmanager" / "MT_012005D6_031-000_00B421AF.txt"
ROWS = 60
DEV = "00B421AF"


def _lines() -> tuple[list[str], list[str], list[list[str]]]:
    text = SOURCE.read_text(encoding="ascii")
    lines = text.split("\n")
    header = lines[:5]
    columns = lines[5].split("\t")
    rows = [ln.split("\t") for ln in lines[6 : 6 + ROWS]]
    return header, columns, rows


def _text(header: list[str], columns: list[str], rows: list[list[str]], sep: str = "\t", eol: str = "\n") -> str:
    return eol.join(header + [sep.join(columns)] + [sep.join(r) for r in rows]) + eol


def main() -> None:
    header, cols, rows = _lines()
    ix = {c: i for i, c in enumerate(cols)}
    files: dict[str, tuple[bytes, dict]] = {}

    def add(name: str, data: str | bytes, expect: str, **facts) -> None:
        files[f"{name}_{DEV}.txt"] = (data.encode("ascii") if isinstance(data, str) else data,
                                      {"expect": expect, **facts})

    clean = _text(header, cols, rows)
    add("clean", clean, "same", what="the first 60 data rows of the real export, unchanged")
    add("empty", b"", "refuse", what="0 bytes")
    add("header-only", _text(header, cols, []), "refuse", what="header and column line, no data row")
    cut = clean.rstrip("\n")
    add("truncated-last-line", cut[: cut.rfind("\t") - 3], "refuse", line=6 + ROWS,
        what="the last row ends in the middle of a field (an export cut short)")
    add("binary-garbage", random.Random(7).randbytes(4096), "refuse", what="4 KiB of random bytes")
    add("wrong-delimiter", _text(header, cols, rows, sep="|"), "refuse",
        what="fields separated by '|' (no delimiter gyrofree knows)")
    add("decimal-commas", _text(header, cols, [[v.replace(".", ",") for v in r] for r in rows]),
        "same-or-refuse", line=7, what="decimal commas (3,030769) in a tab-separated file")
    dup = list(cols)
    dup[ix["Acc_Y"]] = "Acc_X"
    add("duplicated-column", _text(header, dup, rows), "refuse", column="Acc_X",
        what="the column Acc_X appears twice (Acc_Y renamed)")
    # Acc and Mag column groups swapped, in the header and in every row: the same data in another order.
    order = list(range(len(cols)))
    a, m = [ix[f"Acc_{k}"] for k in "XYZ"], [ix[f"Mag_{k}"] for k in "XYZ"]
    for i, j in zip(a, m, strict=True):
        order[i], order[j] = order[j], order[i]
    add("swapped-columns", _text(header, [cols[i] for i in order], [[r[i] for i in order] for r in rows]),
        "same", what="Acc_* and Mag_* column groups swapped (header and data together)")
    bad = [list(r) for r in rows]
    bad[16][ix["Acc_Y"]] = "abc"
    add("text-in-numeric", _text(header, cols, bad), "refuse", line=6 + 17, column="Acc_Y",
        what="'abc' in Acc_Y of data row 17")
    nan = [list(r) for r in rows]
    for r in nan[30:40]:
        for k in "XYZ":
            r[ix[f"Acc_{k}"]] = "NaN"
            r[ix[f"Mag_{k}"]] = "NaN"
    add("nan-run", _text(header, cols, nan), "warn", warning="NaN",
        what="Acc and Mag NaN for data rows 31-40 (lost samples)")
    inf = [list(r) for r in rows]
    for r in inf[40:45]:
        r[ix["Acc_Z"]] = "inf"
    add("inf-run", _text(header, cols, inf), "warn-or-refuse", warning="infinite", line=6 + 41,
        what="Acc_Z = inf for data rows 41-45")
    back = [list(r) for r in rows]
    back[20], back[21] = back[21], back[20]
    add("counter-out-of-order", _text(header, cols, back), "warn-or-refuse", warning="backwards", line=6 + 22,
        what="data rows 21 and 22 swapped (PacketCounter goes 03604, 03603)")
    dups = rows[:10] + [rows[9], rows[9]] + rows[10:]
    add("duplicated-rows", _text(header, cols, dups), "warn", warning="duplicat",
        what="data row 10 repeated twice more (same counter, same values)")
    reboot = [list(r) for r in rows]
    for k, r in enumerate(reboot[30:]):
        r[ix["PacketCounter"]] = f"{10 + k:05d}"
    add("counter-reboot", _text(header, cols, reboot), "warn", warning="reboot",
        what="PacketCounter jumps from 03612 back to 00010 at data row 31 (sensor reboot) and counts on")
    absurd = [list(r) for r in rows]
    absurd[25][ix["Acc_X"]] = "1000000.000000"
    add("absurd-acc", _text(header, cols, absurd), "warn", warning="acc",
        what="Acc_X = 1e6 m/s² in data row 26")
    mixed = "".join(ln + ("\r\n" if i % 2 else "\n") for i, ln in enumerate(clean.rstrip("\n").split("\n")))
    add("mixed-line-endings", mixed, "same", what="CRLF and LF alternating")
    add("utf16", b"\xff\xfe" + clean.encode("utf-16-le"), "same-or-refuse", warning="UTF-16",
        what="the clean crop saved as UTF-16 LE with a BOM (Windows 'Unicode')")

    _dot_files(files)
    files["empty.mcap"] = (b"", {"expect": "refuse", "what": "0-byte .mcap"})
    full = _small_archive()
    files["truncated.mcap"] = (full[: len(full) * 3 // 5], {"expect": "refuse", "what": (
        "a gyrofree archive of 2 s of synthetic samples cut at 60 % of its length (no summary, no footer)")})
    files["foreign.mcap"] = (_foreign_mcap(), {"expect": "refuse", "what": (
        "a sound MCAP file written by another tool (ros2msg schema, /chatter topic, no gyrofree metadata)")})

    for name, (data, _) in files.items():
        (HERE / name).write_bytes(data)
    (HERE / "corpus.json").write_text(json.dumps({k: v for k, (_, v) in files.items()}, indent=1, sort_keys=True)
                                      + "\n")


DOT_SOURCE = HERE.parent / "xsens-dot" / "Pelvis_20210820_202113_836.csv"


def _dot_files(files: dict[str, tuple[bytes, dict]]) -> None:
    """Xsens DOT variants: the first 60 data rows of the real Pelvis export (MIT) with one defect each."""
    lines = DOT_SOURCE.read_bytes().decode("utf-8").split("\n")
    start = next(i for i, ln in enumerate(lines) if ln.startswith("PacketCounter")) + 1
    head, rows = lines[:start], [ln.split(",") for ln in lines[start : start + ROWS]]
    cols = lines[start - 1].split(",")
    ix = {c: i for i, c in enumerate(cols)}

    def add(defect: str, body: list[list[str]], expect: str, **facts) -> None:
        text = "\n".join(head + [",".join(r) for r in body]) + "\n"
        files[f"dot-{defect}_20210820_202113_836.csv"] = (text.encode("utf-8"), {"expect": expect, **facts})

    reboot = [list(r) for r in rows]
    for k, r in enumerate(reboot[30:]):
        r[ix["PacketCounter"]] = str(1 + k)
        r[ix["SampleTimeFine"]] = str(1000 + 16667 * k)
    add("reboot", reboot, "warn", warning="reboot",
        what="PacketCounter and SampleTimeFine restart at data row 31 (sensor reboot)")
    add("duplicated-rows", rows[:10] + [rows[9], rows[9]] + rows[10:], "warn", warning="duplicat|repeat",
        what="data row 10 repeated twice more")
    swapped = [list(r) for r in rows]
    swapped[20], swapped[21] = swapped[21], swapped[20]
    add("out-of-order", swapped, "warn-or-refuse", warning="backwards|out of order", line=start + 22,
        what="data rows 21 and 22 swapped")
    absurd = [list(r) for r in rows]
    absurd[25][ix["FreeAcc_X"]] = "1000000.000000"
    add("absurd-acc", absurd, "warn", warning="acc", what="FreeAcc_X = 1e6 m/s² in data row 26")
    bad = [list(r) for r in rows]
    bad[16][ix["Quat_Y"]] = "abc"
    add("text-in-numeric", bad, "refuse", line=start + 17, column="Quat_Y", what="'abc' in Quat_Y of data row 17")
    add("header-only", [], "refuse", what="the header and column line, no data row")


def _small_archive() -> bytes:
    import tempfile

    import numpy as np

    from toolkit.archive.writer import ArchiveWriter
    from toolkit.model import ImuBlock, RecordingInfo, SensorInfo

    t0 = 1_704_067_200 * 10**9
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "small.mcap"
        sensors = [SensorInfo("S0", channels=("acc", "mag"), nominal_rate_hz=100.0)]
        with ArchiveWriter(out, RecordingInfo(subject="bad", start_ns=t0, converter="make_corpus"), sensors,
                           chunk_size=4096) as w:
            for k in range(20):
                t = t0 + (np.arange(10) + 10 * k) * 10_000_000
                rng = np.random.default_rng(k)
                w.write(ImuBlock("S0", t, rng.normal(size=(10, 3)), None, rng.normal(size=(10, 3))))
        return out.read_bytes()


def _foreign_mcap() -> bytes:
    import io

    from mcap.writer import Writer

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros2", library="another tool 1.0")
    sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
    cid = w.register_channel("/chatter", "cdr", sid)
    for i in range(10):
        t = 1_704_067_200 * 10**9 + i * 10**8
        w.add_message(cid, log_time=t, data=b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00", publish_time=t)
    w.finish()
    return buf.getvalue()


if __name__ == "__main__":
    main()
