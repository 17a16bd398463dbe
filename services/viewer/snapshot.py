"""`python -m services.viewer.snapshot LOG T OUT.png`: the viewer's page at sim time T, as a PNG.

Starts the viewer on the log (paused at T, a free port), opens the page in headless Chromium
(Debian's `chromium`, software WebGL) over the DevTools protocol, waits until the page has drawn
a frame, and saves a screenshot. Beside OUT it writes OUT.json: the frame's sim time and where
the pelvis projects on the image [px] (what the test looks at).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--mute-audio", "--hide-scrollbars",
)  # fmt: skip


class SnapshotError(RuntimeError):
    pass


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _wait_file(path: Path, proc: subprocess.Popen, what: str, timeout_s: float) -> str:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if path.exists() and path.read_text().strip():
            return path.read_text()
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace").strip() if proc.stderr else ""
            raise SnapshotError(f"{what} exited (code {proc.returncode}) before it was ready: {err[-500:]}")
        time.sleep(0.05)
    raise SnapshotError(f"{what} not ready after {timeout_s:.0f} s")


class _Cdp:
    """A minimal DevTools protocol client over tornado's websocket client."""

    def __init__(self, conn):
        self.conn, self.next_id = conn, 0
        self.errors: list[str] = []  # the page's uncaught exceptions and console errors

    async def call(self, method: str, **params):
        self.next_id += 1
        my_id = self.next_id
        await self.conn.write_message(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            raw = await self.conn.read_message()
            if raw is None:
                raise SnapshotError("Chromium closed the DevTools connection")
            msg = json.loads(raw)
            if msg.get("method") == "Runtime.exceptionThrown":
                d = msg["params"]["exceptionDetails"]
                self.errors.append(str(d.get("exception", {}).get("description") or d.get("text")))
            elif msg.get("method") == "Runtime.consoleAPICalled" and msg["params"].get("type") == "error":
                args = msg["params"]["args"]
                self.errors.append(" ".join(str(a.get("value", a.get("description"))) for a in args))
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise SnapshotError(f"DevTools {method}: {msg['error']}")
                return msg.get("result", {})


async def _capture(devtools_port: int, page_url: str, out: Path, width: int, height: int,
                   timeout_s: float) -> dict:  # fmt: skip
    import tornado.httpclient
    import tornado.websocket

    client = tornado.httpclient.AsyncHTTPClient()
    targets = json.loads((await client.fetch(f"http://127.0.0.1:{devtools_port}/json/list")).body)
    pages = [t for t in targets if t.get("type") == "page"]
    if not pages:
        raise SnapshotError("Chromium has no page to drive")
    conn = await tornado.websocket.websocket_connect(pages[0]["webSocketDebuggerUrl"],
                                                     max_message_size=1 << 28)  # fmt: skip
    cdp = _Cdp(conn)
    await cdp.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                   mobile=False)  # fmt: skip
    await cdp.call("Runtime.enable")
    await cdp.call("Page.navigate", url=page_url)
    probe = ("(() => { const s = window.atlasViewer; if (!s || !s.ready) return null;"
             " return JSON.stringify({t: s.last.t, pelvis_px: s.pelvisPixel(), drawn: s.drawn}); })()")
    t_end = time.monotonic() + timeout_s
    info = None
    while time.monotonic() < t_end:
        r = await cdp.call("Runtime.evaluate", expression=probe, returnByValue=True)
        value = r.get("result", {}).get("value")
        if value:
            await asyncio.sleep(0.5)  # a few more animation frames: the canvas holds the drawn frame
            r = await cdp.call("Runtime.evaluate", expression=probe, returnByValue=True)
            info = json.loads(r["result"]["value"])
            break
        await asyncio.sleep(0.2)
    if info is None:
        why = "; ".join(cdp.errors[:3]) or "no error on the page (WebGL unavailable?)"
        raise SnapshotError(f"the page drew no frame within {timeout_s:.0f} s: {why[:600]}")
    import base64

    shot = await cdp.call("Page.captureScreenshot", format="png")
    out.write_bytes(base64.b64decode(shot["data"]))
    conn.close()
    return dict(info, width=width, height=height)


def snapshot(log: Path, t: float, out: Path, width: int = 1280, height: int = 720, timeout_s: float = 60.0,
             extra_viewer_args=()) -> dict:  # fmt: skip
    chromium = find_chromium()
    if chromium is None:
        raise SnapshotError("no Chromium found (install Debian's 'chromium' package)")
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="viewer-snap-") as tmp:
        tmp = Path(tmp)
        url_file = tmp / "url"
        repo = str(Path(__file__).resolve().parents[2])  # this tree's services, whatever is installed
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [repo, os.environ.get("PYTHONPATH")])))
        viewer = subprocess.Popen(
            [sys.executable, "-m", "services.viewer", "--log", str(log), "--start", str(t), "--paused",
             "--port", "0", "--url-file", str(url_file), *extra_viewer_args],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)  # fmt: skip
        browser = None
        try:
            url = _wait_file(url_file, viewer, "the viewer", timeout_s).strip()
            profile = tmp / "profile"
            browser = subprocess.Popen(
                [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                 f"--window-size={width},{height}", "about:blank"],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
            port = int(_wait_file(profile / "DevToolsActivePort", browser, "Chromium", timeout_s).split()[0])
            info = asyncio.run(_capture(port, url, out, width, height, timeout_s))
        finally:
            for p in (browser, viewer):
                if p is not None and p.poll() is None:
                    p.terminate()
                    try:
                        p.wait(timeout=5)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait()
    out.with_suffix(".json").write_text(json.dumps(info, indent=1) + "\n")
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.viewer.snapshot", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log", type=Path)
    ap.add_argument("t", type=float, help="sim time [s]")
    ap.add_argument("out", type=Path, help="PNG to write")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--timeout", type=float, default=60.0, help="[s]")
    args = ap.parse_args(argv)
    try:
        info = snapshot(args.log, args.t, args.out, args.width, args.height, args.timeout)
    except SnapshotError as e:
        print(f"snapshot: {e}", file=sys.stderr)
        return 2
    print(f"snapshot: {args.out} (t {info['t']:.3f} s, pelvis at px {info['pelvis_px'][0]:.0f}, "
          f"{info['pelvis_px'][1]:.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
