"""Replay with two transports behind one contract: in memory (local mode, tests) and Redis.

Writer side (actors): ``add_batch(batch)`` queues a chunk and ``flush()`` sends what it can.
Source side (learner): ``poll()`` ingests new chunks into a local sampling buffer, ``sample()``
draws from it, ``len()`` is its size, ``received`` counts transitions ever ingested.

Redis layout: one stream ``crar:<run>:replay`` of chunk messages (field ``d``), capped at the
replay capacity (MAXLEN ~ capacity / chunk size). The learner persists the last stream id it
consumed; a restarted learner re-reads the stream up to that id to rebuild its buffer and goes on
from there, so nothing retained in Redis is lost. Each chunk carries (actor id, sequence number):
a resend after a dropped reply is recognised and skipped, so counts match exactly.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Mapping

import numpy as np

from crar_common.replay.memory import ReplayBuffer, TransitionBatch
from crar_common.transport.codec import DecodeError, decode_chunk, encode_chunk
from crar_common.transport.keys import Keys

log = logging.getLogger(__name__)


class InMemoryReplay:
    """Both sides in one object (local single-process mode and the contract tests)."""

    def __init__(self, capacity: int, config_hash: str = ""):
        self.buffer = ReplayBuffer(capacity)
        self.config_hash = config_hash
        self._queued: deque[dict] = deque()
        self.received = 0
        self.sent = 0

    # writer
    def add_batch(self, batch: Mapping[str, np.ndarray], weights_version: int = 0) -> None:
        self._queued.append({**batch, "weights_version": np.full(len(batch["reward"]), weights_version)})

    def flush(self) -> bool:
        return True

    @property
    def pending_rows(self) -> int:
        return 0

    # source
    def poll(self, block_ms: int = 0) -> int:
        n = 0
        while self._queued:
            b = self._queued.popleft()
            self.buffer.add_batch(b)
            n += len(b["reward"])
        self.received += n
        self.sent += n
        return n

    def sample(self, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        return self.buffer.sample(batch_size, rng)

    def __len__(self) -> int:
        return len(self.buffer)


class RedisReplayWriter:
    """Actor side: encodes chunks, keeps unsent ones in a bounded queue, sends them in a pipeline.

    ``flush()`` never raises on a lost connection: it returns False and keeps the chunks; callers
    stop collecting while ``full`` and retry with backoff. Nothing within the bound is lost.
    """

    def __init__(self, client, keys: Keys, config_hash: str, actor_id: int, capacity: int,
                 chunk_size: int = 32, max_pending_rows: int = 20_000):
        self.client, self.keys, self.config_hash = client, keys, config_hash
        self.actor_id = actor_id
        self.maxlen = max(1, capacity // chunk_size)
        self.max_pending_rows = max_pending_rows
        self._pending: deque[tuple[int, bytes]] = deque()
        self._pending_rows = 0
        # sequence numbers start from the wall clock so a restarted actor with the same id keeps
        # counting upwards (the learner skips seq <= the last one seen from that actor)
        self.seq = time.time_ns() // 1_000
        self.sent = 0  # transitions acknowledged by Redis
        self.failures = 0

    def add_batch(self, batch: Mapping[str, np.ndarray], weights_version: int = 0) -> None:
        self.seq += 1
        n = len(batch["reward"])
        self._pending.append((n, encode_chunk(batch, self.config_hash, weights_version, self.actor_id, self.seq)))
        self._pending_rows += n

    @property
    def pending_rows(self) -> int:
        return self._pending_rows

    @property
    def full(self) -> bool:
        return self._pending_rows >= self.max_pending_rows

    def flush(self) -> bool:
        """Send every queued chunk; True when the queue is empty afterwards."""
        import redis

        while self._pending:
            batch = list(self._pending)[:64]
            rows = sum(n for n, _ in batch)
            try:
                pipe = self.client.pipeline(transaction=False)
                for _, blob in batch:
                    pipe.xadd(self.keys.replay, {"d": blob}, maxlen=self.maxlen, approximate=True)
                pipe.hincrby(self.keys.produced, str(self.actor_id), rows)
                pipe.execute()
            except (redis.RedisError, OSError) as e:  # down, timed out, OOM, read-only replica
                self.failures += 1
                if self.failures == 1 or self.failures % 50 == 0:
                    log.warning("replay send failed (%s); %d transitions held", e, self._pending_rows)
                return False
            for _ in batch:
                self._pending.popleft()
            self._pending_rows -= rows
            self.sent += rows
        self.failures = 0
        return True


class RedisReplaySource:
    """Learner side: reads the stream from a persisted offset into a local ReplayBuffer."""

    def __init__(self, client, keys: Keys, capacity: int, config_hash: str, offset: str = "0-0",
                 heldout: ReplayBuffer | None = None, heldout_every: int = 20):
        self.client, self.keys, self.config_hash = client, keys, config_hash
        self.buffer = ReplayBuffer(capacity)
        # rows whose (chunk seq + row) % heldout_every == 0 go to `heldout` (the predictor's
        # curriculum is measured on data neither learner trains on)
        self.heldout, self.heldout_every = heldout, heldout_every
        self.offset = offset
        self.received = 0
        self.bad = 0
        self.duplicates = 0
        self.last_seq: dict[int, int] = {}
        self.new_versions: list[int] = []  # weights version of each chunk since the consumer last took them

    def _ingest(self, entries) -> int:
        n = 0
        for entry_id, fields in entries:
            self.offset = entry_id.decode() if isinstance(entry_id, bytes) else entry_id
            blob = fields.get(b"d", fields.get("d"))
            try:
                chunk = decode_chunk(blob, self.config_hash)
            except DecodeError as e:
                self.bad += 1
                log.warning("skipping replay message %s: %s", self.offset, e)
                continue
            if chunk.seq <= self.last_seq.get(chunk.actor_id, 0):
                self.duplicates += 1
                continue
            self.last_seq[chunk.actor_id] = chunk.seq
            if self.heldout is not None:
                held = (chunk.seq + np.arange(len(chunk))) % self.heldout_every == 0
                if held.any():
                    self.heldout.add_batch({k: v[held] for k, v in chunk.data.items()})
                if (~held).any():
                    self.buffer.add_batch({k: v[~held] for k, v in chunk.data.items()})
            else:
                self.buffer.add_batch(chunk.data)
            self.new_versions.append(chunk.weights_version)
            del self.new_versions[:-4096]
            n += len(chunk)
        return n

    def rebuild(self, upto: str) -> int:
        """Re-read the retained stream up to and including id ``upto`` (a restarted learner)."""
        start, n = "-", 0
        while True:
            entries = self.client.xrange(self.keys.replay, min=start, max=upto, count=512)
            if not entries:
                break
            n += self._ingest(entries)
            last = entries[-1][0]
            last = last.decode() if isinstance(last, bytes) else last
            start = "(" + last
            if last == upto:
                break
        self.offset = upto
        return n

    def poll(self, block_ms: int = 0, max_entries: int = 512) -> int:
        resp = self.client.xread({self.keys.replay: self.offset}, count=max_entries,
                                 block=block_ms if block_ms > 0 else None)
        n = 0
        for _stream, entries in resp or []:
            n += self._ingest(entries)
        self.received += n
        return n

    def sample(self, batch_size: int, rng: np.random.Generator) -> TransitionBatch:
        return self.buffer.sample(batch_size, rng)

    def __len__(self) -> int:
        return len(self.buffer)

    def stream_length(self) -> int:
        return int(self.client.xlen(self.keys.replay))


def backoff_delays(base: float = 0.1, cap: float = 2.0):
    """0.1, 0.2, 0.4 ... capped: the reconnect schedule."""
    d = base
    while True:
        yield d
        d = min(cap, d * 2)


def wait_for_redis(client, timeout_s: float = 30.0) -> bool:
    import redis

    deadline = time.monotonic() + timeout_s
    for d in backoff_delays():
        try:
            return bool(client.ping())
        except (redis.ConnectionError, redis.TimeoutError, OSError):
            if time.monotonic() + d > deadline:
                return False
            time.sleep(d)
    return False
