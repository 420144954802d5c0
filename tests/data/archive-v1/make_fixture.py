"""How ``mt031-v1.mcap`` was made (run once with gyrofree 0.1, commit 6d4183a, whose writer wrote archive v1).

The first 3 s of Xsens MTw trial 031 (sensors 00B421AF and 00B42263, ``tests/data/xsens-mtmanager``)
converted by gyrofree 0.1, cut to a window, with an event track and a derived-channel record added, so
the fixture holds every v1 message kind: ImuBlock (acc, gyr, mag), OrientationBlock, EventBlock,
FrameTransform previews and the three metadata records.  Kept as written: later gyrofree versions must
read it (tests/test_archive_v2.py).

    gyrofree convert MT_012005D6_031-000_00B421AF.txt MT_012005D6_031-000_00B42263.txt -o mt2.mcap
    python tests/data/archive-v1/make_fixture.py mt2.mcap tests/data/archive-v1/mt031-v1.mcap
"""

import sys

import numpy as np

from toolkit.archive.reader import Archive
from toolkit.archive.writer import ArchiveWriter
from toolkit.model import EventBlock


def main(src: str, dst: str) -> None:
    with Archive(src) as a:
        t0 = a.start_ns
        t1 = t0 + 3 * 10**9
        with ArchiveWriter(dst, a.info, a.sensors, force=True) as w:
            for b in a.iter_blocks(t0, t1):
                w.write(b)
            w.write(EventBlock("movement", np.array([t0 + 10**9]), np.array([t0 + 2 * 10**9]), ["moving"], ""))
            w.add_channel_metadata({"topic": f"/{a.subject}/00B421AF/orientation/reference", "sensor": "00B421AF",
                                    "source": "reference", "estimator": "xsens", "parameters": {"profile": "x"},
                                    "inputs": ["acc", "mag"]})


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
