"""The adder: one robot's steps -> labelled transitions (``RiskLabeler``) -> chunks for a writer.

Acme's adder role. What it produces is one typed transition of ``transition_schema`` (see
``crar_common.replay.memory``), stacked ``chunk_size`` rows at a time; the writer stamps the
weights version and sends. Actors in both wirings use it, so the replay holds the same rows
whether it lives in memory or in Redis.
"""

from __future__ import annotations

import numpy as np

from crar_common.acting.core import ActResult, Observation
from crar_common.replay.memory import RiskLabeler, stack_transitions


class TransitionAdder:
    def __init__(self, n_horizons: int = 3, chunk_size: int = 32):
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        self.labeler = RiskLabeler(n_horizons)
        self.chunk_size = chunk_size
        self._rows: list[dict] = []

    @property
    def pending(self) -> int:
        """Rows waiting for their labels or for a full chunk."""
        return len(self.labeler) + len(self._rows)

    def add(self, o: Observation, res: ActResult, reward: float, next_o: Observation, terminated: bool,
            truncated: bool) -> list[dict[str, np.ndarray]]:
        """Step t: s_t, the executed action, r_t (risk term of eq. 28 included), s_{t+1}. The risk
        label of t+sigma is the real risk of s_{t+sigma} (``next_o.risk_now`` of later steps).
        Returns the chunks completed by this step (each a dict of stacked [n, ...] arrays)."""
        self._rows.extend(self.labeler.push({
            "obs": o.obs, "action": res.action_norm, "reward": np.float32(reward), "next_obs": next_o.obs,
            "terminated": terminated, "truncated": truncated, "scans": o.scans, "feats": o.feats},
            next_o.risk_now))
        out = []
        while len(self._rows) >= self.chunk_size:
            out.append(stack_transitions(self._rows[: self.chunk_size]))
            del self._rows[: self.chunk_size]
        return out

    def flush(self) -> list[dict[str, np.ndarray]]:
        """An interrupted episode or a shutdown: release everything, labels masked past the end."""
        self._rows.extend(self.labeler.flush())
        out = [stack_transitions(self._rows)] if self._rows else []
        self._rows = []
        return out
