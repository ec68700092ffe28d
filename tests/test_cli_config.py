"""One source of truth for settings: CLI defaults come from the config dataclasses."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import typer.main

from crar_common.run_config import DEFAULT_PROFILE, VARIANTS, TrainConfig, build_config
from services.api.settings import APISettings
from services.cli import app, train_cmd
from services.cluster import redis_to_start
from services.settings import CommonSettings, SettingsBase
from tests.redis_server import free_port

# torch, matplotlib, pybullet and redis are imported inside the tests that use them: collecting this
# file stays cheap, and a subprocess test checks that the CLI itself starts without torch


def _default(param):
    d = param.default
    return getattr(d, "default", d)


def test_train_options_default_to_the_train_config():
    t = TrainConfig()
    params = inspect.signature(train_cmd).parameters
    checked = 0
    for name, p in params.items():
        if hasattr(t, name):
            # either the config's value, or None meaning "the config's value"
            assert _default(p) in (getattr(t, name), None), name
            checked += 1
    assert checked >= 7  # scene, episodes, seed, utd, eval_every, checkpoint_every, torch_threads
    assert _default(params["variant"]) in (None, *VARIANTS)  # None: the settings tree's (crar)


def test_every_process_shares_one_settings_base():
    assert issubclass(APISettings, SettingsBase) and issubclass(CommonSettings, SettingsBase)
    api = APISettings(checkpoint="models/crar")
    t = build_config("crar", profile=DEFAULT_PROFILE).train
    c = api.algorithm_config().train  # unset short forms: the default profile's values
    assert (c.seed, c.scene, c.utd) == (t.seed, t.scene, t.utd)
    assert api.algorithm_config().hash == CommonSettings().algorithm_config().hash


ROOT = Path(__file__).resolve().parents[1]
COMMANDS = ["eval", "render", "train", "export", "risk-map", "reproduce", "models", "actor", "alive", "learner",
            "evaluator", "cluster", "plot", "video", "api", "scenes", "config"]


def _crar(*args: str, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("args,msg", [
    (("eval", "--scene", "nowhere", "--episodes", "1"), "unknown scene 'nowhere'"),
    (("render", "--scene", "nowhere"), "unknown scene 'nowhere'"),
    (("risk-map", "--scene", "nowhere"), "unknown scene 'nowhere'"),
    (("render", "--policy", "bogus"), "unknown policy 'bogus'"),
    (("risk-map", "--policy", "bogus"), "unknown policy 'bogus'"),
    (("eval", "--policy", "runs/no/such/run", "--episodes", "1"), "no such path"),
    (("api", "--checkpoint", "/nonexistent"), "no such path"),
    (("train", "--device", "tpu", "--episodes", "1"), "unknown device 'tpu': use cpu, cuda or cuda:N"),
    (("train", "--device", "mps", "--episodes", "1"), "the learner runs on cpu or cuda"),
    (("train", "--profile", "fancy", "--episodes", "1"), "unknown profile 'fancy'"),
    (("train", "--config", "/nonexistent/run.toml"), "settings file /nonexistent/run.toml not found"),
    (("config", "show", "--process", "robot"), "--process: one of train"),
    (("render", "--scene", "unseeen"), "unknown scene 'unseeen'"),
])
def test_bad_arguments_get_one_line_and_exit_2(args, msg):
    """What is wrong and what is valid, exit code 2, no traceback."""
    r = _crar(*args)
    assert r.returncode == 2, r.stdout + r.stderr
    assert msg in r.stderr and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_version_and_help_on_every_option():
    r = _crar("--version")
    assert r.returncode == 0 and r.stdout.startswith("crar ")
    cmd = typer.main.get_command(app)
    missing = [(n, p.name) for n, sub in cmd.commands.items() for p in sub.params
               if not getattr(p, "help", None) and p.name != "help"]
    assert missing == []


def test_the_commands_in_the_order_crar_help_lists_them():
    assert list(typer.main.get_command(app).commands) == COMMANDS


def test_eval_outputs_are_named_after_the_run(tmp_path):
    names = set()
    for model in ("crar-s0", "td3-s0"):
        r = subprocess.run([sys.executable, "-m", "services.cli", "eval", "--policy", str(ROOT / "models" / "paper" / model),
                            "--scene", "test1", "--episodes", "1", "--no-progress"], capture_output=True, text=True,
                           timeout=180, cwd=tmp_path, env={**__import__("os").environ, "PYTHONPATH": str(ROOT)})
        assert r.returncode == 0, r.stderr
        names |= {p.name for p in (tmp_path / "runs" / "eval").glob("*.json")}
    assert len(names) == 2 and all(n.endswith("_test1_s0.json") for n in names)
    assert any("crar-s0" in n for n in names) and any("td3-s0" in n for n in names)


def test_learner_device_from_flag_or_environment(monkeypatch):
    """--device / CRAR_DEVICE put the learner on a device; no silent CPU fallback."""
    import torch

    from crar_common.run_config import make_config
    from crar_common.training.learner import CRARLearner, resolve_device

    monkeypatch.delenv("CRAR_DEVICE", raising=False)
    assert resolve_device(None) == torch.device("cpu")
    monkeypatch.setenv("CRAR_DEVICE", "cpu")
    assert CRARLearner(make_config("crar")).device == torch.device("cpu")
    with pytest.raises(ValueError, match="unknown device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        monkeypatch.setenv("CRAR_DEVICE", "cuda")
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device(None)
        r = _crar("train", "--device", "cuda", "--episodes", "1")
        assert r.returncode == 2 and "no CUDA GPU" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_cluster_starts_redis_on_the_port_it_was_given(tmp_path):
    """`crar cluster --redis-url redis://127.0.0.1:PORT/0` with nothing there starts its
    redis-server on PORT (with the URL's password), not on a random port."""
    import redis

    assert redis_to_start("redis://:pw@127.0.0.1:7001/0", True, lambda: 1) == (7001, "pw")
    assert redis_to_start("redis://127.0.0.1:7001/0", False, lambda: 5555) == (5555, None)
    with pytest.raises(ValueError, match="only be started"):
        redis_to_start("redis://redis.example:6379/0", True, lambda: 1)
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "cluster", "--actors", "1", "--duration", "15",
                             "--redis-url", f"redis://:secret@127.0.0.1:{port}/0", "--run-dir", str(tmp_path)],
                            cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        client = redis.Redis(host="127.0.0.1", port=port, password="secret", socket_timeout=1)
        deadline, answered = time.time() + 30, False
        while time.time() < deadline and not answered:
            try:
                answered = client.ping()
            except redis.RedisError:
                time.sleep(0.3)
        assert answered, f"no redis-server on port {port}"
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0, out[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_crar_plot_draws_a_run_and_refuses_bad_paths(tmp_path):
    """`crar plot RUN...` writes a PNG of the training curves; a bad path is one line."""
    run = tmp_path / "crar-s9"
    run.mkdir()
    rows = [{"episode": i, "return": float(i), "outcome": "success" if i % 2 else "collision", "k_eta": i // 10,
             "correction_on": i < 25, "sigma_stage": min(3, 1 + i // 10), "steps_per_s": 50.0} for i in range(1, 41)]
    rows.insert(20, {"eval": {"episode": 20, "SR": 0.5}})
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    out = tmp_path / "curves.png"
    r = _crar("plot", str(run), "--out", str(out))
    assert r.returncode == 0 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", r.stderr
    r = _crar("plot", str(tmp_path / "nope"))
    assert r.returncode == 2 and "no such path" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "empty").mkdir()
    r = _crar("plot", str(tmp_path / "empty"))
    assert r.returncode == 2 and "no metrics.jsonl" in r.stderr


def test_render_legend_names_everything_drawn_with_a_scale_bar(tmp_path):
    """The legend explains pedestrians, moving and static obstacles, routes, start, goal
    and the end of the driven path; a scale bar gives metres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    from crar_common.render import add_legend, draw_scene
    from crar_common.scenes import episode_seed, load_scene, sample_episode

    sc = load_scene("test2")
    spec = sample_episode(sc, np.random.default_rng(episode_seed(0, 0)))
    fig, ax = plt.subplots()
    draw_scene(ax, sc, spec, np.array([spec.start[:2], spec.goal]))
    add_legend(ax, sc)
    labels = {t.get_text() for t in ax.get_legend().get_texts()}
    assert {"start", "goal", "robot path", "end of the path", "wall", "static obstacle", "pedestrian route",
            "pedestrian (at its start)", "moving obstacle (arrow: its travel)"} <= labels
    assert any(isinstance(a, AnchoredSizeBar) for a in ax.artists)
    plt.close(fig)


def test_render_draws_a_world_of_a_family_as_crar_eval_runs_it(tmp_path, monkeypatch):
    """``crar render --scene unseen --index 7 --policy goal``: world 7 of the frozen benchmark and the
    episode crar eval runs in it (the same start, goal and outcome)."""
    from typer.testing import CliRunner

    import crar_common.render as render
    from crar_common.env.nav_env import NavEnv
    from crar_common.evaluation import make_policy, run_episode
    from crar_common.scenes import episode_seed
    from crar_common.scenes.families import frozen_worlds

    drawn = {}
    monkeypatch.setattr(render, "render_scene", lambda out, sc, spec, path, title: drawn.update(
        scene=sc, spec=spec, path=path, title=title) or out)
    r = CliRunner().invoke(app, ["render", "--scene", "unseen", "--index", "7", "--policy", "goal",
                                 "--out", str(tmp_path / "u.png")])
    assert r.exit_code == 0, r.output
    pol = make_policy("goal")
    env = NavEnv("unseen", getattr(pol, "env_config", None))
    try:
        m, extra = run_episode(env, pol, episode_seed(0, 7), 7)
    finally:
        env.close()
    assert drawn["scene"] == frozen_worlds("unseen")[7] and drawn["spec"] == extra["spec"]
    assert f"-> {m.outcome}" in drawn["title"] and len(drawn["path"]) == len(extra["path"])


def test_risk_map_by_default_draws_a_step_where_something_is_near(tmp_path):
    """With no --step, the goal-seeker is driven to the first step whose real risk'
    reaches [k_risk]; the PNG is written."""
    from crar_common.env.nav_env import NavEnv
    from crar_common.evaluation import make_policy
    from crar_common.risk import RiskConfig, compute_real_risk_norm
    from crar_common.risk_map import _drive, render_risk_map

    cfg = RiskConfig()
    env = NavEnv("test2")
    try:
        k, info = _drive(env, make_policy("goal"), 3, 0, None, cfg)
        assert k > 0 and compute_real_risk_norm(info["scan"], cfg) >= cfg.k_risk
        k2, info2 = _drive(env, make_policy("goal"), 3, 0, k - 1, cfg)  # the step before: below it
        assert k2 == k - 1 and compute_real_risk_norm(info2["scan"], cfg) < cfg.k_risk
    finally:
        env.close()
    out = render_risk_map(tmp_path / "risk.png", "test2", 3)
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_crar_video_writes_an_animated_gif(tmp_path):
    """An episode as an animated GIF, one frame every --every control steps."""
    from PIL import Image

    from crar_common.evaluation import make_policy
    from crar_common.video import render_episode_gif

    out, outcome, n = render_episode_gif(tmp_path / "ep.gif", "test1", make_policy("goal"), seed=0, every=5,
                                         max_frames=4)
    im = Image.open(out)
    assert n == 4 and im.format == "GIF" and im.n_frames == 4
    r = _crar("video", "--scene", "nowhere")
    assert r.returncode == 2 and "unknown scene 'nowhere'" in r.stderr


def test_the_cli_and_its_healthcheck_start_without_torch(tmp_path):
    """`crar alive` is the containers' healthcheck (10 s timeout in docker-compose.yml): the CLI
    module and the configs must not import torch (2-5 s here, more on a loaded machine)."""
    code = ("import sys, services.cli, crar_common.run_config, crar_common.agents; "
            "sys.exit(1 if 'torch' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0
    beat = tmp_path / "alive"
    assert _crar("alive", str(beat)).returncode == 1  # no heartbeat yet
    beat.touch()
    assert _crar("alive", str(beat), "--max-age", "60").returncode == 0


def test_config_show_resolves_file_environment_and_flags(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('variant = "td3"\nprofile = "paper"\n[train]\nepisodes = 20\n[td3]\nbatch_size = 128\n')
    r = subprocess.run([sys.executable, "-m", "services.cli", "config", "show", "--config", str(f), "--seed", "4"],
                       capture_output=True, text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "CRAR_TD3__BATCH_SIZE": "256", "CRAR_API_TOKEN": "secret-token"})
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    c = d["config"]
    # the file set variant, profile and episodes; the environment beat its batch size; the flag set the seed
    assert (c["variant"]["name"], c["train"]["episodes"], c["td3"]["batch_size"], c["train"]["seed"]) == (
        "td3", 20, 256, 4)
    assert c["train"]["scene"] == "train" and d["config_hash"] == build_config(
        "td3", {"train": {"episodes": 20, "seed": 4}, "td3": {"batch_size": 256}}).hash
    api = _crar("config", "show", "--process", "api")
    assert api.returncode != 0  # the API needs CRAR_CHECKPOINT: said, not guessed
    r = subprocess.run([sys.executable, "-m", "services.cli", "config", "show", "--process", "api"], capture_output=True,
                       text=True, timeout=120, cwd=ROOT,
                       env={**os.environ, "CRAR_CHECKPOINT": "models/crar", "CRAR_API_TOKEN": "secret-token"})
    assert r.returncode == 0 and "secret-token" not in r.stdout, r.stdout + r.stderr


def test_train_refuses_an_unknown_key_in_its_file(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text("[td3]\nbatch_sise = 128\n")
    r = _crar("train", "--config", str(f), "--run-dir", str(tmp_path / "run"))
    assert r.returncode == 2 and "td3.batch_sise" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "run").exists()


def test_scenes_generate_writes_a_world_that_renders(tmp_path):
    r = _crar("scenes", "generate", "--seed", "5", "--out", str(tmp_path / "w.json"))
    assert r.returncode == 0, r.stderr
    from crar_common.scenes import load_scene
    from crar_common.scenes.generate import generate_world

    assert load_scene(tmp_path / "w.json") == generate_world(5)
    r = _crar("render", "--scene", str(tmp_path / "w.json"), "--out", str(tmp_path / "w.png"))
    assert r.returncode == 0 and (tmp_path / "w.png").stat().st_size > 10_000, r.stderr
    listed = [json.loads(line)["name"] for line in _crar("scenes").stdout.splitlines()]
    assert {"train", "test1", "generated", "validation", "unseen", "longhall"} <= set(listed)
