"""Local single-process training: env loop + acting function + TD3/DDPG + risk predictor.

The same components run in the distributed services; only replay and weight transport differ.
Episode e of a run seeded s is reset with ``episode_seed(s + TRAIN_SEED_OFFSET, e)`` so training
episodes never coincide with evaluation episodes, and a resumed run draws the same episodes.
"""

from __future__ import annotations

import json
import logging
import signal
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from crar_common.agent import CRARAgent
from crar_common.agents.policy import InferencePolicy
from crar_common.env.nav_env import NavEnv
from crar_common.env.scene import episode_seed
from crar_common.evaluation import evaluate
from crar_common.replay.memory import ReplayBuffer, RiskLabeler
from crar_common.run_config import CRARConfig
from crar_common.training import checkpoint as ckpt
from crar_common.training.dirlock import DirLock
from crar_common.training.learner import CRARLearner

log = logging.getLogger(__name__)
TRAIN_SEED_OFFSET = 7919
SYNC_EVERY = 10  # learner updates between copies of the weights into the acting policy


class AgentEvalPolicy:
    """Evaluate the trainer's current inference policy (no exploration, no correction)."""

    def __init__(self, cfg: CRARConfig, policy: InferencePolicy, trusted):
        self.agent = CRARAgent(cfg, policy)
        self.agent.corrector.enabled = False
        self.agent.set_trusted(trusted)
        self.name = cfg.variant.name

    def reset(self, env) -> None:
        self.agent.reset()

    def act(self, obs, info):
        return self.agent.act(self.agent.observe(obs, info["scan"], info["goal_bearing"]), correct=False).action


class LocalTrainer:
    def __init__(self, cfg: CRARConfig, run_dir: str | Path, resume: bool = False, save_replay: bool = False,
                 progress: bool = True, tensorboard: bool = True):
        self.cfg = cfg
        t = cfg.train
        self.run_dir = Path(run_dir)
        self._lock = DirLock(self.run_dir, "trainer").acquire()  # before reading checkpoints
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.save_replay = save_replay
        self.progress = progress
        torch.set_num_threads(t.torch_threads)
        self.env = NavEnv(t.scene, cfg.env)
        self.learner = CRARLearner(cfg)
        self.td3, self.pred = self.learner.td3, self.learner.pred
        self.policy = InferencePolicy(cfg.td3, cfg.predictor if self.pred else None, cfg.env.robot)
        self.agent = CRARAgent(cfg, self.policy)
        self.replay = ReplayBuffer(t.replay_capacity)
        self.heldout = ReplayBuffer(cfg.predictor.heldout_size) if self.pred else None
        self.rng = np.random.default_rng(t.seed)
        self.episode = 0
        self.env_steps = 0
        self.credit = 0.0
        self.weights_version = 0
        self.best_sr = -1.0
        self.last_eval: dict[str, Any] | None = None
        self.recent: deque[str] = deque(maxlen=20)
        self.corrected_steps = 0
        self._metrics: dict[str, float] = {}
        if resume:
            try:
                self._resume()
            except BaseException:  # e.g. a checkpoint of other settings: leave the directory to others
                self.env.close()
                self._lock.release()
                raise
        self._sync_policy()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
        self._jsonl = (self.run_dir / "metrics.jsonl").open("a")
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tb"))
        self._stop = False

    # ------------------------------------------------------------------ weights
    @property
    def updates(self) -> int:
        return self.learner.updates

    def _sync_policy(self) -> None:
        self.policy.load_state_dict(self.learner.weights())
        self.weights_version += 1
        self.agent.set_trusted(self.learner.trusted())

    # ------------------------------------------------------------------ learning
    def _store(self, transitions: list[dict]) -> None:
        for tr in transitions:
            batch = {k: np.asarray(v)[None] for k, v in tr.items()}
            if self.heldout is not None and self.rng.random() < self.cfg.predictor.heldout_fraction:
                self.heldout.add_batch(batch)  # held out from training (both learners) for the curriculum
            else:
                self.replay.add_batch(batch)

    def _update(self) -> None:
        m = self.learner.update(self.replay.sample(self.cfg.td3.batch_size, self.rng), self.heldout)
        if self.updates % SYNC_EVERY == 0:
            self._sync_policy()
        self._metrics = m
        if self._tb is not None and self.updates % 100 == 0:
            for k, v in m.items():
                self._tb.add_scalar(k, v, self.updates)

    # ------------------------------------------------------------------ loop
    def run_episode(self) -> dict[str, Any]:
        cfg, t = self.cfg, self.cfg.train
        env, agent = self.env, self.agent
        obs, info = env.reset(seed=episode_seed(t.seed + TRAIN_SEED_OFFSET, self.episode))
        agent.reset()
        labeler = RiskLabeler()
        o = agent.observe(obs, info["scan"], info["goal_bearing"])
        ret, steps, corrected = 0.0, 0, 0
        gap_v, gap_w = [], []  # |v* - v|, |omega* - omega| when the correction fired (eq. 14's test)
        while True:
            a_n = self.rng.uniform(-1.0, 1.0, 2).astype(np.float32) if self.env_steps < t.warmup_steps else None
            res = agent.act(o, cfg.td3.explore_std, self.rng, a_n=a_n)
            obs, reward, term, trunc, info = env.step(res.action)
            reward += res.risk_penalty
            no = agent.observe(obs, info["scan"], info["goal_bearing"])
            self._store(labeler.push({
                "obs": o.obs, "action": res.action_norm, "reward": np.float32(reward), "next_obs": no.obs,
                "terminated": term, "truncated": trunc, "scans": o.scans, "feats": o.feats,
                "weights_version": self.weights_version}, no.risk_now))
            o = no
            ret += reward
            steps += 1
            corrected += res.corrected
            if res.corrected:
                gap_v.append(abs(res.gate.v_star - float(res.policy_action[0])))
                gap_w.append(abs(res.gate.omega_star - float(res.policy_action[1])))
            self.env_steps += 1
            if len(self.replay) >= t.learning_starts:
                self.credit += t.utd
                while self.credit >= 1.0:
                    self._update()
                    self.credit -= 1.0
            if term or trunc or self._stop:
                break
        if self._stop and not (term or trunc):  # interrupted: the episode does not count
            return {"interrupted": True}
        self.corrected_steps += corrected
        self.episode += 1
        self.recent.append(info["event"])
        c = agent.corrector
        return {"episode": self.episode, "return": ret, "steps": steps, "outcome": info["event"],
                "corrected_steps": corrected, "k_eta": c.k_eta, "correction_on": c.active(),
                "correction_gap_v": float(np.mean(gap_v)) if gap_v else None,
                "correction_gap_omega": float(np.mean(gap_w)) if gap_w else None,
                "sigma_stage": self.pred.stage if self.pred else 0, "env_steps": self.env_steps,
                "updates": self.updates, "success_rate_20": self.success_rate()}

    def success_rate(self) -> float:
        return sum(e == "success" for e in self.recent) / max(1, len(self.recent))

    def run(self, episodes: int | None = None) -> dict[str, Any]:
        """Train until `episodes` episodes in total (default: the config's). Ctrl-C or SIGTERM
        stops after the current step with a final checkpoint."""
        t = self.cfg.train
        target = episodes if episodes is not None else t.episodes
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def _stop(signum, frame):  # finish the current step (never half an update), then stop
            self._stop = True

        for s in old:
            signal.signal(s, _stop)
        bar = tqdm(total=target, initial=self.episode, desc=f"train {self.cfg.variant.name}", unit="ep",
                   disable=not self.progress)
        t0, steps0 = time.perf_counter(), self.env_steps
        try:
            while self.episode < target:
                stats = self.run_episode()
                if self._stop:
                    raise KeyboardInterrupt
                stats["steps_per_s"] = (self.env_steps - steps0) / max(1e-9, time.perf_counter() - t0)
                self._log(stats)
                bar.update(1)
                bar.set_postfix(SR=f"{stats['success_rate_20']:.2f}", sigma=stats["sigma_stage"],
                                k_eta=stats["k_eta"], corr="on" if stats["correction_on"] else "off")
                if t.eval_every and self.episode % t.eval_every == 0:
                    self.evaluate()
                if t.checkpoint_every and self.episode % t.checkpoint_every == 0:
                    self.save()
        except KeyboardInterrupt:
            log.warning("interrupted at episode %d: writing a final checkpoint", self.episode)
            self.save()
            raise
        finally:
            bar.close()
            for s, h in old.items():
                signal.signal(s, h)
        if not t.checkpoint_every or self.episode % t.checkpoint_every != 0:
            self.save()
        return {"episodes": self.episode, "env_steps": self.env_steps, "updates": self.updates,
                "steps_per_s": (self.env_steps - steps0) / max(1e-9, time.perf_counter() - t0),
                "last_eval": self.last_eval}

    def evaluate(self) -> dict[str, Any]:
        t = self.cfg.train
        pol = AgentEvalPolicy(self.cfg, self.policy, self.agent.trusted)
        res = evaluate(pol, t.eval_scene, t.eval_episodes, t.eval_seed, self.cfg.env, progress=False)
        agg = res["aggregate"]
        self.last_eval = {"episode": self.episode, **agg}
        self._log({"eval": self.last_eval})
        if agg["SR"] > self.best_sr:
            self.best_sr = agg["SR"]
            self.save(name="best")
        return agg

    def _log(self, record: dict[str, Any]) -> None:
        self._jsonl.write(json.dumps(record, default=float) + "\n")
        self._jsonl.flush()
        if self._tb is not None:
            if "eval" in record:
                for k in ("SR", "CR", "TR", "rho_T"):
                    self._tb.add_scalar(f"eval/{k}", record["eval"][k], self.episode)
            else:
                for k in ("return", "steps", "corrected_steps", "k_eta", "sigma_stage", "success_rate_20"):
                    self._tb.add_scalar(f"episode/{k}", float(record[k]), self.episode)

    # ------------------------------------------------------------------ checkpoints
    def _meta(self) -> dict[str, Any]:
        return {
            "config": self.cfg.to_dict(), "config_hash": self.cfg.hash, "variant": self.cfg.variant.name,
            "episode": self.episode, "env_steps": self.env_steps, "updates": self.updates,
            "credit": self.credit, "weights_version": self.weights_version, "best_sr": self.best_sr,
            "sigma_stage": self.pred.stage if self.pred else 0,
            "heldout_mse": self.pred.heldout_mse.tolist() if self.pred else [],
            "trusted": [bool(x) for x in self.agent.trusted], "agent": self.agent.state_dict(),
            "rng": self.rng.bit_generator.state, "recent": list(self.recent), "last_eval": self.last_eval,
            "corrected_steps": self.corrected_steps,
        }

    def save(self, name: str | None = None) -> Path:
        self._sync_policy()
        trainer = self.learner.state_dict()
        replay = None
        if self.save_replay:
            replay = {f"replay.{k}": v[: len(self.replay)] if self.replay.size < self.replay.capacity else v
                      for k, v in self.replay.data.items()}
            replay["replay.ptr"] = np.array([self.replay.ptr, self.replay.size, self.replay.total_added])
            if self.heldout is not None:
                replay.update({f"heldout.{k}": v for k, v in self.heldout.data.items()})
                replay["heldout.ptr"] = np.array([self.heldout.ptr, self.heldout.size, self.heldout.total_added])
        path = ckpt.write_checkpoint(self.ckpt_dir, name or f"ckpt-{self.episode:06d}", self.policy.state_dict(),
                                     self._meta(), trainer, replay)
        if name is None:
            ckpt.prune(self.ckpt_dir, self.cfg.train.keep_last)
        return path

    def _resume(self) -> None:
        found = ckpt.resumable(self.ckpt_dir, self.cfg.hash)
        if found is None:
            return
        path, meta = found
        self.learner.load_state_dict(ckpt.load_trainer_state(path))
        self.episode, self.env_steps = meta["episode"], meta["env_steps"]
        self.credit, self.weights_version, self.best_sr = meta["credit"], meta["weights_version"] - 1, meta["best_sr"]
        self.agent.load_state_dict(meta["agent"])
        self.rng.bit_generator.state = meta["rng"]
        self.recent = deque(meta["recent"], maxlen=20)
        self.last_eval = meta["last_eval"]
        self.corrected_steps = meta.get("corrected_steps", 0)
        rp = path / "replay.npz"
        if rp.exists():
            with np.load(rp) as z:
                self._load_buffer(self.replay, z, "replay")
                if self.heldout is not None:
                    self._load_buffer(self.heldout, z, "heldout")
        log.info("resumed from %s at episode %d (%d env steps, %d updates)", path, self.episode, self.env_steps,
                 self.updates)

    @staticmethod
    def _load_buffer(buf: ReplayBuffer, z, prefix: str) -> None:
        ptr, size, total = (int(x) for x in z[f"{prefix}.ptr"])
        for k in buf.data:
            arr = z[f"{prefix}.{k}"]
            buf.data[k][: len(arr)] = arr
        buf.ptr, buf.size, buf.total_added = ptr, size, total

    def close(self) -> None:
        self.env.close()
        self._jsonl.close()
        if self._tb is not None:
            self._tb.close()
        self._lock.release()
