"""The cluster's status protocol in Redis: one writer and one reader for each record.

    keys.learner_status   JSON {updates, env_steps, received, replay_size, sigma_stage,
                          heldout_mse[3], trusted[3], losses{}, updates_per_s, transitions_per_s,
                          policy_lag, weights_version, time, checkpoint, offset, ...}
    keys.learner_offset   the last replay stream id the learner consumed
    keys.actors           hash actor_id -> JSON {actor_id, time, env_steps, episodes, success_rate,
                          k_eta, correction_on, weights_version, pending_rows, sent, ...}
    keys.actor_alive(id)  exists (with a TTL) while that actor is alive: its heartbeat
    keys.checkpoints      hash name -> JSON {path, updates, weights_version, time, sigma_stage}

Writers: the learner (``publish_learner``, ``index_checkpoint``) and each actor
(``publish_actor``). Readers: actors' back-pressure (``learner_progress``), ``crar cluster`` and
the API (``read_cluster``, ``read_checkpoint_index``). Reads raise the client's errors; callers
report them.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from crar_common.transport.keys import Keys


def finite_or_none(x: Any) -> Any:
    """JSON-safe copy: non-finite floats (inf held-out errors before evaluation) become None."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): finite_or_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_none(v) for v in x]
    if isinstance(x, np.generic):
        return finite_or_none(x.item())
    return x


def _json(raw) -> Any:
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (ValueError, TypeError):
        return None


def _text(raw) -> str:
    return raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)


class StatusBoard:
    def __init__(self, client, keys: Keys):
        self.client, self.keys = client, keys

    # ----- writers
    def publish_learner(self, status: dict[str, Any]) -> None:
        pipe = self.client.pipeline(transaction=False)
        pipe.set(self.keys.learner_status, json.dumps(status, default=float))
        pipe.set(self.keys.learner_offset, status["offset"])
        pipe.execute()

    def publish_actor(self, actor_id: int, status: dict[str, Any], ttl_s: int) -> None:
        pipe = self.client.pipeline(transaction=False)
        pipe.hset(self.keys.actors, str(actor_id), json.dumps(status))
        pipe.set(self.keys.actor_alive(actor_id), 1, ex=ttl_s)
        pipe.execute()

    def index_checkpoint(self, name: str, info: dict[str, Any], directory: Path) -> None:
        """List a new checkpoint and drop the entries whose directory was pruned."""
        self.client.hset(self.keys.checkpoints, name, json.dumps(info))
        for old in self.client.hkeys(self.keys.checkpoints):
            old = _text(old)
            if not (Path(directory) / old).exists():
                self.client.hdel(self.keys.checkpoints, old)

    # ----- readers
    def learner_progress(self) -> dict[str, Any] | None:
        """The learner's last status (None before its first), for back-pressure and summaries."""
        d = _json(self.client.get(self.keys.learner_status))
        return d if isinstance(d, dict) else None

    def read_cluster(self) -> dict[str, Any]:
        """{learner, actors, actors_alive, success_rate}."""
        client, keys = self.client, self.keys
        pipe = client.pipeline(transaction=False)
        pipe.get(keys.learner_status)
        pipe.hgetall(keys.actors)
        learner_raw, actors_raw = pipe.execute()
        learner = _json(learner_raw)
        if not isinstance(learner, dict):
            learner = None
        actors = []
        for aid, raw in sorted(actors_raw.items()):
            a = _json(raw)
            actors.append({"actor_id": _text(aid), **(a if isinstance(a, dict) else {"invalid": True})})
        if actors:
            pipe = client.pipeline(transaction=False)
            for a in actors:
                pipe.exists(keys.actor_alive(a["actor_id"]))
            for a, alive in zip(actors, pipe.execute(), strict=True):
                a["alive"] = bool(alive)
        now = time.time()
        if learner is not None and isinstance(learner.get("time"), int | float):
            learner["age_s"] = now - float(learner["time"])
        for a in actors:
            if isinstance(a.get("time"), int | float):
                a["age_s"] = now - float(a["time"])
        rates = [float(a["success_rate"]) for a in actors
                 if a.get("alive") and isinstance(a.get("success_rate"), int | float)]
        return finite_or_none({"learner": learner, "actors": actors,
                               "actors_alive": sum(bool(a.get("alive")) for a in actors),
                               "success_rate": sum(rates) / len(rates) if rates else None})

    def read_checkpoint_index(self) -> dict[str, dict[str, Any]]:
        """The learner's checkpoint list: name -> {path, updates, weights_version, time, sigma_stage}."""
        out = {}
        for name, raw in self.client.hgetall(self.keys.checkpoints).items():
            d = _json(raw)
            if isinstance(d, dict):
                out[_text(name)] = finite_or_none(d)
        return out
