"""What the learner and actors wrote to Redis, read for ``/status`` and ``/checkpoints``.

Schema (written by the learner and actor services):
    keys.learner_status   JSON {updates, env_steps, episodes, received, replay_size, sigma_stage,
                          heldout_mse[3], trusted[3], losses{}, updates_per_s, transitions_per_s,
                          policy_lag, weights_version, time, checkpoint}
    keys.actors           hash actor_id -> JSON {actor_id, time, env_steps, episodes, success_rate,
                          k_eta, correction_on, weights_version, pending_rows, sent}
    keys.actor_alive(id)  exists (with a TTL) while that actor is alive
    keys.checkpoints      hash name -> JSON {path, updates, weights_version, time, sigma_stage}
Every read has the client's short socket timeout and no retries: a dead Redis costs one
timeout, and the caller reports it instead of failing.
"""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from crar_common.transport.keys import Keys
from services.api.model import finite_or_none

log = logging.getLogger("crar.api.status")


def make_redis_client(url: str, timeout_s: float):
    import redis
    from redis.backoff import NoBackoff
    from redis.retry import Retry

    return redis.Redis.from_url(url, socket_timeout=timeout_s, socket_connect_timeout=timeout_s,
                                retry=Retry(NoBackoff(), 0), retry_on_timeout=False)


def _json(raw) -> Any:
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except (ValueError, TypeError):
        return None


def _text(raw) -> str:
    return raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)


def read_cluster(client, keys: Keys) -> dict[str, Any]:
    """{learner, actors, actors_alive, success_rate}; raises redis errors (caller reports them)."""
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


def read_checkpoint_index(client, keys: Keys) -> dict[str, dict[str, Any]]:
    """The learner's checkpoint list: name -> {path, updates, weights_version, time, sigma_stage}."""
    out = {}
    for name, raw in client.hgetall(keys.checkpoints).items():
        d = _json(raw)
        if isinstance(d, dict):
            out[_text(name)] = finite_or_none(d)
    return out
