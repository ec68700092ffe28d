"""Weight store: versioned policy + predictor weights with the curriculum state.

``publish(tensors, **meta) -> version``; ``fetch_if_newer(version) -> WeightsBlob | None``.
Weights whose config hash differs from the consumer's are refused (logged, counted, not loaded).
"""

from __future__ import annotations

import logging

import torch

from crar_common.transport.codec import DecodeError, WeightsBlob, decode_weights, encode_weights
from crar_common.transport.keys import Keys

log = logging.getLogger(__name__)


class InMemoryWeightStore:
    def __init__(self, config_hash: str):
        self.config_hash = config_hash
        self._blob: bytes | None = None
        self.version = 0
        self.refused = 0
        self.floor = 0  # a resumed publisher's last version: versions never go back

    def publish(self, tensors: dict[str, torch.Tensor], **meta) -> int:
        self.version = max(self.version, self.floor) + 1
        self._blob = encode_weights(tensors, self.version, self.config_hash, **meta)
        return self.version

    def put_blob(self, blob: bytes, version: int) -> None:
        self._blob, self.version = blob, version

    def fetch_if_newer(self, version: int) -> WeightsBlob | None:
        if self._blob is None or self.version <= version:
            return None
        return _decode_or_refuse(self, self._blob)


def _decode_or_refuse(store, blob: bytes) -> WeightsBlob | None:
    try:
        return decode_weights(blob, store.config_hash)
    except DecodeError as e:
        store.refused += 1
        if store.refused == 1 or store.refused % 100 == 0:
            log.error("refusing weights: %s", e)
        return None


class RedisWeightStore:
    """Hash ``crar:<run>:weights`` = {version, config_hash, blob}; the version is a counter."""

    def __init__(self, client, keys: Keys, config_hash: str):
        self.client, self.keys, self.config_hash = client, keys, config_hash
        self.refused = 0
        # the publisher's last version: versions never go back, even if Redis lost the counter
        # (flushed, or restarted without persistence), so consumers never ignore new weights
        self.floor = 0

    def publish(self, tensors: dict[str, torch.Tensor], **meta) -> int:
        version = int(self.client.hincrby(self.keys.weights, "next", 1))
        if version <= self.floor:
            version = self.floor + 1
            self.client.hset(self.keys.weights, "next", version)
        self.floor = version
        blob = encode_weights(tensors, version, self.config_hash, **meta)
        self.client.hset(self.keys.weights, mapping={"version": version, "config_hash": self.config_hash,
                                                     "blob": blob})
        return version

    def latest_version(self) -> int:
        v = self.client.hget(self.keys.weights, "version")
        return int(v) if v is not None else 0

    def fetch_if_newer(self, version: int) -> WeightsBlob | None:
        if self.latest_version() <= version:
            return None
        blob = self.client.hget(self.keys.weights, "blob")
        return None if blob is None else _decode_or_refuse(self, blob)
