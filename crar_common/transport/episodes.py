"""Finished episodes over Redis: actors append each episode's record to a stream, the learner
reads them in order and writes the run's `metrics.jsonl` and TensorBoard (training/episode_log.py),
the same files local training writes.

    keys.episodes   stream, one entry per finished episode: {"r": JSON record}, capped at MAXLEN

Records are metrics, not training data: a record that cannot be sent within the actor's small
pending queue is dropped with a warning (the transitions themselves never are).
"""

from __future__ import annotations

import json
import logging
from collections import deque
from typing import Any

from crar_common.transport.keys import Keys

log = logging.getLogger(__name__)
MAXLEN = 100_000  # about the records of 100 runs of 1,000 episodes: older ones are trimmed


class RedisEpisodeSink:
    """Actor side: `__call__(record)` appends it (and any held back while Redis was away)."""

    def __init__(self, client, keys: Keys, max_pending: int = 1000):
        self.client, self.keys = client, keys
        self.pending: deque[str] = deque(maxlen=max_pending)
        self.dropped = 0

    def __call__(self, record: dict[str, Any]) -> None:
        if len(self.pending) == self.pending.maxlen:
            self.dropped += 1
            log.warning("episode records: %d dropped while Redis was away (metrics only)", self.dropped)
        self.pending.append(json.dumps(record, default=float))
        self.flush()

    def flush(self) -> None:
        """Send what is held back; what Redis refuses stays for the next call."""
        try:
            while self.pending:
                self.client.xadd(self.keys.episodes, {"r": self.pending[0]}, maxlen=MAXLEN, approximate=True)
                self.pending.popleft()
        except Exception as e:  # Redis away: kept for the next episode
            log.debug("episode record not sent yet: %s", e)


class RedisEpisodeSource:
    """Learner side: `poll()` returns the records after `offset`, in stream order."""

    def __init__(self, client, keys: Keys, offset: str = "0-0"):
        self.client, self.keys, self.offset = client, keys, offset

    def poll(self, count: int = 500) -> list[dict[str, Any]]:
        got = self.client.xread({self.keys.episodes: self.offset}, count=count)
        out = []
        for _, entries in got or []:
            for eid, fields in entries:
                self.offset = eid.decode() if isinstance(eid, bytes) else eid
                raw = fields.get(b"r", fields.get("r"))
                try:
                    out.append(json.loads(raw))
                except (TypeError, ValueError):
                    log.warning("undecodable episode record %s skipped", self.offset)
        return out
