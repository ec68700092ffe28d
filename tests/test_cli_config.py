"""One source of truth for settings: CLI defaults come from the config dataclasses."""

from __future__ import annotations

import inspect

from crar_common.run_config import VARIANTS, TrainConfig
from services.api.settings import APISettings
from services.cli import train_cmd
from services.settings import CommonSettings, SettingsBase


def _default(param):
    d = param.default
    return getattr(d, "default", d)


def test_train_options_default_to_the_train_config():
    t = TrainConfig()
    params = inspect.signature(train_cmd).parameters
    checked = 0
    for name, p in params.items():
        if hasattr(t, name):
            # either the config's value, or None meaning "the config's value"
            assert _default(p) in (getattr(t, name), None), name
            checked += 1
    assert checked >= 7  # scene, episodes, seed, utd, eval_every, checkpoint_every, torch_threads
    assert _default(params["variant"]) in VARIANTS


def test_every_process_shares_one_settings_base():
    assert issubclass(APISettings, SettingsBase) and issubclass(CommonSettings, SettingsBase)
    t, api = TrainConfig(), APISettings(checkpoint="models/crar-s0")
    assert (api.seed, api.scene, api.utd) == (t.seed, t.scene, t.utd)
    assert api.algorithm_config().hash == CommonSettings().algorithm_config().hash
