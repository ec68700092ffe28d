"""The batched real risk of eq. (5)-(7) (``real_risk_norms_from_parts``, what the acting core
runs for a batch) gives exactly the values of the per-robot ``real_risk_norm_from_parts``."""

from __future__ import annotations

import numpy as np
import pytest

from crar_common.risk.config import RiskConfig
from crar_common.risk.real_risk import real_risk_norm_from_parts, real_risk_norms_from_parts


@pytest.mark.parametrize("cfg", [RiskConfig(), RiskConfig(l_leng_mode="reach"),
                                 RiskConfig(l_leng_mode="reach", l_reach=1.5, n_obst_max=4)],
                         ids=["l_crit", "reach", "reach-short"])
def test_batch_equals_one_at_a_time_bit_for_bit(cfg):
    rng = np.random.default_rng(0)
    n = 4000
    # min ranges over the whole sensor span, with the edges exactly: the floor, l_crit, l_reach, l_max
    min_l = np.concatenate([rng.uniform(0.0, 3.6, n - 8),
                            [cfg.l_leng_floor, cfg.l_crit, cfg.l_reach, cfg.l_max, 0.0, 0.12, 0.59999, 0.60001]])
    n_obst = rng.integers(0, cfg.n_obst_max + 4, n)  # 0, 1 and beyond the cap included
    mu = rng.uniform(0.0, 1.0, n)
    parts = np.stack([mu, n_obst.astype(np.float64), min_l], axis=1)
    got = real_risk_norms_from_parts(parts, cfg)
    want = np.array([real_risk_norm_from_parts(float(m), int(k), float(dist), cfg) for m, k, dist in parts])
    assert got.dtype == np.float64
    assert np.array_equal(got, want)  # not allclose: the acting core's answers must not move


def test_hand_values():
    """Two rows computed by hand with the default constants (risk_max 5, l_crit 0.6, floor 0.2,
    k_l_base 0.3, k_l_gain 1, k_num_base 0.05, k_num_gain 0.1): open space with mu_area 0.2 and one
    obstacle gives 0.2 / 5; mu_area 0.5, 4 obstacles, min range 0.4 m gives k_l = 0.3 * (1 + 0.2 /
    0.4) = 0.45, l_leng = 0.45 / 0.4 = 1.125, n_o = 0.05 * 1.3 * 3 = 0.195: (0.5 + 1.125 + 0.195) / 5."""
    got = real_risk_norms_from_parts(np.array([[0.2, 1.0, 3.0], [0.5, 4.0, 0.4]]), RiskConfig())
    np.testing.assert_allclose(got, [0.2 / 5.0, (0.5 + 1.125 + 0.195) / 5.0], rtol=1e-12)
