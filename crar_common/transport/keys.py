"""Every Redis key crar uses, namespaced by run id: ``crar:<run_id>:<what>``."""

from __future__ import annotations

import re
from dataclasses import dataclass

_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


@dataclass(frozen=True)
class Keys:
    run_id: str = "default"

    def __post_init__(self):
        if not _RUN_ID.match(self.run_id):
            raise ValueError(f"run id {self.run_id!r}: use 1-64 characters of [A-Za-z0-9_.-]")

    def _k(self, *parts: str) -> str:
        return ":".join(("crar", self.run_id, *parts))

    @property
    def replay(self) -> str:  # stream of transition chunks
        return self._k("replay")

    @property
    def produced(self) -> str:  # hash "actor_id:incarnation" -> transitions that process sent (acknowledged)
        return self._k("produced")

    @property
    def weights(self) -> str:  # hash {version, blob, config_hash}
        return self._k("weights")

    @property
    def learner_status(self) -> str:  # JSON string
        return self._k("learner", "status")

    @property
    def learner_offset(self) -> str:  # last stream id the learner consumed
        return self._k("learner", "offset")

    @property
    def checkpoints(self) -> str:  # hash checkpoint name -> JSON metadata summary
        return self._k("checkpoints")

    @property
    def episodes(self) -> str:  # stream of finished episodes' records (JSON), for the learner's metrics.jsonl
        return self._k("episodes")

    @property
    def actors(self) -> str:  # hash actor_id -> JSON status (with a heartbeat time)
        return self._k("actors")

    @property
    def actor_ids(self) -> str:  # counter handing out actor ids to replicas that were given none
        return self._k("actor_ids")

    def actor_alive(self, actor_id: int | str) -> str:  # expiring heartbeat key
        return self._k("actor", str(actor_id), "alive")

    @property
    def bad_messages(self) -> str:  # counter of undecodable messages seen by the learner
        return self._k("bad_messages")
