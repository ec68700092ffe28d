"""Stage 2 of a reproduction: evaluate every trained run and ORCA on every scene of the profile.

The test episodes are `episode_seed(profile.eval_seed, i)`, i < eval_episodes: the same for every
policy, and disjoint from the validation seeds (1000+) that chose the `best` checkpoints. One JSON
per (run, scene) under `<out>/eval/`; a result whose checkpoint (weights sha256) and episode
count match is kept, so the stage resumes after an interruption.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import replace
from pathlib import Path

import torch
from tqdm import tqdm

from crar_common import checkpoint as ckpt
from crar_common.evaluation import evaluate, make_policy, write_results
from crar_common.reproduce.profiles import PAPER_MODELS, Profile
from crar_common.reproduce.train import run_dir

log = logging.getLogger(__name__)
ORCA = "orca"


def run_checkpoint(out: Path, profile: Profile, method: str, seed: int, which: str | None = None) -> Path:
    """The checkpoint of a run that the tables evaluate (`which` None: the profile's rule): the
    final one (`last`), or `best` on validation."""
    which = which or profile.checkpoint
    d = run_dir(out, method, seed) / "checkpoints"
    path = d / "best" if which == "best" else d / f"ckpt-{profile.episodes:06d}"
    if not (path / "meta.json").exists():
        raise FileNotFoundError(f"{path} is missing: train {method} seed {seed} first")
    return path


def policy_id(path: Path | str) -> str:
    """What identifies an evaluated policy: its weights' sha256 (checkpoints) or its name (ORCA)."""
    if str(path) == ORCA:
        return ORCA
    return ckpt.read_meta(Path(path), verify=False)["files"]["weights.safetensors"]


def result_path(out: Path, label: str, scene: str) -> Path:
    return out / "eval" / label / f"{scene}.json"


def _fresh(path: Path, pid: str, episodes: int, seed: int) -> bool:
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return d.get("policy_id") == pid and len(d.get("episodes", [])) == episodes and d.get("seed") == seed


def policy_ref(policy: str) -> str:
    """The policy as an evaluation JSON names it: a path under the current directory relative to
    it (``/any/dir/runs/x`` run from ``/any/dir`` -> ``runs/x``), anything else as given, so that a
    committed evaluation names its checkpoint the same way on every machine."""
    here = os.getcwd()
    full = os.path.abspath(policy)
    if os.path.commonpath([full, here]) == here:
        return os.path.relpath(full, here)
    return policy


def _eval_one(policy: str, label: str, scene: str, episodes: int, seed: int, out: str, pid: str) -> dict:
    torch.set_num_threads(1)
    pol = make_policy(policy)
    res = evaluate(pol, scene, episodes, seed, config=getattr(pol, "env_config", None), progress=False)
    prefix = result_path(Path(out), label, scene).with_suffix("")
    js, _ = write_results(prefix, label, scene, seed, res)
    d = json.loads(js.read_text())
    d.update(policy=policy_ref(str(policy)), policy_id=pid)
    js.write_text(json.dumps(d, indent=1))
    return res["aggregate"]


def also_label(method: str, seed: int, profile: Profile) -> str:
    """The label of a run's other evaluated checkpoint (`profile.also_checkpoint`), e.g. crar-s0-last."""
    return f"{method}-s{seed}-{profile.also_checkpoint}"


def eval_jobs(out: Path, profile: Profile) -> list[tuple[str, str, str]]:
    """(policy, label, scene) for every run of the profile (both checkpoints where the profile has
    `also_checkpoint`) and ORCA."""
    refs = [(ORCA, ORCA, ORCA)] + [(str(run_checkpoint(out, profile, m, s, which)), label, m)
                                   for label, m, s, which in _run_labels(profile)]
    return [(p, label, sc) for sc in profile.eval_scenes for p, label, m in refs if sc in profile.scenes_for(m)]


def _run_labels(profile: Profile) -> list[tuple[str, str, int, str | None]]:
    """(label, method, seed, checkpoint) of every evaluated run checkpoint: the tables' one (None =
    the profile's), then the other where the profile has `also_checkpoint`."""
    out = [(f"{m}-s{s}", m, s, None) for m, s in profile.jobs()]
    if profile.also_checkpoint:
        out += [(also_label(m, s, profile), m, s, profile.also_checkpoint) for m, s in profile.jobs()]
    return out


def evaluated_profile(profile: Profile, out: Path) -> tuple[Profile, list[str]]:
    """The profile cut down to the runs with every evaluation stored (both checkpoints, every
    scene), for a report without an eval stage; and the runs left out ("crar-s1")."""

    missing = {(m, s) for label, m, s, _ in _run_labels(profile) for sc in profile.scenes_for(m)
               if not result_path(out, label, sc).exists()}
    seeds = {m: tuple(s for s in ss if (m, s) not in missing) for m, ss in profile.seeds.items()}
    seeds = {m: ss for m, ss in seeds.items() if ss}
    if not seeds:
        raise FileNotFoundError(f"no evaluated run of the {profile.name} profile in {out}: evaluate first")
    return replace(profile, seeds=seeds), sorted(f"{m}-s{s}" for m, s in missing)


def evaluate_all(profile: Profile, out: Path, progress: bool = True) -> None:
    todo = []
    for policy, label, scene in eval_jobs(out, profile):
        pid = policy_id(policy)
        if not _fresh(result_path(out, label, scene), pid, profile.eval_episodes, profile.eval_seed):
            todo.append((policy, label, scene, pid))
    if not todo:
        return
    log.info("evaluating %d (policy, scene) pairs on %d episodes each", len(todo), profile.eval_episodes)
    bar = tqdm(total=len(todo), desc=f"eval [{profile.name}]", unit="run", disable=not progress)
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=profile.workers, mp_context=ctx) as pool:
        futures = {pool.submit(_eval_one, p, label, sc, profile.eval_episodes, profile.eval_seed, str(out), pid):
                   (label, sc) for p, label, sc, pid in todo}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                label, sc = futures[f]
                agg = f.result()
                bar.update(1)
                bar.set_postfix_str(f"{label} {sc} SR {agg['SR']:.2f}")
    bar.close()


def load_results(out: Path, profile: Profile) -> dict[tuple[str, str], dict]:
    """(label, scene) -> the stored evaluation JSON (needs no checkpoint: works on an archive)."""
    return {(lb, sc): json.loads(result_path(out, lb, sc).read_text())
            for sc in profile.eval_scenes for lb, m in result_labels(profile) if sc in profile.scenes_for(m)}


def result_labels(profile: Profile) -> list[tuple[str, str]]:
    """(label, method) of every stored evaluation of a profile: ORCA, each run, each run's other checkpoint."""
    return [(ORCA, ORCA)] + [(label, m) for label, m, _, _ in _run_labels(profile)]


def figure_policy(out: Path, profile: Profile, method: str, seed: int, models: Path = PAPER_MODELS) -> str:
    """The checkpoint to drive for a figure: the run's own, else the exported copy in `models/paper/`
    (an archive of a reproduction keeps no checkpoints), checked to be the same weights."""
    try:
        return str(run_checkpoint(out, profile, method, seed))
    except FileNotFoundError:
        want = json.loads(result_path(out, f"{method}-s{seed}", profile.eval_scenes[0]).read_text())["policy_id"]
        for exported in (models / f"{method}-s{seed}", models / method):
            if (exported / "meta.json").exists() and policy_id(exported) == want:
                return str(exported)
        raise
