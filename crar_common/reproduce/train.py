"""Stage 1 of a reproduction: train every (method, seed) of a profile, resumably.

Each run is a `LocalTrainer` in its own spawned process (a fresh pybullet and torch per run),
`profile.workers` side by side. A run resumes from its newest checkpoint (replay included, so
the continuation is exact); a finished run has `done.json` and is skipped.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from crar_common.reproduce.profiles import Profile
from crar_common.run_config import CRARConfig, build_config
from crar_common.training.local import LocalTrainer

log = logging.getLogger(__name__)


def run_config(profile: Profile, method: str, seed: int) -> CRARConfig:
    """The config of one run of a profile, built as every entry point builds one."""
    return build_config(method, {"train": {"episodes": profile.episodes, "seed": seed, **profile.train_overrides}})


def run_dir(out: Path, method: str, seed: int) -> Path:
    return out / "train" / f"{method}-s{seed}"


def is_done(out: Path, profile: Profile, method: str, seed: int) -> bool:
    f = run_dir(out, method, seed) / "done.json"
    if not f.exists():
        return False
    try:
        return json.loads(f.read_text())["config_hash"] == run_config(profile, method, seed).hash
    except (OSError, ValueError, KeyError):
        return False


def finished_profile(profile: Profile, out: Path) -> Profile:
    """The profile cut down to its finished runs (a run with a matching done.json), for evaluating
    and reporting a reproduction that is still under way; the report lists what is missing."""
    seeds = {m: tuple(s for s in ss if is_done(out, profile, m, s)) for m, ss in profile.seeds.items()}
    seeds = {m: ss for m, ss in seeds.items() if ss}
    if not seeds:
        raise FileNotFoundError(f"no finished run of the {profile.name} profile in {out}: train first")
    return replace(profile, seeds=seeds)


def validations(out: Path, method: str, seed: int) -> list[dict]:
    """A run's validation results in episode order (the `eval` records of its metrics.jsonl, a
    resumed run's repeats dropped), each with the training wall time at that episode (`wall_s`)."""
    return run_validations(run_dir(out, method, seed))


def run_validations(run: Path) -> list[dict]:
    """`validations` of the run in directory `run` (a reproduction's or any `crar train` run's)."""
    evals: dict[int, dict] = {}
    wall: dict[int, float] = {}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        if "eval" in r:
            evals[r["eval"]["episode"]] = r["eval"]
        elif "episode" in r and "wall_s" in r:
            wall[r["episode"]] = r["wall_s"]
    return [{**evals[e], "wall_s": wall.get(e, float("nan"))} for e in sorted(evals)]


def validation_score(out: Path, method: str, seed: int) -> tuple[float, float]:
    """(best validation SR, mean validation SR) of a run: what picks the seed that `models/paper/` ships
    (-inf, -inf for a run without validation)."""
    return score_of(validations(out, method, seed))


def score_of(vals: list[dict]) -> tuple[float, float]:
    """(best SR, mean SR) of validation results (`run_validations`); (-inf, -inf) for none."""
    srs = [v["SR"] for v in vals]
    return (max(srs), sum(srs) / len(srs)) if srs else (float("-inf"), float("-inf"))


def shown_seed(out: Path, profile: Profile, method: str) -> int:
    """The seed of a method that `models/paper/` ships and the figures drive: its first seed, or (profile
    `shown="validation"`) the one whose validation score is best (best SR, then mean SR, then the
    lowest seed). Never chosen on the test seeds."""
    seeds = profile.seeds[method]
    if profile.shown != "validation":
        return seeds[0]
    return max(seeds, key=lambda s: (*validation_score(out, method, s), -s))


def episodes_done(out: Path, method: str, seed: int) -> int:
    """Episodes logged so far (for the progress bar; a resumed run may log a few twice)."""
    f = run_dir(out, method, seed) / "metrics.jsonl"
    if not f.exists():
        return 0
    last = 0
    with f.open() as fh:
        for line in fh:
            if line.startswith('{"episode"'):
                try:
                    last = json.loads(line)["episode"]
                except ValueError:
                    pass
    return last


def _stop_with_parent() -> None:
    """If the reproduce process goes away (killed, not Ctrl-C), stop this run as Ctrl-C would:
    after the current step, with a checkpoint."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(2.0)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=watch, daemon=True).start()


def _train_one(profile: Profile, out: str, method: str, seed: int) -> dict:
    """Worker: train (or continue) one run to the profile's episode count."""

    _stop_with_parent()
    rd = run_dir(Path(out), method, seed)
    rd.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(filename=rd / "train.log", level=logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = run_config(profile, method, seed)
    t0 = time.perf_counter()
    trainer = LocalTrainer(cfg, rd, resume=True, save_replay=True, progress=False, tensorboard=False)
    start_ep = trainer.episode
    try:
        summary = trainer.run()
    finally:
        trainer.close()
    summary.update(method=method, seed=seed, config_hash=cfg.hash, resumed_from_episode=start_ep,
                   wall_s=time.perf_counter() - t0)
    (rd / "done.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def train_all(profile: Profile, out: Path, progress: bool = True, on_done=None) -> list[dict]:
    """Train every job of the profile that is not done; returns the done.json of every job.
    `on_done(method, seed)` is called here (in this process) as each run finishes, while the
    others go on training."""
    jobs = [j for j in profile.jobs() if not is_done(out, profile, *j)]
    total = profile.episodes * len(profile.jobs())
    if jobs:
        log.info("training %d runs (%d already done), %d side by side", len(jobs), len(profile.jobs()) - len(jobs),
                 profile.workers)
        bar = tqdm(total=total, desc=f"train [{profile.name}]", unit="ep", disable=not progress)
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=profile.workers, mp_context=ctx, max_tasks_per_child=1) as pool:
            futures = {pool.submit(_train_one, profile, str(out), m, s): (m, s) for m, s in jobs}
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, timeout=5.0, return_when=FIRST_COMPLETED)
                for f in finished:
                    m, s = futures[f]
                    res = f.result()  # a failed run stops the reproduction with its traceback
                    log.info("trained %s seed %d: %d episodes in %.0f s", m, s, res["episodes"], res["wall_s"])
                    if on_done is not None:
                        on_done(m, s)
                bar.n = sum(episodes_done(out, m, s) for m, s in profile.jobs())
                running = [f"{futures[f][0]}-s{futures[f][1]}" for f in pending if f.running()]
                bar.set_postfix_str(" ".join(running))
                bar.refresh()
        bar.close()
    return [json.loads((run_dir(out, m, s) / "done.json").read_text()) for m, s in profile.jobs()]
