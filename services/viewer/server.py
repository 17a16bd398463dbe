"""The viewer's web server (tornado): the page, meshcat's three.js bundle, and a websocket per
browser tab that carries the scene once and then frames.

Flow control: a page acknowledges each frame after drawing it; a client with MAX_IN_FLIGHT frames
unacknowledged gets no more, only its newest pending frame is kept and every frame replaced
unsent counts as dropped for that client. So a slow or stalled browser costs the server a bounded
amount of memory and nothing upstream waits for it.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import tornado.web
import tornado.websocket

log = logging.getLogger("viewer")

STATIC_DIR = Path(__file__).parent / "static"
MAX_IN_FLIGHT = 2


def meshcat_bundle() -> Path:
    """meshcat's prebuilt viewer script (three.js, orbit controls, scene tree) from its Python package."""
    import meshcat

    path = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    if not path.exists():
        raise FileNotFoundError(f"meshcat's viewer bundle not found at {path}")
    return path


class Client:
    """One page's connection state and counters."""

    def __init__(self, ws: FrameSocket):
        self.ws = ws
        self.in_flight = 0
        self.pending: str | None = None
        self.sent = 0
        self.dropped = 0
        self.connected_at = time.monotonic()

    def offer(self, frame_json: str) -> None:
        if self.in_flight >= MAX_IN_FLIGHT:
            if self.pending is not None:
                self.dropped += 1
            self.pending = frame_json
            return
        self._send(frame_json)

    def ack(self) -> None:
        self.in_flight = max(0, self.in_flight - 1)
        if self.pending is not None and self.in_flight < MAX_IN_FLIGHT:
            frame, self.pending = self.pending, None
            self._send(frame)

    def _send(self, frame_json: str) -> None:
        try:
            self.ws.write_message(frame_json)
        except tornado.websocket.WebSocketClosedError:
            return
        self.in_flight += 1
        self.sent += 1


class Hub:
    """The clients, the scene and the newest frame (what a page that connects gets first)."""

    def __init__(self, on_control=None):
        self.clients: dict[FrameSocket, Client] = {}
        self.scene_json: str | None = None
        self.last_frame_json: str | None = None
        self.frames_published = 0
        self.on_control = on_control  # replay: the player's control handler
        self.closed_stats: list[dict] = []
        self.status: dict = {}  # extra counters shown on the page (source's, player's)

    def set_scene(self, scene: dict) -> None:
        self.scene_json = json.dumps(scene)
        for ws in list(self.clients):
            ws.write_message(self.scene_json)

    def publish(self, frame: dict) -> None:
        self.frames_published += 1
        self.last_frame_json = json.dumps(frame, separators=(",", ":"))
        for c in list(self.clients.values()):
            c.offer(self.last_frame_json)

    def send_stats(self) -> None:
        for c in list(self.clients.values()):
            msg = {"type": "stats", "sent": c.sent, "dropped": c.dropped, **self.status}
            try:
                c.ws.write_message(json.dumps(msg))
            except tornado.websocket.WebSocketClosedError:
                pass

    def totals(self) -> dict:
        clients = [{"sent": c.sent, "dropped": c.dropped} for c in self.clients.values()] + self.closed_stats
        return {"frames_published": self.frames_published, "clients": len(clients),
                "frames_sent": sum(c["sent"] for c in clients),
                "frames_dropped": sum(c["dropped"] for c in clients)}  # fmt: skip


class FrameSocket(tornado.websocket.WebSocketHandler):
    def initialize(self, hub: Hub):
        self.hub = hub

    def check_origin(self, origin):  # pages are served by this same server on a local port
        return True

    def open(self):
        client = Client(self)
        self.hub.clients[self] = client
        if self.hub.scene_json is not None:
            self.write_message(self.hub.scene_json)
        if self.hub.last_frame_json is not None:
            client.offer(self.hub.last_frame_json)
        log.info("page connected (%d open)", len(self.hub.clients))

    def on_message(self, message):
        client = self.hub.clients.get(self)
        if client is None:
            return
        try:
            msg = json.loads(message)
        except ValueError:
            return
        if msg.get("type") == "ack":
            client.ack()
        elif msg.get("type") == "control" and self.hub.on_control is not None:
            self.hub.on_control(msg)

    def on_close(self):
        client = self.hub.clients.pop(self, None)
        if client is not None:
            self.hub.closed_stats.append({"sent": client.sent, "dropped": client.dropped})
            log.info("page closed: %d frames sent, %d dropped", client.sent, client.dropped)


class _NoCache(tornado.web.StaticFileHandler):
    def set_extra_headers(self, path):
        self.set_header("Cache-Control", "no-store")


def make_app(hub: Hub) -> tornado.web.Application:
    bundle = meshcat_bundle()
    return tornado.web.Application([
        (r"/", tornado.web.RedirectHandler, {"url": "/static/index.html"}),
        (r"/ws", FrameSocket, {"hub": hub}),
        (r"/static/(.*)", _NoCache, {"path": str(STATIC_DIR)}),
        (r"/meshcat/(main\.min\.js)", tornado.web.StaticFileHandler, {"path": str(bundle.parent)}),
    ])


class Player:
    """Replay clock: advances sim time at `speed` x wall time while playing; seek, pause, speed from
    the page. Publishes a frame when the time changes (and once per control message)."""

    def __init__(self, source, hub: Hub, speed: float = 1.0, start: float | None = None, paused=False):
        self.source, self.hub = source, hub
        self.speed = speed
        self.t = source.t0 if start is None else min(max(start, source.t0), source.t1)
        self.playing = not paused
        self._last_wall = time.monotonic()
        self._published_t: float | None = None

    def state(self) -> dict:
        return {"t": round(self.t, 4), "playing": self.playing, "speed": self.speed,
                "t0": self.source.t0, "t1": self.source.t1}  # fmt: skip

    def control(self, msg: dict) -> None:
        action = msg.get("action")
        if action == "play":
            if self.t >= self.source.t1:
                self.t = self.source.t0
            self.playing = True
        elif action == "pause":
            self.playing = False
        elif action == "seek":
            try:
                self.t = min(max(float(msg.get("t")), self.source.t0), self.source.t1)
            except (TypeError, ValueError):
                return
        elif action == "speed":
            try:
                s = float(msg.get("speed"))
            except (TypeError, ValueError):
                return
            if 0.01 <= s <= 100:
                self.speed = s
        self._published_t = None  # publish the (new) state now
        self.step()

    def step(self) -> None:
        now = time.monotonic()
        if self.playing:
            self.t = min(self.t + (now - self._last_wall) * self.speed, self.source.t1)
            if self.t >= self.source.t1:
                self.playing = False
        self._last_wall = now
        if self._published_t is not None and self._published_t == self.t:
            return
        frame = self.source.frame_at(self.t)
        frame["player"] = self.state()
        self._published_t = self.t
        self.hub.publish(frame)
