"""``crar export --onnx DIR``: the policy and the risk predictor as ONNX files, with the constants
a robot needs to build their inputs (``constants.json``), for robots that run onnxruntime and
numpy only. The graphs are the torch networks; they agree with the NumPy kernels of ``/act`` and
``crar eval`` to 1e-5 (tests check it on real scans).

Files:
    policy.onnx           obs float32[B, obs_dim] -> a_n float32[B, 2] in [-1, 1]
    risk_predictor.onnx   scans float32[B, 3, n_beams] metres (t-2, t-1, t), feats float32[B, 6]
                          -> risk' float32[B, 3] in [0, 1] at t+1..t+3 (only for variants with one)
    constants.json        observation slots, sensor limits, rho_max, action scaling, trusted
                          horizons, the variant's state-risk mode, and the real-risk note
    laser.py              the acting core's LiDAR resampler (numpy only): a robot with another
                          LiDAR turns its LaserScan into the policy's 180 beams with it
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from torch import nn

from crar_common import checkpoint as ckpt
from crar_common.acting import laser
from crar_common.acting.observation import N_FEATS, OMEGA, PHI, RHO, RISK, V, obs_dim, slot
from crar_common.agents.policy import InferencePolicy
from crar_common.models import load_model


class _ClippedPredictor(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, scans, feats):
        return self.net(scans, feats).clamp(0.0, 1.0)


def export_onnx(checkpoint: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """Write the ONNX files and constants.json for a checkpoint; returns their paths."""
    model = load_model(checkpoint)
    params, meta = model.params, model.meta
    cfg = params.cfg
    robot = cfg.env.robot
    pol = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, robot)
    pol.load_state_dict(ckpt.load_weights(Path(meta["path"])))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"policy": out / "policy.onnx", "constants": out / "constants.json"}
    n_obs = obs_dim(robot)
    _export(pol.net.eval(), (torch.zeros(1, n_obs),), files["policy"], ["obs"], ["action"])
    if pol.predictor is not None:
        files["risk_predictor"] = out / "risk_predictor.onnx"
        _export(_ClippedPredictor(pol.predictor.eval()), (torch.zeros(1, 3, robot.n_beams), torch.zeros(1, N_FEATS)),
                files["risk_predictor"], ["scans", "feats"], ["risk"])
    consts = {
        "source": str(meta["path"]), "variant": cfg.variant.name, "config_hash": cfg.hash,
        "obs_dim": n_obs, "slots": {name: slot(i, robot) for name, i in
                                    (("rho", RHO), ("phi", PHI), ("v", V), ("omega", OMEGA), ("risk", RISK))},
        "n_sectors": robot.n_sectors, "past_frames": robot.past_frames, "n_alpha": robot.n_alpha,
        "sector_pool": robot.sector_pool, "n_beams": robot.n_beams,
        "l_min": robot.l_min, "l_max": robot.l_max, "rho_max": params.rho_max,
        "v_max": robot.v_max, "omega_max": robot.omega_max, "dt": robot.dt,
        "trusted": list(params.trusted), "state_risk": cfg.variant.state_risk,
        "action": "v = (a[0] + 1) / 2 * v_max; omega = a[1] * omega_max",
        "observation": "sectors = the sector_pool ('mean', eq. 3, or 'min') of n_alpha consecutive clipped beams / l_max, for the scan at t, then "
                       "(past_frames of them) at t-1 and t-2, each in its own block of n_sectors; rho' = min(1, rho / rho_max); "
                       "phi' = phi / pi; v' = clip(v / v_max, 0, 1); omega' = clip(omega / omega_max, -1, 1); "
                       "risk' = the farthest trusted horizon's prediction (state_risk 'predicted'), else 0 "
                       "(the real risk of eq. 5-7 is not exported: leave 0 or compute it with crar_common.risk)",
    }
    files["constants"].write_text(json.dumps(consts, indent=1))


    files["laser"] = out / "laser.py"  # the same file the engine runs: numpy is all it needs
    shutil.copyfile(laser.__file__, files["laser"])
    return files


def _export(module: nn.Module, args: tuple, path: Path, inputs: list[str], outputs: list[str]) -> None:
    axes = {name: {0: "batch"} for name in inputs + outputs}
    with torch.no_grad():
        torch.onnx.export(module, args, str(path), input_names=inputs, output_names=outputs,
                          dynamic_axes=axes, dynamo=False, opset_version=17)
