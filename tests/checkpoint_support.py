"""Helpers for tests that need a checkpoint of a given config without training one, and the
README's robot-side ONNX loop bound to an export folder."""

from __future__ import annotations

import re
from pathlib import Path

import torch

from crar_common.agents.policy import InferencePolicy
from crar_common.checkpoint import write_checkpoint
from crar_common.run_config import CRARConfig

ROOT = Path(__file__).resolve().parents[1]


def fresh_checkpoint(cfg: CRARConfig, directory: Path, seed: int = 0, name: str = "ckpt-000000",
                     episode: int = 0, sigma_stage: int = 3,
                     trusted: tuple[bool, bool, bool] = (True, True, False)) -> Path:
    """A checkpoint of ``cfg`` with fresh weights drawn under torch seed ``seed``, written to
    ``directory`` (a checkpoints folder) as ``name``."""
    torch.manual_seed(seed)
    pol = InferencePolicy(cfg.td3, cfg.predictor if cfg.variant.predictor else None, cfg.env.robot)
    meta = {"config": cfg.to_dict(), "config_hash": cfg.hash, "variant": cfg.variant.name, "episode": episode,
            "updates": 0, "env_steps": 0, "weights_version": 1, "sigma_stage": sigma_stage, "trusted": list(trusted)}
    return write_checkpoint(directory, name, pol.state_dict(), meta)


def readme_robot_step(export_dir: Path):
    """The README's robot-side loop (`<!-- onnx-loop -->`) run against ``export_dir``: its ``step``."""
    code = re.search(r"<!-- onnx-loop -->\s*```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S).group(1)
    ns: dict = {}
    exec(code.replace('d = "export"', f'd = {str(export_dir)!r}'), ns)  # noqa: S102 - our own README
    return ns["step"]
