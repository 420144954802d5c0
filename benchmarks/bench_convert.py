"""Xsens MT Manager text conversion (rows/s) against pyarrow's CSV reader alone on the same file.

Data: the bundled OpenSim trial's ``00B4227B`` export (Xsens MTw, 100 Hz, tab-separated, acc + gyr + mag
+ rotation matrix, 3,369 rows) repeated to ``rows`` rows with the PacketCounter continuing (and wrapping at
65,536), so the file is a long real export.  Measured side by side, interleaved, best of ``repeats``:

* ``gyrofree convert`` — :func:`toolkit.pipeline.convert`: parse (once, on a worker thread: the compiled
  tokenizer ``toolkit/decimal_rows.py``, the needed columns only), detect the heading, convert the
  orientation, hash the source (on a thread of its own), write the archive (encoded on a worker thread,
  compressed on another) — what the command does;
* ``converter only`` — the converter's block stream consumed without writing;
* ``pyarrow.csv.read_csv`` — the whole file into an Arrow table, nothing else (the practical limit of a
  parse; it holds the whole file in memory, which conversion must not).

The goal (issue 11) is ``gyrofree convert`` >= 1x ``pyarrow.csv.read_csv`` in wall time.  Both use every
core, so on a shared machine the CPU-time ratio is the steadier figure; the load average is reported with
the numbers.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

from benchmarks.timing import interleaved

ROOT = Path(__file__).resolve().parent.parent
SOURCE = "MT_012005D6_031-000_00B4227B.txt"
CANDIDATES = (ROOT / "toolkit" / "data" / "sample" / SOURCE, ROOT / "tests" / "data" / "xsens-mtmanager" / SOURCE)


def long_export(path: Path, n_rows: int) -> int:
    """Write the trial's rows repeated to ``n_rows`` into ``path``; returns the number of header lines."""
    src = next(p for p in CANDIDATES if p.exists())
    lines = src.read_bytes().split(b"\n")
    head = [ln for ln in lines if ln.startswith(b"//")]
    columns = lines[len(head)]
    rows = [ln.split(b"\t", 1)[1] for ln in lines[len(head) + 1 :] if ln.strip()]
    with open(path, "wb") as f:
        f.write(b"\n".join(head + [columns]) + b"\n")
        for i0 in range(0, n_rows, len(rows)):
            part = rows[: min(len(rows), n_rows - i0)]
            f.write(b"".join(b"%05d\t%s\n" % ((i0 + k) % 65536, r) for k, r in enumerate(part)))
    return len(head)


def run(rows: int = 1_000_000, repeats: int = 3, hours: float | None = None) -> dict[str, Any]:
    import pyarrow.csv as pacsv

    from converters.registry import converters
    from toolkit.pipeline import ConvertOptions
    from toolkit.pipeline import convert as convert_stage

    if hours is not None:  # --hours scales the file like the recordings: 100 Hz rows
        rows = max(10_000, int(hours * 3600 * 100))
    tmp = Path(tempfile.mkdtemp(prefix="gyrofree-bench-"))
    src = tmp / f"long_{SOURCE.split('_')[-1]}"
    n_head = long_export(src, rows)
    out = tmp / "long.mcap"
    opts = ConvertOptions(start_ns=1_704_067_200 * 10**9, force=True)

    def convert() -> None:
        convert_stage([src], out, opts)

    def converter_only() -> None:
        rec = converters()["xsens-mt"].convert([src], opts)
        for _ in rec.blocks:
            pass

    def arrow() -> None:
        pacsv.read_csv(src, read_options=pacsv.ReadOptions(skip_rows=n_head),
                       parse_options=pacsv.ParseOptions(delimiter="\t"))

    load_start = os.getloadavg()
    t = interleaved({"gyrofree convert": convert, "converter only": converter_only,
                     "pyarrow.csv.read_csv": arrow}, repeats)
    load_end = os.getloadavg()
    size = src.stat().st_size
    base = t["pyarrow.csv.read_csv"]
    table = {name: {"rows/s (wall)": rows / x.wall, "rows/s (CPU)": rows / x.cpu, "MB/s (wall)": size / x.wall / 1e6,
                    "x pyarrow (wall)": base.wall / x.wall, "x pyarrow (CPU)": base.cpu / x.cpu}
             for name, x in t.items()}
    archive_mb = out.stat().st_size / 1e6
    for p in (src, out):
        p.unlink(missing_ok=True)
    tmp.rmdir()
    return {
        "title": "Xsens MT Manager text conversion",
        "data": f"{SOURCE} rows repeated to {rows:,} rows ({size / 1e6:.0f} MB of text; archive {archive_mb:.0f} MB)",
        "results": table,
        "goal": "gyrofree convert >= 1x pyarrow.csv.read_csv (wall)",
        "goal met": "yes" if table["gyrofree convert"]["x pyarrow (wall)"] >= 1.0 else "no",
        "load average (1/5/15 min) at start / end": " / ".join(f"{x:.1f}" for x in load_start) + "  ->  "
        + " / ".join(f"{x:.1f}" for x in load_end),
    }


if __name__ == "__main__":
    from benchmarks.run import render_result

    print(render_result("bench_convert", run()))
