"""Replay: the in-memory ring buffer and the per-actor risk labeller."""

from crar_common.replay.memory import (
    ReplayBuffer,
    RiskLabeler,
    TransitionBatch,
    stack_transitions,
    transition_schema,
)

__all__ = [
    "ReplayBuffer",
    "RiskLabeler",
    "TransitionBatch",
    "stack_transitions",
    "transition_schema",
]
