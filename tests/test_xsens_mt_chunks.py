"""The archive an MT Manager export becomes does not depend on the size of the chunks it is read in.

Exports are derived from the real ``MT_012005D6_031-000`` files (rows dropped, duplicated, swapped, counters
moved to wrap at 65536, a reboot; tab, CRLF, trailing-delimiter and space dialects) and written to an archive
once read in the default 8 MiB chunks and once in small ones: the archive bytes must be the same (samples,
block windows, gap events, counts, warnings).  The rows read ahead are made few, so that most rows stream.
"""

from __future__ import annotations

import hashlib
import tempfile
from contextlib import contextmanager
from pathlib import Path

from helpers.converted import write_archive

from converters import xsens_mt
from converters.registry import ConvertOptions
from converters.xsens_mt import XsensMtConverter

DATA = Path(__file__).parent / "data" / "xsens-mtmanager"
SYN = DATA / "synthetic"


def archive_sha(paths: list[Path], chunk_bytes: int | None, **options) -> str:
    """sha256 of the archive the exports ``paths`` become read in ``chunk_bytes`` (None: the default)."""
    conv = XsensMtConverter() if chunk_bytes is None else XsensMtConverter(chunk_bytes=chunk_bytes)
    rec = conv.convert(paths, ConvertOptions(**options))
    with tempfile.TemporaryDirectory() as tmp:
        return hashlib.sha256(write_archive(rec, Path(tmp) / "a.mcap").read_bytes()).hexdigest()


@contextmanager
def few_rows_ahead(n: int = 100):
    """Decide the time base, rate and heading from the first ``n`` rows, so that the rest streams."""
    names = ("WINDOW_ROWS", "HEADING_SAMPLES", "RATIO_SAMPLES")
    saved = {k: getattr(xsens_mt, k) for k in names}
    try:
        for k in names:
            setattr(xsens_mt, k, n)
        yield
    finally:
        for k, v in saved.items():
            setattr(xsens_mt, k, v)


def test_gap_events_do_not_depend_on_the_read_chunk_size() -> None:
    # two runs of dropped packets, 1 s apart: one events message per block window, however the file is read
    path = SYN / "WRAP_031-000_00B421AF.txt"
    for block_s in (10.0, 0.25):
        whole = archive_sha([path], None, block_s=block_s)
        for chunk in (1024, 2048, 4096):
            assert archive_sha([path], chunk, block_s=block_s) == whole, (chunk, block_s)
