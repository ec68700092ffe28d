"""Agents: TD3 / DDPG learner, risk predictor learner, their networks and the inference policy.

Glossary: ``PolicyNet`` is the TD3 "actor" network; ``InferencePolicy`` is what an acting
process holds (networks only); ``TD3Learner`` / ``RiskPredictorLearner`` own optimisers,
targets and counters. Departures from the paper are commented in ``config.py``.
"""

from crar_common.agents.config import PredictorConfig, TD3Config
from crar_common.agents.networks import FastRiskPredictor, PolicyNet, QNet, RiskPredictorNet
from crar_common.agents.policy import InferencePolicy, to_env_action, to_norm_action
from crar_common.agents.predictor import RiskPredictorLearner, masked_mse
from crar_common.agents.td3 import TD3Learner, compute_td_target, polyak_update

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
