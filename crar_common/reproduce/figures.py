"""Stage 3 of a reproduction: the paper's Figures 4, 6, 7 and 8 from saved runs and evaluations."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from crar_common.env.nav_env import NavEnv
from crar_common.evaluation import make_policy, run_episode
from crar_common.render import draw_scene
from crar_common.reproduce.evaluate import ORCA, figure_policy  # noqa: E402
from crar_common.reproduce.profiles import PAPER_MODELS, Profile  # noqa: E402
from crar_common.reproduce.train import run_dir, shown_seed, validations  # noqa: E402
from crar_common.risk_map import render_risk_map
from crar_common.scenes import episode_seed, load_scene

LABELS = {"crar": "CRAR", "td3": "TD3", "ddpg": "DDPG", "sesn": "SESN*", "o-td3": "O-TD3*", "crar-rc": "CRAR-RC",
          "crar-rs": "CRAR-RS", "crar-sc": "CRAR-SC", "crar-d": "CRAR-D", ORCA: "ORCA"}
COLORS = {"crar": "#d62728", "td3": "#1f77b4", "ddpg": "#2ca02c", "sesn": "#9467bd", "o-td3": "#8c564b",
          "crar-rc": "#e377c2", "crar-rs": "#bcbd22", "crar-sc": "#17becf", "crar-d": "#ff7f0e", ORCA: "#7f7f7f"}


def _save(fig, dest: Path) -> Path:
    fig.tight_layout()
    dest.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(dest)
    plt.close(fig)
    return dest


def training_returns(out: Path, method: str, seed: int) -> np.ndarray:
    """Return of every training episode of a run, in episode order (a resumed run's repeats dropped)."""
    by_ep: dict[int, float] = {}
    for line in (run_dir(out, method, seed) / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        if "episode" in r and "return" in r:
            by_ep[r["episode"]] = r["return"]
    return np.array([by_ep[e] for e in sorted(by_ep)])


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    k = max(1, min(k, len(x)))
    return np.convolve(x, np.ones(k) / k, mode="valid")


def figure6(out: Path, profile: Profile, dest: Path, window: int = 20) -> Path:
    """Training reward per episode (moving mean over `window`), mean over seeds, min-max shaded."""
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for m in profile.methods:
        if m.startswith("crar-"):
            continue  # Fig. 6 compares the methods of Table III; ablations are in Table IV
        curves = [_smooth(training_returns(out, m, s), window) for s in profile.seeds[m]]
        n = min(len(c) for c in curves)
        arr = np.stack([c[:n] for c in curves])
        x = np.arange(n) + min(window, profile.episodes)
        mean = arr.mean(0)
        ax.plot(x, mean, color=COLORS[m], lw=1.4, label=f"{LABELS[m]} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        if len(curves) > 1:
            ax.fill_between(x, arr.min(0), arr.max(0), color=COLORS[m], alpha=0.18, lw=0)
    ax.set(xlabel="episode", ylabel=f"training reward ({window}-episode mean)",
           title="Fig. 6: training reward per episode (band: min-max over seeds)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, dest)


def figure7(out: Path, profile: Profile, dest: Path, models: Path = PAPER_MODELS) -> Path:
    """Trajectories of every method (seed 0 run) and ORCA in one episode of a 10-pedestrian scene."""

    scene = load_scene(profile.trajectory_scene)
    seed = episode_seed(profile.eval_seed, profile.trajectory_index)
    runs = [(ORCA, ORCA)] + [(m, figure_policy(out, profile, m, shown_seed(out, profile, m), models)) for m in profile.methods]
    sx, sy = scene.size
    fig, ax = plt.subplots(figsize=(8, 8 * sy / sx * 0.85 + 0.8), dpi=110)
    spec = None
    for m, ref in runs:
        pol = make_policy(ref)
        env = NavEnv(scene, getattr(pol, "env_config", None))
        metrics, extra = run_episode(env, pol, seed, profile.trajectory_index)
        env.close()
        spec, path = extra["spec"], extra["path"]
        ax.plot(path[:, 0], path[:, 1], "-", color=COLORS[m], lw=1.3,
                label=f"{LABELS[m]}: {metrics.outcome} ({metrics.time_s:.1f} s)")
        ax.plot(path[-1, 0], path[-1, 1], "x" if metrics.outcome == "collision" else ".", color=COLORS[m], ms=8)
    draw_scene(ax, scene, spec, None)
    ax.set_title(f"Fig. 7: trajectories in {scene.name} ({len(scene.pedestrians)} pedestrians), test seed "
                 f"{profile.eval_seed} episode {profile.trajectory_index}", fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=3, framealpha=0.85)
    return _save(fig, dest)


def figure8(results: dict[tuple[str, str], dict], profile: Profile, dest: Path, scene: str = "test2") -> Path:
    """Box plots of path curvature and safety distance (min clearance) over successful test episodes,
    all seeds of a method pooled."""
    names = [ORCA] + [m for m in profile.methods if not m.startswith("crar-")] + \
            [m for m in profile.methods if m.startswith("crar-")]
    curv, safe, labels = [], [], []
    for m in names:
        seeds = [None] if m == ORCA else profile.seeds[m]
        eps = []
        for s in seeds:
            label = ORCA if s is None else f"{m}-s{s}"
            eps += [e for e in results[(label, scene)]["episodes"] if e["outcome"] == "success"]
        curv.append([e["curvature"] for e in eps if e["curvature"] == e["curvature"]])
        safe.append([e["min_clearance"] for e in eps])
        labels.append(f"{LABELS[m]}\n(n={len(eps)})")
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.4), dpi=110)
    for ax, data, ttl, yl in ((a1, curv, "(a) path curvature", "mean Menger curvature [1/m]"),
                              (a2, safe, "(b) safety distance", "minimum clearance [m]")):
        keep = [i for i, d in enumerate(data) if d]
        ax.boxplot([data[i] for i in keep], showfliers=True, flierprops={"ms": 3})
        ax.set_xticks(range(1, len(keep) + 1), [labels[i] for i in keep], fontsize=7)
        ax.set(title=ttl, ylabel=yl)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"Fig. 8: successful episodes on {scene}, test seed {profile.eval_seed} (* = approximation)",
                 fontsize=10)
    return _save(fig, dest)


def figure4(out: Path, profile: Profile, dest: Path, models: Path = PAPER_MODELS) -> Path:
    """Risk heatmap with the corrected path, driven by the seed-0 CRAR policy in test env 2."""

    policy = figure_policy(out, profile, "crar", shown_seed(out, profile, "crar"), models)
    return render_risk_map(dest, "test2", profile.eval_seed, 0, 40, policy)


def figure_walltime(out: Path, profile: Profile, dest: Path, methods: tuple[str, ...] = ("crar", "td3")) -> Path:
    """Test env 1 success rate against training wall time: each run's validation results (10
    episodes of test env 1, validation seeds 1000+, never the test seeds) at the wall time the run
    had trained when it was validated (`wall_s`, kept across resumes)."""

    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    for m in methods:
        if m not in profile.seeds:
            continue
        for i, s in enumerate(profile.seeds[m]):
            v = validations(out, m, s)
            if not v:
                continue
            t = np.array([r["wall_s"] for r in v]) / 60.0
            sr = np.array([r["SR"] for r in v])
            ax.plot(t, sr, marker="o", ms=2.5, lw=1.1, color=COLORS[m], alpha=0.85,
                    ls=("-", "--", ":")[i % 3], label=f"{LABELS[m]} seed {s}")
    ax.set(xlabel="training wall time [min] (one torch thread, two runs side by side)",
           ylabel="test env 1 SR (validation, 10 episodes)", ylim=(-0.03, 1.03),
           title="Success rate on test env 1 against training wall time")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)
    return _save(fig, dest)
