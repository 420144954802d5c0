"""End to end in a real browser: Rerun's own web viewer serves a written .rrd on 127.0.0.1, headless Chromium
(SwiftShader WebGL) opens it, and the screenshot must show the plots drawn — in the colours gyrofree gave
its series — not a blank, black or still-loading page.

Run with ``make e2e``.  Chromium must not reach beyond loopback: every host name but 127.0.0.1 resolves to
nothing and every other address goes to a dead local proxy.  The screenshot is kept in tests/artifacts/.

``python tests/test_e2e_browser.py IN.rrd OUT.png [X,Y ...]`` takes the same screenshot of any .rrd, after
clicking at the given points (docs/img).
"""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.e2e

ARTIFACTS = Path(__file__).parent / "artifacts"
WINDOW = (1600, 1000)
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
    "--disable-default-apps", "--disable-extensions", "--no-default-browser-check", "--mute-audio",
    # Loopback only: names resolve to nothing but 127.0.0.1; any other address goes to a dead proxy port.
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
    "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=127.0.0.1",
    f"--window-size={WINDOW[0]},{WINDOW[1]}",
]


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float = 30.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def listening_addresses(pid: int) -> list[str]:
    """Local addresses the process listens on (from ``ss``), to check the loopback binding."""
    out = subprocess.run(["ss", "-ltnpH"], capture_output=True, text=True, check=False).stdout
    return [line.split()[3] for line in out.splitlines() if f"pid={pid}," in line]


class Cdp:
    """The few Chrome DevTools Protocol calls this test needs, over one websocket."""

    def __init__(self, ws_url: str):
        import websocket

        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.next_id = 0

    def call(self, method: str, **params: object) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def close(self) -> None:
        self.ws.close()


def image_stats(png: bytes) -> dict[str, float]:
    """Background share, non-background share, distinct colours and pixels near gyrofree's series colours."""
    from PIL import Image

    from toolkit.view.colors import ESTIMATE_COLORS
    from toolkit.view.signals import AXIS_COLORS

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    flat = img.reshape(-1, 3)
    codes = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    values, counts = np.unique(codes, return_counts=True)
    bg = values[np.argmax(counts)]
    bg_rgb = np.array([(bg >> 16) & 255, (bg >> 8) & 255, bg & 255])
    non_bg = np.abs(flat - bg_rgb).sum(axis=1) > 40
    series = [c for cs in AXIS_COLORS.values() for c in cs] + ESTIMATE_COLORS
    near = [int((np.abs(flat - np.array(c)).sum(axis=1) < 40).sum()) for c in series]
    quantised = np.unique(codes >> 3 & 0x1F1F1F).size  # 5 bits per channel
    return {
        "background_share": float(counts.max() / codes.size),
        "non_background_share": float(non_bg.mean()),
        "colours": float(quantised),
        "series_colours_seen": float(sum(n >= 30 for n in near)),
        "brightness": float(flat.mean()),
    }


def drew_plots(stats: dict[str, float]) -> bool:
    return (stats["non_background_share"] > 0.03 and stats["colours"] > 60 and stats["series_colours_seen"] >= 3
            and stats["brightness"] > 8)


def screenshot_rrd(rrd: Path, out_png: Path, timeout_s: float = 150.0,
                   clicks: list[tuple[int, int]] | None = None, settle_s: float = 3.0) -> dict[str, float]:
    """Serve ``rrd`` with Rerun's web viewer, screenshot it in headless Chromium once the plots drew
    (after clicking at each ``(x, y)`` of ``clicks``, e.g. on a tab), ``settle_s`` later (the viewer keeps
    loading the rest of a large file after the first plots appear)."""
    from toolkit.view.serve import rerun_executable, web_command, web_url

    exe = chromium()
    if exe is None:
        raise FileNotFoundError("chromium")
    with tempfile.TemporaryDirectory(prefix="gyrofree-e2e-") as tmp:
        home = Path(tmp)
        env = {**os.environ, "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
               "XDG_DATA_HOME": str(home / ".local/share"), "XDG_CACHE_HOME": str(home / ".cache")}
        subprocess.run([rerun_executable(), "analytics", "disable"], env=env, capture_output=True, check=False)
        web, grpc, debug = free_port(), free_port(), free_port()
        server = subprocess.Popen(web_command(rrd, "127.0.0.1", web, grpc), env=env, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, start_new_session=True)
        browser = None
        try:
            wait_port(web)
            wait_port(grpc)
            addrs = listening_addresses(server.pid)
            assert addrs and all(a.startswith("127.0.0.1:") for a in addrs), addrs
            browser = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={home / 'chromium'}",
                                        f"--remote-debugging-port={debug}", "--remote-debugging-address=127.0.0.1",
                                        "about:blank"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                       start_new_session=True)
            wait_port(debug)
            pages = []
            t_end = time.monotonic() + 30
            while not pages and time.monotonic() < t_end:
                with urllib.request.urlopen(f"http://127.0.0.1:{debug}/json/list", timeout=10) as r:  # noqa: S310
                    pages = [p for p in json.load(r) if p.get("type") == "page"]
                time.sleep(0.3)
            cdp = Cdp(pages[0]["webSocketDebuggerUrl"])
            try:
                cdp.call("Page.enable")
                cdp.call("Emulation.setDeviceMetricsOverride", width=WINDOW[0], height=WINDOW[1],
                         deviceScaleFactor=1, mobile=False)
                cdp.call("Page.navigate", url=web_url("127.0.0.1", web, grpc))
                t_end = time.monotonic() + timeout_s
                png, stats = b"", {}
                while time.monotonic() < t_end:
                    time.sleep(3.0)
                    png = base64.b64decode(cdp.call("Page.captureScreenshot", format="png")["data"])
                    stats = image_stats(png)
                    if drew_plots(stats):
                        for x, y in clicks or []:
                            for kind in ("mousePressed", "mouseReleased"):
                                cdp.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)
                            time.sleep(1.0)
                        time.sleep(max(settle_s, 8.0 if clicks else 0.0))  # let the views finish drawing
                        png = base64.b64decode(cdp.call("Page.captureScreenshot", format="png")["data"])
                        stats = image_stats(png)
                        break
            finally:
                cdp.close()
            out_png.parent.mkdir(parents=True, exist_ok=True)
            out_png.write_bytes(png)
            return stats
        finally:
            for p in (browser, server):
                if p is not None and p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(10)
                    except subprocess.TimeoutExpired:
                        p.kill()


@pytest.mark.skipif(chromium() is None, reason="chromium is not installed (Debian: apt-get install chromium)")
def test_web_viewer_draws_the_plots(tmp_path: Path) -> None:
    pytest.importorskip("websocket", reason="websocket-client (dev dependency) is not installed")
    sys.path.insert(0, str(Path(__file__).parent))
    from helpers.view_archives import write_trial

    from toolkit.view import write_rrd

    rrd = write_rrd(write_trial(tmp_path / "trial.mcap", seconds=30), tmp_path / "trial.rrd")
    shot = ARTIFACTS / "view-e2e.png"
    stats = screenshot_rrd(rrd, shot)
    (ARTIFACTS / "view-e2e.json").write_text(json.dumps(stats, indent=2) + "\n")
    assert drew_plots(stats), f"the viewer did not draw the plots (see {shot}): {stats}"


if __name__ == "__main__":
    # python tests/test_e2e_browser.py IN.rrd OUT.png [X,Y ...]   (clicks, e.g. 282,78 = the third sensor's
    # Overview tab); GYROFREE_E2E_SETTLE_S=60 waits a minute after the first plots for a large file
    where = [tuple(int(v) for v in a.split(",")) for a in sys.argv[3:]]
    settle = float(os.environ.get("GYROFREE_E2E_SETTLE_S", "3"))
    print(json.dumps(screenshot_rrd(Path(sys.argv[1]), Path(sys.argv[2]), clicks=where, settle_s=settle), indent=2))
