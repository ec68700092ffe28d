"""Agents: TD3 / DDPG learner, risk predictor learner, their networks and the inference policy.

Glossary: ``PolicyNet`` is the TD3 "actor" network; ``InferencePolicy`` is what an acting
process holds (networks only); ``TD3Learner`` / ``RiskPredictorLearner`` own optimisers,
targets and counters. Departures from the paper are commented in ``config.py``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# the configs need no torch; the rest is imported on first use, so that reading a config (the
# `crar` CLI's defaults, a container healthcheck) does not pay torch's 2-4 s import
from crar_common.agents.config import PredictorConfig, TD3Config

_LAZY = {
    "FastRiskPredictor": "networks", "PolicyNet": "networks", "QNet": "networks", "RiskPredictorNet": "networks",
    "InferencePolicy": "policy", "to_env_action": "policy", "to_norm_action": "policy",
    "RiskPredictorLearner": "predictor", "masked_mse": "predictor",
    "TD3Learner": "td3", "compute_td_target": "td3", "polyak_update": "td3",
}

if TYPE_CHECKING:
    from crar_common.agents.networks import FastRiskPredictor, PolicyNet, QNet, RiskPredictorNet
    from crar_common.agents.policy import InferencePolicy, to_env_action, to_norm_action
    from crar_common.agents.predictor import RiskPredictorLearner, masked_mse
    from crar_common.agents.td3 import TD3Learner, compute_td_target, polyak_update


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f"crar_common.agents.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "FastRiskPredictor",
    "InferencePolicy",
    "PolicyNet",
    "PredictorConfig",
    "QNet",
    "RiskPredictorLearner",
    "RiskPredictorNet",
    "TD3Config",
    "TD3Learner",
    "compute_td_target",
    "masked_mse",
    "polyak_update",
    "to_env_action",
    "to_norm_action",
]
