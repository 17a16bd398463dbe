"""`python -m services.viewer.animation LOG [OUT.gif]`: a short GIF of a run, no browser needed.

Two views drawn with matplotlib from the log's ground truth: the side (x-z, with the terrain's
profile under the robot) and the top (x-y, with the footstep plan). The robot is a stick figure of
its link frames (pinocchio forward kinematics), left limbs blue, right red; the COM a yellow dot,
each foot's contact force an arrow from its CoP. At most MAX_FRAMES frames: a long run plays
faster than real time (the title says how much).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from services.common import atlas_model as am

FPS = 10  # frames per second of the GIF
MAX_FRAMES = 120
FORCE_SCALE = 0.3 / 1000.0  # arrow length per newton [m/N]
PAGE_M = 2.0  # the side and top views show 1.5 PAGE_M of x, moving by half a page [m]


def _segments(model, data, frame_ids):
    """World positions of every link frame [m], in atlas_model.LINKS order."""
    return np.array([data.oMf[i].translation for i in frame_ids])


def write_animation(log: str | Path, out: str | Path, width_px: int = 560, height_px: int = 420) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pinocchio as pin
    from PIL import Image

    from services.common import lcm_util
    from services.viewer import scene as scene_mod
    from services.viewer.source import LogSource

    log, out = Path(log), Path(out)
    src = LogSource(log)
    spec = scene_mod.terrain_from_sim_log(log.parent / "sim.log") or ("flat", {})
    terrain = scene_mod.make_terrain(*spec)
    model, data = src.builder.model, src.builder.data
    names = [link.name for link in am.LINKS]
    fids = [model.getFrameId(n, pin.FrameType.BODY) for n in names]
    index = {n: i for i, n in enumerate(names)}
    bones = [(index[j.parent], index[j.child]) for j in am.JOINTS]
    side = [1 if j.child.startswith("l_") else (2 if j.child.startswith("r_") else 0) for j in am.JOINTS]
    colours = ("0.35", "tab:blue", "tab:red")
    duration = src.t1 - src.t0
    n = int(min(MAX_FRAMES, max(2, duration * FPS)))
    times = np.linspace(src.t0, src.t1, n)
    speed = duration / max(n / FPS, 1e-9)

    fig, (ax_side, ax_top) = plt.subplots(2, 1, figsize=(width_px / 80, height_px / 80), dpi=80,
                                          gridspec_kw={"height_ratios": [3, 2]})  # fmt: skip
    fig.subplots_adjust(left=0.08, right=0.98, top=0.92, bottom=0.07, hspace=0.25)
    side_lines = [ax_side.plot([], [], color=colours[s], lw=2.5, solid_capstyle="round")[0] for s in side]
    top_lines = [ax_top.plot([], [], color=colours[s], lw=2)[0] for s in side]
    ground, = ax_side.plot([], [], color="saddlebrown", lw=1.5)
    com_side, = ax_side.plot([], [], "o", color="gold", mec="k", ms=6)
    com_top, = ax_top.plot([], [], "o", color="gold", mec="k", ms=6)
    arrows = [ax_side.annotate("", (0, 0), (0, 0), arrowprops={"arrowstyle": "->", "color": "m", "lw": 1.5})
              for _ in range(2)]  # fmt: skip
    steps_top, = ax_top.plot([], [], "s", mfc="none", color="tab:blue", ms=7)
    title = fig.suptitle("", fontsize=10)
    ax_side.set_ylabel("z [m]")
    ax_top.set_ylabel("y [m]")
    ax_top.set_xlabel("x [m]")
    for ax in (ax_side, ax_top):
        ax.grid(alpha=0.3)
        ax.set_aspect("equal", adjustable="box")
    # The view moves in pages (PAGE_M wide, overlapping) rather than every frame, so each page's
    # axes, ticks and terrain are drawn once and a frame redraws only the moving artists (blitting).
    moving = side_lines + top_lines + [com_side, com_top, steps_top] + arrows
    for a in moving:
        a.set_animated(True)
    title.set_animated(True)
    backgrounds: dict[int, object] = {}
    x_first = src.frame_at(src.t0)["robot"][scene_mod.PELVIS_INDEX][9] - 0.5 * PAGE_M
    palette = None
    images = []
    for t in times:
        f = src.frame_at(t)
        i_gt = max(0, int(np.searchsorted(src.gt_t, t * 1e6, "right")) - 1)
        gt = src.dec.decode(lcm_util.GROUND_TRUTH, src.gt[i_gt][1])
        pin.framesForwardKinematics(model, data, np.asarray(gt.state.q, dtype=float))
        P = _segments(model, data, fids)
        cx, cz = float(P[index["pelvis"], 0]), float(P[index["pelvis"], 2])
        page = int(np.floor((cx - x_first - 0.25 * PAGE_M) / (0.5 * PAGE_M)))
        key = (page, int(np.floor(cz / 0.5)))
        if key not in backgrounds:
            x0 = x_first + 0.5 * PAGE_M * page
            xs = np.linspace(x0, x0 + 1.5 * PAGE_M, 200)
            ground.set_data(xs, np.nan_to_num(terrain.height_at(xs, np.zeros_like(xs)), nan=0.0))
            z_mid = 0.5 * key[1] + 0.25
            for ax in (ax_side, ax_top):
                ax.set_xlim(x0, x0 + 1.5 * PAGE_M)
            ax_side.set_ylim(z_mid - 1.2, z_mid + 0.9)
            ax_top.set_ylim(-0.7, 0.7)
            fig.canvas.draw()
            backgrounds[key] = fig.canvas.copy_from_bbox(fig.bbox)
        fig.canvas.restore_region(backgrounds[key])
        for line_s, line_t, (a, b) in zip(side_lines, top_lines, bones, strict=True):
            line_s.set_data([P[a, 0], P[b, 0]], [P[a, 2], P[b, 2]])
            line_t.set_data([P[a, 0], P[b, 0]], [P[a, 1], P[b, 1]])
        com_side.set_data([f["com"][0]], [f["com"][2]])
        com_top.set_data([f["com"][0]], [f["com"][1]])
        for k, arrow in enumerate(arrows):
            foot = f["feet"][k]
            arrow.set_visible(foot is not None)
            if foot is not None:
                c, F = foot["cop"], foot["force"]
                arrow.xy = (c[0] + F[0] * FORCE_SCALE, c[2] + F[2] * FORCE_SCALE)
                arrow.set_position((c[0], c[2]))
        steps_top.set_data([s[1] for s in f["footsteps"]], [s[2] for s in f["footsteps"]])
        fell = "   FELL" if f["fell"] else ""
        title.set_text(f"{log.parent.name}   t = {f['t']:.2f} s   ({speed:.1f}x){fell}")
        for a in side_lines + [com_side] + arrows:
            ax_side.draw_artist(a)
        for a in top_lines + [com_top, steps_top]:
            ax_top.draw_artist(a)
        fig.draw_artist(title)
        img = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3])
        if palette is None:  # one palette for the whole GIF (fast, and no flicker between frames)
            palette = img.quantize(colors=32, method=Image.Quantize.MEDIANCUT)
        images.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
    plt.close(fig)
    images[0].save(out, save_all=True, append_images=images[1:], duration=int(1000 / FPS), loop=0,
                   optimize=True)  # fmt: skip
    return out


def main(argv=None) -> int:
    import argparse

    from services.viewer.scene import SceneError

    ap = argparse.ArgumentParser(prog="python -m services.viewer.animation", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("log", type=Path)
    ap.add_argument("out", type=Path, nargs="?", default=None, help="default: walk.gif beside the log")
    args = ap.parse_args(argv)
    if not args.log.is_file():
        print(f"animation: {args.log}: no such log file", file=sys.stderr)
        return 2
    try:
        out = write_animation(args.log, args.out or args.log.parent / "walk.gif")
    except SceneError as e:
        print(f"animation: {e}", file=sys.stderr)
        return 2
    print(f"animation: {out} ({out.stat().st_size / 1024:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
