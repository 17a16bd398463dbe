"""The browser viewer: scene and frame maths, log indexing, bad input, the server's flow control,
live frames from LCM, replay controls, and (with Chromium) a screenshot that shows the robot."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from services.common import atlas_model as am
from services.common import lcm_util
from services.common.walking_plan import quat_to_matrix
from services.tools import lcmlog, synthlog
from services.viewer import scene, server

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def synth_log(tmp_path) -> Path:
    path = tmp_path / "run" / "lcm.log"
    path.parent.mkdir()
    lcmlog.write_events(path, synthlog.lockstep_events(300, sway_m=0.02))
    (path.parent / "sim.log").write_text(
        "[sim] INFO terrain stairs {'height': 0.15, 'run': 0.4, 'count': 3}, lockstep, noise on, seed 1\n")
    return path


def _viewer(*args, timeout=30.0, url_file=None):
    """Start the viewer; (process, page URL) once it serves."""
    cmd = [sys.executable, "-m", "services.viewer", *args]
    if url_file is not None:
        cmd += ["--url-file", str(url_file)]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if url_file is None:
        return p, None
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if url_file.exists() and url_file.read_text().strip():
            return p, url_file.read_text().strip()
        if p.poll() is not None:
            raise AssertionError(f"viewer exited {p.returncode}: {p.stderr.read()}")
        time.sleep(0.05)
    p.kill()
    raise AssertionError("viewer not serving")


def _stop(p):
    p.terminate()
    try:
        out, err = p.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return out, err


# ---- scene and frame maths ---------------------------------------------------------------------


def test_robot_description_has_every_drawn_link_and_the_pelvis():
    desc = scene.robot_description()
    assert [d["name"] for d in desc] == [link.name for link in am.LINKS if link.shapes]
    assert desc[scene.PELVIS_INDEX]["name"] == "pelvis"
    assert all(len(s["pose"]) == 16 for d in desc for s in d["shapes"])


def test_cop_from_the_wrench_about_the_sole_centre():
    fz = 900.0
    cop, force = scene.cop_and_force([1.0, 0.2, 0.0], [0, 0, 0, 1], [0, 0, fz, 0.01 * fz, -0.03 * fz, 0])
    np.testing.assert_allclose(cop, [1.03, 0.21, 0.0], atol=1e-4)  # x = -ty/fz, y = tx/fz
    assert force == [0.0, 0.0, fz]
    assert scene.cop_and_force([0, 0, 0], [0, 0, 0, 1], [0, 0, 5.0, 0, 0, 0]) is None  # no contact
    # a sole pitched by 0.3 rad: the CoP stays on the sole plane
    q = [0.0, np.sin(0.15), 0.0, np.cos(0.15)]
    n = quat_to_matrix(q)[:, 2]
    f = 800.0 * n
    d_true = 0.05 * quat_to_matrix(q)[:, 0]
    tau = np.cross(d_true, f)  # a pure force at d_true, moment about the sole centre
    cop, _ = scene.cop_and_force([0, 0, 0], q, list(f) + list(tau))
    np.testing.assert_allclose(cop, d_true, atol=1e-4)


def test_terrain_line_of_the_sim_log(tmp_path):
    log = tmp_path / "sim.log"
    log.write_text("[sim] INFO receiving only ATLAS_COMMAND\n"
                   "[sim] INFO terrain slope {'angle': 0.1}, realtime, noise on, seed 1\n")
    assert scene.terrain_from_sim_log(log) == ("slope", {"angle": 0.1})
    log.write_text("nothing here\n")
    assert scene.terrain_from_sim_log(log) is None
    assert scene.terrain_from_sim_log(tmp_path / "absent.log") is None


def test_log_source_frames_follow_the_ground_truth(synth_log):
    from services.viewer.source import LogSource

    src = LogSource(synth_log)
    assert src.t0 == 0.0 and src.t1 == pytest.approx(0.299)
    f = src.frame_at(0.1234)
    assert f["t"] == pytest.approx(0.123)
    gt = synthlog.ground_truth_msg(123, sway_m=0.02)
    np.testing.assert_allclose(f["robot"][scene.PELVIS_INDEX][9:12], gt.state.q[0:3], atol=1e-4)
    assert len(f["robot"]) == len(scene.ROBOT_LINKS)
    assert f["feet"][0]["cop"][0] == pytest.approx(0.02, abs=1e-4)  # synthlog's CoP: x +0.02
    assert f["com_desired"] is not None  # CONTROLLER_STATUS is in the log
    assert src.frame_at(99.0)["t"] == pytest.approx(0.299)  # clamped to the log


def test_adjusted_footholds_only_where_the_plan_moves_a_step():
    from atlas_lcm import footstep_plan_t, footstep_t, walking_phase_t, walking_plan_t

    fp = footstep_plan_t()
    fp.plan_id = 3
    for i, x in enumerate((0.3, 0.6)):
        s = footstep_t()
        s.foot, s.p_world_sole, s.yaw = i % 2, [x, 0.1 - 0.2 * (i % 2), 0.0], 0.0
        fp.steps.append(s)
    fp.num_steps = 2
    plan = walking_plan_t()
    plan.plan_id = 3
    for i, x in enumerate((0.3, 0.65)):  # step 0 as planned, step 1 moved 5 cm
        ph = walking_phase_t()
        ph.swing_foot, ph.step_index = i % 2, i
        ph.p_world_foot_end = [[x, 0.1, 0.0], [x, -0.1, 0.0]]
        ph.quat_world_foot_end = [[0, 0, 0, 1], [0, 0, 0, 1]]
        plan.phases.append(ph)
    adj = scene.adjusted_footholds(plan, fp)
    assert len(adj) == 1 and adj[0][:4] == [1, 0.65, -0.1, 0.0]


# ---- flow control ------------------------------------------------------------------------------


class _FakeSocket:
    def __init__(self):
        self.sent = []

    def write_message(self, m):
        self.sent.append(m)


def test_a_client_that_does_not_acknowledge_gets_no_more_than_two_frames_and_drops_are_counted():
    ws = _FakeSocket()
    c = server.Client(ws)
    for i in range(10):
        c.offer(f"frame {i}")
    assert ws.sent == ["frame 0", "frame 1"]
    assert c.dropped == 7 and c.pending == "frame 9"
    c.ack()
    assert ws.sent[-1] == "frame 9" and c.pending is None
    c.ack()
    c.ack()
    c.offer("frame 10")
    assert ws.sent[-1] == "frame 10" and c.sent == 4 and c.dropped == 7


# ---- bad input ---------------------------------------------------------------------------------


def _run_viewer_error(*args) -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "services.viewer", *args], cwd=REPO, capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    return p.returncode, p.stderr.strip()


def test_a_file_that_is_not_an_lcm_log_is_one_clear_line(tmp_path):
    bad = tmp_path / "notes.txt"
    bad.write_text("this is not a log\n" * 10)
    code, err = _run_viewer_error("--log", str(bad), "--port", "0")
    assert code == 2
    assert len(err.splitlines()) == 1 and "not an LCM log" in err and str(bad) in err


def test_a_log_without_ground_truth_is_one_clear_line(tmp_path):
    path = tmp_path / "lcm.log"
    status = [synthlog.controller_status_msg(i, 100).encode() for i in range(5)]
    lcmlog.write_events(path, [(1000 * i, lcm_util.CONTROLLER_STATUS, d) for i, d in enumerate(status)])
    code, err = _run_viewer_error("--log", str(path), "--port", "0")
    assert code == 2
    assert len(err.splitlines()) == 1 and "no ATLAS_GROUND_TRUTH" in err


def test_a_port_in_use_is_named(synth_log):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, err = _run_viewer_error("--log", str(synth_log), "--port", str(port))
    assert code == 2
    assert f"port {port}" in err and "in use" in err and len(err.splitlines()) == 1


# ---- the server end to end ---------------------------------------------------------------------


async def _read(conn, want: str, timeout=20.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        raw = await asyncio.wait_for(conn.read_message(), timeout)
        assert raw is not None, "connection closed"
        msg = json.loads(raw)
        if msg["type"] == want:
            return msg
    raise AssertionError(f"no {want} message")


def test_replay_serves_the_scene_and_answers_seek_and_play(synth_log, tmp_path):
    import tornado.websocket

    p, url = _viewer("--log", str(synth_log), "--port", "0", "--paused", "--start", "0.05",
                     url_file=tmp_path / "url")  # fmt: skip

    async def talk():
        conn = await tornado.websocket.websocket_connect(url.replace("http", "ws") + "ws")
        sc = await _read(conn, "scene")
        assert sc["mode"] == "replay" and sc["terrain"]["name"] == "stairs"  # from the sim.log beside it
        assert sc["t_range"] == [0.0, pytest.approx(0.299)]
        f = await _read(conn, "frame")
        assert f["t"] == pytest.approx(0.05) and f["player"]["playing"] is False
        await conn.write_message(json.dumps({"type": "ack"}))
        await conn.write_message(json.dumps({"type": "control", "action": "seek", "t": 0.2}))
        f = await _read(conn, "frame")
        assert f["t"] == pytest.approx(0.2)
        await conn.write_message(json.dumps({"type": "ack"}))
        await conn.write_message(json.dumps({"type": "control", "action": "speed", "speed": 0.5}))
        await conn.write_message(json.dumps({"type": "control", "action": "play"}))
        ts = []
        while len(ts) < 3:
            f = await _read(conn, "frame")
            await conn.write_message(json.dumps({"type": "ack"}))
            ts.append(f["t"])
        assert ts == sorted(ts) and f["player"]["speed"] == 0.5
        conn.close()

    try:
        asyncio.run(talk())
        page = __import__("urllib.request").request.urlopen(url, timeout=10).read().decode()
        assert "viewer.js" in page
    finally:
        _stop(p)


def test_live_frames_from_lcm_and_a_stalled_page_only_loses_frames(tmp_path):
    """The viewer listens on its own LCM URL; the test publishes ground truth. A page that never
    acknowledges gets two frames and a growing drop count; one that does keeps getting frames."""
    import lcm
    import tornado.websocket

    url_lcm = lcm_util.unique_test_url()
    p, url = _viewer("--lcm-url", url_lcm, "--port", "0", url_file=tmp_path / "url")
    lc = lcm.LCM(url_lcm)

    async def talk():
        ws = url.replace("http", "ws") + "ws"
        good = await tornado.websocket.websocket_connect(ws)
        stalled = await tornado.websocket.websocket_connect(ws)
        await _read(good, "scene")
        await _read(stalled, "scene")
        got, tick = [], 0
        stats = None
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and (len(got) < 20 or stats is None or stats["dropped"] == 0):
            for _ in range(20):  # 20 ms of sim time per batch
                lc.publish(lcm_util.GROUND_TRUTH, synthlog.ground_truth_msg(tick).encode())
                tick += 1
            await asyncio.sleep(0.01)
            while True:  # what the good page has been sent so far
                try:
                    raw = await asyncio.wait_for(good.read_message(), 0.01)
                except TimeoutError:
                    break
                msg = json.loads(raw)
                if msg["type"] == "frame":
                    got.append(msg["t"])
                    await good.write_message(json.dumps({"type": "ack"}))
            # the stalled page reads (so the socket never blocks) but never acknowledges
            while True:
                try:
                    raw = await asyncio.wait_for(stalled.read_message(), 0.01)
                except TimeoutError:
                    break
                msg = json.loads(raw)
                if msg["type"] == "stats":
                    stats = msg
                elif msg["type"] == "frame":
                    stalled_frames.append(msg["t"])
        return got, stats

    stalled_frames: list = []
    try:
        got, stats = asyncio.run(talk())
    finally:
        out, _ = _stop(p)
    assert len(got) >= 20 and got == sorted(got)
    assert all(b - a >= 0.02 - 1e-9 for a, b in zip(got, got[1:], strict=False))  # at most one per period
    assert len(stalled_frames) == server.MAX_IN_FLIGHT
    assert stats is not None and stats["dropped"] > 0
    assert "frames_dropped" in out


# ---- screenshot (headless Chromium) -------------------------------------------------------------


def test_snapshot_shows_the_robot_at_the_pelvis(synth_log, tmp_path):
    from services.viewer import snapshot

    if snapshot.find_chromium() is None:
        pytest.skip("no Chromium on this machine (Debian package 'chromium'): the screenshot is not tested")
    from PIL import Image

    out = tmp_path / "shot.png"
    info = snapshot.snapshot(synth_log, 0.15, out, width=640, height=400, timeout_s=60)
    assert info["t"] == pytest.approx(0.15)
    img = np.asarray(Image.open(out).convert("RGB"), dtype=float)
    x, y = (int(round(v)) for v in info["pelvis_px"])
    assert 0 <= x < 640 and 0 <= y < 400, info
    patch = img[max(0, y - 3):y + 4, max(0, x - 3):x + 4].reshape(-1, 3)

    def chroma(rgb):
        rgb = np.asarray(rgb, dtype=float)
        return rgb / max(rgb.sum(), 1e-9)

    # lit by white lights, a drawn link keeps its colour's proportions; the terrain's are other
    robot = [chroma(link.colour[:3]) for link in am.LINKS if link.shapes]
    terrain = chroma([0xC9, 0xB3, 0x8F])
    bright = patch[patch.sum(axis=1) > 15]
    robot_like = [np.min([np.abs(chroma(px) - c).sum() for c in robot]) < 0.04 for px in bright]
    terrain_like = [np.abs(chroma(px) - terrain).sum() < 0.04 for px in bright]
    assert sum(robot_like) >= len(patch) // 2, (patch, info)
    assert not any(terrain_like)


# ---- the run's animation -----------------------------------------------------------------------


def test_animation_of_a_log_is_a_small_gif_of_the_run(synth_log, tmp_path):
    from PIL import Image

    from services.viewer.animation import write_animation

    out = write_animation(synth_log, tmp_path / "walk.gif")
    im = Image.open(out)
    assert im.format == "GIF" and im.n_frames >= 2
    assert out.stat().st_size < 500_000
    first = np.asarray(im.convert("RGB"))[40:].copy()  # below the title (its time changes anyway)
    im.seek(im.n_frames - 1)
    assert not np.array_equal(first, np.asarray(im.convert("RGB"))[40:])  # the robot sways 2 cm
