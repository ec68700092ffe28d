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
from pathlib import Path

from tqdm import tqdm

from crar_common.reproduce.profiles import Profile
from crar_common.run_config import CRARConfig, make_config

log = logging.getLogger(__name__)


def run_config(profile: Profile, method: str, seed: int) -> CRARConfig:
    return make_config(method, episodes=profile.episodes, seed=seed, **profile.train_overrides)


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
    from crar_common.training.local import LocalTrainer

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


def train_all(profile: Profile, out: Path, progress: bool = True) -> list[dict]:
    """Train every job of the profile that is not done; returns the done.json of every job."""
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
                bar.n = sum(episodes_done(out, m, s) for m, s in profile.jobs())
                running = [f"{futures[f][0]}-s{futures[f][1]}" for f in pending if f.running()]
                bar.set_postfix_str(" ".join(running))
                bar.refresh()
        bar.close()
    return [json.loads((run_dir(out, m, s) / "done.json").read_text()) for m, s in profile.jobs()]
