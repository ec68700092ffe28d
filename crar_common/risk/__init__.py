"""CRAR risk modules (Sec. IV-A..C): real risk (eq. 5-7), measurement grid (eq. 8-10),
minimum-score path and corrected action (eq. 11-19), the gate of Algorithm 1 (eq. 13-14) and
the state risk' (eq. 25). Pure numpy."""

from crar_common.risk.config import RiskConfig
from crar_common.risk.correction import (
    corrected_action,
    layer_turns,
    min_score_path,
    wrapped_column_offset,
)
from crar_common.risk.gate import GateResult, RiskCorrector, StateRiskMode, state_risk
from crar_common.risk.measurement import (
    angle_term,
    column_beams,
    column_bearings,
    compute_score_grid,
    score_terms,
)
from crar_common.risk.real_risk import (
    RealRiskTerms,
    compute_real_risk,
    compute_real_risk_norm,
    count_obstacles,
    k_l_rule,
    k_num_rule,
    real_risk_terms,
)

__all__ = [
    "GateResult",
    "RealRiskTerms",
    "RiskConfig",
    "RiskCorrector",
    "StateRiskMode",
    "angle_term",
    "column_beams",
    "column_bearings",
    "compute_real_risk",
    "compute_real_risk_norm",
    "compute_score_grid",
    "corrected_action",
    "count_obstacles",
    "k_l_rule",
    "k_num_rule",
    "layer_turns",
    "min_score_path",
    "real_risk_terms",
    "score_terms",
    "state_risk",
    "wrapped_column_offset",
]
