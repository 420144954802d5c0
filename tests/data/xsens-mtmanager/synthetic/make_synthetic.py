"""Regenerate the synthetic MT Manager exports of this folder from the real OpenSim files one level up.

Run from anywhere: ``python tests/data/xsens-mtmanager/synthetic/make_synthetic.py``.  Every file is a
mechanical rewrite of real rows (no value is invented except the counters of the wrap file):

* ``SPACE_031-000_00B4227B.txt``: header + first 200 rows of ``MT_012005D6_031-000_00B4227B.txt`` with every
  tab replaced by one space, as a space-delimited export writes it — the 13 empty time/UTC cells of each row
  become a run of spaces;
* ``CRLF_BOM_01-000_00B42D4D.txt``: ``MT46_01-000_00B42D4D.txt`` with a UTF-8 byte-order mark and CRLF endings;
* ``NOHEADER_01-000_00B42D4E.txt``: ``MT46_01-000_00B42D4E.txt`` without its ``//`` lines (starts with the
  column line);
* ``WRAP_031-000_00B421AF.txt``: header + first 300 rows of ``MT_012005D6_031-000_00B421AF.txt`` with the
  PacketCounter rewritten to count from 65436 (so it wraps to 00000 after row 100, zero-padded to 5 digits)
  and rows 150–152 and 250 deleted (two gaps: 3 and 1 packets dropped).
"""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
REAL = HERE.parent


def _split(path: Path) -> tuple[list[bytes], list[bytes]]:
    lines = path.read_bytes().splitlines(keepends=True)
    n_head = next(i for i, ln in enumerate(lines) if not ln.startswith(b"//")) + 1  # + the column line
    return lines[:n_head], lines[n_head:]


def main() -> None:
    head, rows = _split(REAL / "MT_012005D6_031-000_00B4227B.txt")
    (HERE / "SPACE_031-000_00B4227B.txt").write_bytes(b"".join(ln.replace(b"\t", b" ") for ln in head + rows[:200]))

    raw = (REAL / "MT46_01-000_00B42D4D.txt").read_bytes()
    (HERE / "CRLF_BOM_01-000_00B42D4D.txt").write_bytes(b"\xef\xbb\xbf" + raw.replace(b"\n", b"\r\n"))

    head, rows = _split(REAL / "MT46_01-000_00B42D4E.txt")
    (HERE / "NOHEADER_01-000_00B42D4E.txt").write_bytes(b"".join(head[-1:] + rows))

    head, rows = _split(REAL / "MT_012005D6_031-000_00B421AF.txt")
    out = []
    for i, ln in enumerate(rows[:300]):
        if i in (150, 151, 152, 250):
            continue
        _, rest = ln.split(b"\t", 1)
        out.append(b"%05d\t" % ((65436 + i) % 65536) + rest)
    (HERE / "WRAP_031-000_00B421AF.txt").write_bytes(b"".join(head + out))


if __name__ == "__main__":
    main()
