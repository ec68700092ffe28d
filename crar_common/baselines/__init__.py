"""Non-learned policies: ORCA (pyrvo) and simple sanity baselines."""

from crar_common.baselines.orca import ORCAPolicy, holonomic_to_unicycle
from crar_common.baselines.simple import GoalSeekPolicy, RandomPolicy, StopPolicy

BUILTIN = {"orca": ORCAPolicy, "goal": GoalSeekPolicy, "random": RandomPolicy, "stop": StopPolicy}

__all__ = ["BUILTIN", "GoalSeekPolicy", "ORCAPolicy", "RandomPolicy", "StopPolicy", "holonomic_to_unicycle"]
