"""One episode as an animated GIF (`crar video`): the top view of `render.py`, frame by frame,
with the live pedestrians and moving obstacles, the robot and its path so far.

Written with Pillow (matplotlib's own image dependency), so no video package is needed; a GIF
plays in a browser, a README and a chat. MP4 is not offered: it would need ffmpeg.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402
from PIL import Image  # noqa: E402

from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.evaluation import eval_reset  # noqa: E402
from crar_common.geometry import box_corners  # noqa: E402
from crar_common.render import add_legend, draw_scene  # noqa: E402


def _frame(fig, ax, env: NavEnv, path: list, yaw: float, t: float, title: str) -> Image.Image:
    ax.clear()
    draw_scene(ax, env.scene, env.episode, np.asarray(path), ped_positions=env.world.ped_pos, moving_at_start=False)
    boxes, circles, _, _ = env.world.dynamic_primitives()
    for b in boxes:  # sudden / moving obstacles where they are now
        ax.add_patch(Polygon(box_corners(*b), closed=True, fc="#d62728", ec="k", lw=0.3))
    for cx, cy, r in circles[: len(circles) - len(env.world.ped_pos)]:
        ax.add_patch(Circle((cx, cy), r, fc="#d62728", ec="k", lw=0.3))
    x, y = path[-1]
    rr = env.cfg.robot.radius
    ax.add_patch(Circle((x, y), rr, fc="#ff7f0e", ec="k", lw=0.6))
    ax.plot([x, x + 2.5 * rr * math.cos(yaw)], [y, y + 2.5 * rr * math.sin(yaw)], "-", color="k", lw=1.2)
    add_legend(ax, env.scene, live=True)
    ax.set_title(f"{title}   t = {t:5.1f} s", fontsize=9)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return Image.fromarray(rgba[..., :3]).convert("P", palette=Image.Palette.ADAPTIVE, colors=128)


def render_episode_gif(out: str | Path, scene: str, policy, seed: int = 0, index: int = 0, every: int = 3,
                       fps: float = 10.0, config=None, max_frames: int = 600) -> tuple[Path, str, int]:
    """Drive ``policy`` through episode ``index`` of evaluation seed ``seed`` on ``scene`` and write a
    frame every ``every`` control steps. Returns (path, outcome, frames)."""
    env = NavEnv(scene, config)
    try:
        obs, info = env.reset(**eval_reset(seed, index))
        policy.reset(env)
        path = [info["pose"][:2]]
        dt = env.cfg.robot.dt
        sx, sy = env.scene.size
        fig, ax = plt.subplots(figsize=(8.4, 6 * sy / sx * 0.9 + 0.6), dpi=72)
        fig.subplots_adjust(left=0.07, right=0.7, bottom=0.07, top=0.93)
        title = f"{env.scene.name} seed {seed} ep {index}: {getattr(policy, 'name', 'policy')}"
        frames = [_frame(fig, ax, env, path, info["pose"][2], 0.0, title)]
        step = 0
        while True:
            obs, _, term, trunc, info = env.step(policy.act(obs, info))
            step += 1
            path.append(info["pose"][:2])
            if term or trunc or step % every == 0:
                end = f" -> {info['event']}" if term or trunc else ""
                frames.append(_frame(fig, ax, env, path, info["pose"][2], step * dt, title + end))
            if term or trunc or len(frames) >= max_frames:
                break
        plt.close(fig)
    finally:
        env.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ms = int(round(1000.0 / fps))
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=[ms] * (len(frames) - 1) + [2000],
                   loop=0, optimize=True)
    return out, str(info.get("event", "")), len(frames)
