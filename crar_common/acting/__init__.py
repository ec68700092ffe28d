"""The acting core shared by actors, evaluation, the API and the Python API (see core.py)."""

from crar_common.acting.core import (
    ActResult,
    Observation,
    RobotState,
    act_batch,
    decide_batch,
    initial_state,
    observe_batch,
)
from crar_common.acting.observation import SensorInput, build_observation, obs_dim
from crar_common.acting.params import ActingParams, training_rho_max

__all__ = ["ActResult", "ActingParams", "Observation", "RobotState", "SensorInput", "act_batch",
           "build_observation", "decide_batch", "initial_state", "obs_dim", "observe_batch", "training_rho_max"]
