"""Fig. 4 of the paper: local top view beside the risk-score heatmap and the corrected path."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Wedge  # noqa: E402

from crar_common.env.nav_env import NavEnv  # noqa: E402
from crar_common.evaluation import eval_reset, make_policy
from crar_common.render import draw_scene  # noqa: E402
from crar_common.risk import RiskConfig, compute_real_risk_norm, compute_score_grid, min_score_path  # noqa: E402
from crar_common.risk.correction import corrected_action  # noqa: E402


def _drive(env: NavEnv, pol, seed: int, index: int, steps: int | None, cfg: RiskConfig):
    """Reset to the episode and drive ``steps`` steps; ``steps=None``: up to the first step whose
    real risk' reaches [k_risk] (the correction would fire: something is near), else the riskiest
    step of the episode. Returns (steps driven, the last info)."""
    obs, info = env.reset(**eval_reset(seed, index))
    pol.reset(env)
    if steps is None:  # a first pass finds the step, a second drives there (the episode is seeded)
        risks = [compute_real_risk_norm(info["scan"], cfg)]
        while risks[-1] < cfg.k_risk:
            obs, _, term, trunc, info = env.step(pol.act(obs, info))
            risks.append(compute_real_risk_norm(info["scan"], cfg))
            if term or trunc:
                break
        target = len(risks) - 1 if risks[-1] >= cfg.k_risk else int(np.argmax(risks[:-1] or [0]))
        return _drive(env, pol, seed, index, target, cfg)
    for k in range(steps):
        obs, _, term, trunc, info = env.step(pol.act(obs, info))
        if term or trunc:
            return k + 1, info
    return steps, info


def render_risk_map(out: str | Path, scene: str = "test2", seed: int = 0, index: int = 0, step: int | None = None,
                    policy: str = "goal", cfg: RiskConfig | None = None) -> Path:
    """Draw the robot's state after ``step`` steps of ``policy`` (None: the first step where
    something is near, see ``_drive``)."""

    cfg = cfg or RiskConfig()
    pol = make_policy(policy)
    env = NavEnv(scene, getattr(pol, "env_config", None))  # a checkpoint's own env config, as `crar eval`
    step, info = _drive(env, pol, seed, index, step, cfg)
    x, y, yaw = info["pose"]
    scan = info["scan"]
    score = compute_score_grid(scan, info["goal_bearing"], cfg)  # eq. (8)-(10)
    cols, total = min_score_path(score, cfg.max_jump, cfg.j_r, cfg.tie_tol)  # eq. (11)-(12)
    v_star, w_star = corrected_action(cols, info["velocity"][0], info["velocity"][1], cfg)  # eq. (15)-(19)
    ring = cfg.l_max / cfg.layer
    width = 360.0 / cfg.part

    fig = plt.figure(figsize=(11, 5.6), dpi=110)
    ax = fig.add_subplot(1, 2, 1)
    draw_scene(ax, env.scene, env.episode, None, ped_positions=env.world.ped_pos)
    for b in env.world.dynamic_primitives()[0]:
        ax.add_patch(plt.Rectangle((b[0] - b[2], b[1] - b[3]), 2 * b[2], 2 * b[3], fc="#d62728", alpha=0.6))
    ang = yaw + np.arange(len(scan)) * (2 * math.pi / len(scan))
    hit = scan < cfg.l_max - 1e-3
    ax.plot(x + scan[hit] * np.cos(ang[hit]), y + scan[hit] * np.sin(ang[hit]), ".", ms=2.5, color="#17becf",
            label="LiDAR hits")
    for i, j in enumerate(cols):  # selected cells, world frame; column j is 18 j deg clockwise of heading
        th = math.degrees(yaw) - j * width
        ax.add_patch(Wedge((x, y), (i + 1) * ring, th - width / 2, th + width / 2, width=ring, fc="yellow",
                           ec="k", alpha=0.6))
    ax.add_patch(plt.Circle((x, y), cfg.l_max, fill=False, ls="--", lw=0.6))
    ax.arrow(x, y, 0.8 * math.cos(yaw), 0.8 * math.sin(yaw), width=0.05, color="k")
    ax.plot([x], [y], "o", color="k", ms=5, label="robot (arrow: heading)")
    ax.set_xlim(x - 4.5, x + 4.5)
    ax.set_ylim(y - 4.5, y + 4.5)
    ax.legend(loc="upper right", fontsize=6.5, framealpha=0.85)
    ax.set_title(f"(a) world frame (x, y in m), step {step}: LiDAR hits (cyan),\n"
                 "selected cells (yellow), start (green), goal (purple)", fontsize=9)

    axp = fig.add_subplot(1, 2, 2, projection="polar")
    axp.set_theta_zero_location("N")  # heading up
    axp.set_theta_direction(-1)  # columns are numbered clockwise (eq. 15)
    th_edges = np.radians(np.arange(cfg.part + 1) * width - width / 2)
    r_edges = np.arange(cfg.layer + 1) * ring
    mesh = axp.pcolormesh(th_edges, r_edges, score, cmap="Greys", shading="flat")
    for i, j in enumerate(cols):
        axp.bar(math.radians(j * width), ring, width=math.radians(width), bottom=i * ring, color="yellow",
                edgecolor="k", alpha=0.7)
    axp.set_xticks(np.radians(np.arange(cfg.part) * width))
    axp.set_xticklabels([str(j) for j in range(cfg.part)], fontsize=7)
    axp.set_yticklabels([])
    fig.colorbar(mesh, ax=axp, fraction=0.04, label="score(i, j): darker = riskier")
    axp.set_title(f"(b) robot frame, heading up (rings {ring:.2f} m): scores, path columns "
                  f"{list(map(int, cols))}\nrisk' = {compute_real_risk_norm(scan, cfg):.2f}, "
                  f"a* = (v* {v_star:.2f} m/s, omega* {w_star:.2f} rad/s)", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    env.close()
    return out
