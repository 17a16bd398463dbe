"""`python -m services.viewer [--log runs/<run>/lcm.log]`: the browser viewer.

Without --log it subscribes to a running stack's LCM channels (--lcm-url, else $LCM_DEFAULT_URL)
and draws a frame every --period of sim time; with --log it replays the log with play/pause,
speed and a time slider. Terrain: --terrain/--terrain-opts, else the 'terrain ...' line of the
sim.log beside the log (or in --run-dir, live), else flat.
"""

from __future__ import annotations

import argparse
import asyncio
import errno
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from services.common import lcm_util
from services.viewer import scene as scene_mod

log = logging.getLogger("viewer")

DEFAULT_PORT = 7000
DEFAULT_PERIOD_S = 0.02  # one frame per 20 ms of sim time: 50 frames per sim second


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m services.viewer", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--log", type=Path, default=None, help="replay this LCM log instead of listening live")
    ap.add_argument("--lcm-url", default=None, help="LCM URL (else $LCM_DEFAULT_URL, else the default)")
    ap.add_argument("--host", default="127.0.0.1", help="address to serve on (default: this machine only)")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT, help="HTTP port (0: any free port)")
    ap.add_argument("--period", type=float, default=DEFAULT_PERIOD_S,
                    help="sim time between frames [s] (default 0.02: 50 frames per sim second)")
    ap.add_argument("--terrain", default=None, help="terrain name (flat, slope, stairs, rough)")
    ap.add_argument("--terrain-opts", default=None, help="terrain options as JSON, e.g. '{\"height\": 0.2}'")
    ap.add_argument("--run-dir", type=Path, default=None,
                    help="live: the run folder whose sim.log names the terrain (read once it appears)")
    ap.add_argument("--speed", type=float, default=1.0, help="replay speed (x sim time)")
    ap.add_argument("--start", type=float, default=None, help="replay: start at this sim time [s]")
    ap.add_argument("--paused", action="store_true", help="replay: start paused")
    ap.add_argument("--url-file", type=Path, default=None, help="write the page URL here once serving")
    ap.add_argument("--log-level", default="INFO")
    return ap


def _terrain(args, sim_log: Path | None):
    """(terrain, where it came from)."""
    if args.terrain is not None:
        try:
            opts = json.loads(args.terrain_opts) if args.terrain_opts else {}
        except ValueError as e:
            raise scene_mod.SceneError(f"--terrain-opts {args.terrain_opts!r} is not JSON: {e}") from None
        if not isinstance(opts, dict):
            raise scene_mod.SceneError(f"--terrain-opts {args.terrain_opts!r} is not a JSON object")
        return scene_mod.make_terrain(args.terrain, opts), "--terrain"
    if sim_log is not None:
        spec = scene_mod.terrain_from_sim_log(sim_log)
        if spec is not None:
            return scene_mod.make_terrain(*spec), str(sim_log)
    return scene_mod.make_terrain("flat"), "default (flat)"


def _listen(app, host: str, port: int):
    """Start the HTTP server: (server, port); a clear error naming the port if it is taken."""
    import tornado.httpserver
    import tornado.netutil

    try:
        sockets = tornado.netutil.bind_sockets(port, address=host)
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            raise scene_mod.SceneError(f"port {port} on {host} is in use (another viewer?): "
                                       "choose another with --port (make view PORT=...)") from None
        raise scene_mod.SceneError(f"cannot serve on {host}:{port}: {e.strerror}") from None
    server = tornado.httpserver.HTTPServer(app)
    server.add_sockets(sockets)
    return server, sockets[0].getsockname()[1]


async def _serve(args) -> int:
    import tornado.ioloop

    from services.viewer.server import Hub, Player, make_app

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    if args.log is not None:
        from services.viewer.source import LogSource

        source = LogSource(args.log)  # SceneError on a bad log, before anything is served
        terrain, where = _terrain(args, args.log.parent / "sim.log")
        hub = Hub()
        player = Player(source, hub, speed=args.speed, start=args.start, paused=args.paused)
        hub.on_control = player.control
        hub.set_scene(scene_mod.scene_message(terrain, "replay", (source.t0, source.t1)))
        server, port = _listen(make_app(hub), args.host, args.port)
        player.step()
        ticker = tornado.ioloop.PeriodicCallback(player.step, 1000.0 / 60.0)  # wall rate of the replay clock
        ticker.start()
        counters = lambda: {"log_frames": f"{source.t0:.2f}-{source.t1:.2f} s"}
        print(f"viewer: replaying {args.log} ({source.t1 - source.t0:.2f} s of sim time, terrain "
              f"{terrain.name} from {where})", flush=True)
    else:
        from services.viewer.source import LiveSource

        hub = Hub()
        terrain, where = _terrain(args, None if args.run_dir is None else args.run_dir / "sim.log")
        hub.set_scene(scene_mod.scene_message(terrain, "live"))
        server, port = _listen(make_app(hub), args.host, args.port)
        pending: list = [None]
        overwritten = [0]
        slot = threading.Lock()

        def hand_over():  # in the server's loop: publish the newest frame the LCM thread left
            with slot:
                frame, pending[0] = pending[0], None
            if frame is not None:
                hub.publish(frame)

        def on_frame(frame):  # in the LCM thread: one slot, the newest frame wins
            with slot:
                empty = pending[0] is None
                overwritten[0] += 0 if empty else 1
                pending[0] = frame
            if empty:
                loop.call_soon_threadsafe(hand_over)

        source = LiveSource(args.lcm_url, args.period, on_frame)
        thread = threading.Thread(target=source.run, name="lcm", daemon=True)
        thread.start()
        counters = lambda: dict(source.counters(), server_overwritten=overwritten[0])
        if args.run_dir is not None and where.startswith("default"):
            _watch_terrain(args, hub, loop)
        print(f"viewer: live on {source.url} (terrain {terrain.name} from {where})", flush=True)

    url = f"http://{'127.0.0.1' if args.host in ('0.0.0.0', '') else args.host}:{port}/"
    if args.url_file is not None:
        args.url_file.write_text(url + "\n")
    print(f"viewer: open {url}", flush=True)

    def stats():
        hub.status = counters()
        hub.send_stats()

    stats_cb = tornado.ioloop.PeriodicCallback(stats, 1000.0)
    stats_cb.start()
    await stop.wait()
    if args.log is None:
        source.stop.set()
    server.stop()
    totals = dict(hub.totals(), **counters())
    print("viewer: " + ", ".join(f"{k} {v}" for k, v in totals.items()), flush=True)
    return 0


def _watch_terrain(args, hub, loop) -> None:
    """Live with a run folder: the sim writes its terrain line at start-up; poll for it, then resend
    the scene (the sim starts after the viewer)."""
    import time

    def watch():
        for _ in range(600):
            spec = scene_mod.terrain_from_sim_log(args.run_dir / "sim.log")
            if spec is not None:
                try:
                    terrain = scene_mod.make_terrain(*spec)
                except scene_mod.SceneError as e:
                    log.warning("%s", e)
                    return
                loop.call_soon_threadsafe(hub.set_scene, scene_mod.scene_message(terrain, "live"))
                return
            time.sleep(0.5)

    threading.Thread(target=watch, name="terrain", daemon=True).start()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    lcm_util.setup_logging("viewer", args.log_level)
    logging.getLogger("tornado.access").setLevel(logging.WARNING)
    if args.period <= 0 or args.period > 1.0 / 30.0:
        print(f"viewer: --period {args.period} s: must be in (0, 1/30] (at least 30 frames per sim second)",
              file=sys.stderr)
        return 2
    if args.log is not None and not args.log.is_file():
        print(f"viewer: {args.log}: no such log file", file=sys.stderr)
        return 2
    try:
        os.nice(5)  # the stack's processes come first on a shared machine
    except OSError:
        pass
    try:
        return asyncio.run(_serve(args))
    except scene_mod.SceneError as e:
        print(f"viewer: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
