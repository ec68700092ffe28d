"""The whole algorithm config of a run (env, risk, TD3, predictor, variant, training loop).

One frozen object, hashed: actors, learner and API refuse weights made under another hash.
Variants differ only in `VariantConfig`; every other value is identical across methods.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any, get_type_hints

from pydantic import TypeAdapter, ValidationError

from crar_common.agents.config import PredictorConfig, TD3Config
from crar_common.config import (
    EnvConfig,
    added_field,
    config_hash,
    from_dict,
    register_config,
    to_dict,
)
from crar_common.risk.config import RiskConfig
from crar_common.scenes.families import TRAINING_SPEC


@register_config
@dataclass(frozen=True)
class VariantConfig:
    """Which CRAR parts a method uses (Table III/IV; docs/PAPER_READING.md, readings 11-12)."""

    name: str = "crar"
    algo: str = "td3"  # td3 | ddpg
    predictor: bool = True  # train and use the risk prediction network
    state_risk: str = "predicted"  # risk' in the state: predicted | instantaneous | none (eq. 25)
    risk_reward: bool = True  # the -e^{-sigma} r_risk term of eq. (28)
    correction: bool = True  # the Risk Correction module with its k_eta gate (Algorithm 1)
    approximation: str = ""  # non-empty for methods the paper does not define (SESN, O-TD3)


VARIANTS: dict[str, VariantConfig] = {
    "crar": VariantConfig(),
    # baselines: no predictor, no risk reward, no correction (Sec. V-A-4 note)
    "td3": VariantConfig("td3", "td3", False, "none", False, False),
    "ddpg": VariantConfig("ddpg", "ddpg", False, "none", False, False),
    # ablations, Table IV
    "crar-rc": VariantConfig("crar-rc", state_risk="none"),  # no risk in the state
    "crar-rs": VariantConfig("crar-rs", correction=False),  # no risk correction
    "crar-sc": VariantConfig("crar-sc", state_risk="instantaneous"),  # instantaneous risk in the state
    "crar-d": VariantConfig("crar-d", algo="ddpg"),  # DDPG instead of TD3
    # labelled approximations: the paper cites these but does not describe them
    "sesn": VariantConfig("sesn", "td3", False, "instantaneous", True, False,
                          approximation="SESN approximated as TD3 with the instantaneous real risk in the "
                                        "state and the risk reward; no predictor, no correction"),
    "o-td3": VariantConfig("o-td3", "td3", False, "none", False, True,
                           approximation="O-TD3 approximated as TD3 with the risk correction gated by the "
                                         "instantaneous real risk only (sigma = 0); no predictor, no risk state"),
}


@register_config
@dataclass(frozen=True)
class TrainConfig:
    """The local / distributed training loop. Chosen values; see docs/DECISIONS.md."""

    scene: str = "train"
    episodes: int = 1000  # Sec. V: 1,000 episodes per method
    seed: int = 0
    replay_capacity: int = 200_000
    warmup_steps: int = 2_000  # uniform random actions before the policy acts
    learning_starts: int = 1_000  # transitions in replay before updates begin
    utd: float = 1.0  # learner updates per env step: TD3's convention (docs/DECISIONS.md)
    eval_every: int = 50  # episodes between periodic evaluations
    eval_scene: str = "test1"
    eval_episodes: int = 10
    eval_seed: int = 1000  # validation seeds, disjoint from the test seed 0
    checkpoint_every: int = 25  # episodes
    keep_last: int = 3
    torch_threads: int = 2
    # a curriculum on the generated training worlds' density (docs/DECISIONS.md): over an actor's
    # first density_ramp_episodes episodes the upper bound of the blocked floor share a world is
    # drawn with rises linearly from density_ramp_start to the spec's own (20 %); 0 = off
    density_ramp_episodes: int = added_field(0)
    density_ramp_start: float = added_field(0.06)

    def density_max(self, episode: int) -> float | None:
        """The cap on a drawn training world's density in an actor's episode ``episode``
        (0-based), or None when there is no curriculum or it has ended."""
        if self.density_ramp_episodes <= 0 or episode >= self.density_ramp_episodes:
            return None
        lo, hi = self.density_ramp_start, TRAINING_SPEC.density[1]  # lo <= hi (__post_init__)
        return lo + (hi - lo) * episode / self.density_ramp_episodes

    def __post_init__(self) -> None:
        if self.density_ramp_episodes < 0 or not 0.0 < self.density_ramp_start <= TRAINING_SPEC.density[1]:
            raise ValueError(f"TrainConfig: density_ramp_episodes must be >= 0 and density_ramp_start in "
                             f"(0, {TRAINING_SPEC.density[1]}]")


@register_config
@dataclass(frozen=True)
class CRARConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    risk: RiskConfig = field(default_factory=RiskConfig)
    td3: TD3Config = field(default_factory=TD3Config)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    variant: VariantConfig = field(default_factory=VariantConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        """The sensor and action limits belong to ``env.robot`` (Table I); the copies the risk
        modules, the predictor, the networks and the reward read are derived from it here, so
        a config for another LiDAR or robot is consistent by construction. A value that already
        agrees (within float rounding) is left as stored, so existing configs keep their hash."""
        r = self.env.robot
        risk = _agree(self.risk, n_beams=r.n_beams, l_min=r.l_min, l_max=r.l_max, v_max=r.v_max,
                      omega_max=r.omega_max, dt=r.dt, body_radius=r.radius)
        reward = _agree(self.env.reward, l_crit=risk.l_crit)  # eq. (7), (32): one l_crit = k_crit * l_max
        object.__setattr__(self, "risk", risk)
        object.__setattr__(self, "env", _agree(self.env, reward=reward))
        object.__setattr__(self, "predictor", _agree(self.predictor, n_beams=r.n_beams, l_max=r.l_max))
        object.__setattr__(self, "td3", _agree(self.td3, obs_dim=r.obs_dim))

    @property
    def hash(self) -> str:
        return config_hash(self)

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CRARConfig:
        return from_dict(cls, d)


def _agree(obj, **want):
    """``obj`` with the given fields set, keeping the stored value where it already agrees."""
    diff = {k: v for k, v in want.items() if not _close(getattr(obj, k), v)}
    return replace(obj, **diff) if diff else obj


def _close(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b)))
    return a == b


def make_config(variant: str = "crar", **train_overrides) -> CRARConfig:
    """The config of a named variant, identical to every other variant but for `VariantConfig`."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
    v = VARIANTS[variant]
    td3 = TD3Config.ddpg() if v.algo == "ddpg" else TD3Config()
    return CRARConfig(td3=td3, variant=v, train=replace(TrainConfig(), **train_overrides))


SECTIONS = ("env", "risk", "td3", "predictor", "train")  # what a settings file or CRAR_<SECTION>__<KEY> sets

# Named starting points of a run's config, as nested overrides of the dataclass defaults:
# - "paper": the faithful reading (the fixed training hall, goals scaled by its 72.1 m diagonal,
#   validation on test env 1); the record of docs/results-paper.md.
# - "general": what `./run.sh train` trains and what the shipped `models/crar` and `models/td3`
#   were trained under (the paper profile's shipped models are in `models/paper/`): a new generated
#   factory world every episode (crar_common.scenes.families), the goal distance seen up to a 10 m horizon
#   (rho' = min(rho, 10 m) / 10 m, eq. 22 with rho_max = 10 m: every distance a robot may be
#   given lies in the trained range), and checkpoints selected on 100 held-out validation worlds
#   (standard error <= 0.03 at SR >= 0.9), never on a test scene. docs/DECISIONS.md says why.
PROFILES: dict[str, dict[str, dict[str, Any]]] = {
    "paper": {},
    "general": {
        # sector_pool "min": each LiDAR sector its nearest return instead of eq. (3)'s mean; CRAR seeds
        # 1-3 at 600 episodes, min against mean: validation 0.82 against 0.78 and `unseen` 0.79 against
        # 0.74 (docs/DECISIONS.md, "the policy's LiDAR sectors")
        "env": {"rho_max": 10.0, "robot": {"sector_pool": "min"}},
        # utd 0.25: validation SR against training wall time for UTD 1 / 0.5 / 0.25, same seed, on a
        # 2-core CPU (tools/budget_curves.py, docs/DECISIONS.md "Training loop"): the SR follows the
        # env steps, not the updates, and 0.25 takes 4x as many env steps per minute as 1
        "train": {"scene": "generated", "eval_scene": "validation", "eval_episodes": 100, "eval_every": 100,
                  "utd": 0.25},
        # eq. (5)-(7)'s l_crit term and eq. (15) over dt, the paper's values, chosen against the "reach"
        # term and the literal eq. (15) by bench/bench_correction.py and bench/bench_reward_share.py
        # (docs/DECISIONS.md, "Reach: the risk scale and eq. (15)")
        "risk": {"l_leng_mode": "l_crit", "omega_per": "step"},
    },
}
DEFAULT_PROFILE = "general"


def profile_of(config: Mapping[str, Any]) -> str | None:
    """The profile whose training worlds a stored config (a meta.json's or config.json's
    ``config``) trains on: ``paper`` for the fixed training hall, ``general`` for generated worlds;
    None for any other training scene. The worlds tell the profiles apart; budget settings such as
    the UTD may be set otherwise in either."""
    scene = (config.get("train") or {}).get("scene", TrainConfig.scene)
    for name, over in PROFILES.items():
        if over.get("train", {}).get("scene", TrainConfig.scene) == scene:
            return name
    return None


def profile_overrides(profile: str) -> dict[str, dict[str, Any]]:
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {', '.join(PROFILES)}")
    return PROFILES[profile]


def _merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def build_config(variant: str = "crar", overrides: Mapping[str, Any] | None = None,
                 profile: str = "paper") -> CRARConfig:
    """``make_config(variant)`` under a profile (``PROFILES``), with nested overrides on top
    ``{section: {field: value}}``, e.g.
    ``{"td3": {"batch_size": 256}, "env": {"robot": {"v_max": 1.5}}}``: the one way every entry
    point (local training, the services, the API, the reproduction) builds a run's config. Values
    are coerced to the field's type ("256" -> 256, as environment variables arrive); an unknown
    section or field is a ValueError naming it."""
    overrides = _merge(profile_overrides(profile), overrides or {})
    unknown = sorted(set(overrides) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown config section {unknown[0]!r}; sections: {', '.join(SECTIONS)}")
    cfg = make_config(variant)
    parts = {name: _override(getattr(cfg, name), overrides[name], name)
             for name in SECTIONS if overrides.get(name)}
    return replace(cfg, **parts) if parts else cfg  # CRARConfig.__post_init__ derives the copies again


def with_fields(obj: Any, pairs: list[str], where: str) -> Any:
    """``obj`` (a config dataclass) with "key=value" strings applied, each typed as its field the
    way CRAR_ variables are; ValueError names an unknown key or a bad value (the benches' --set)."""
    return _override(obj, dict(p.split("=", 1) for p in pairs), where) if pairs else obj


def _override(obj: Any, values: Mapping[str, Any], where: str) -> Any:
    if not isinstance(values, Mapping):
        raise ValueError(f"config {where}: expected a table of fields, got {values!r}")
    hints = get_type_hints(type(obj))
    names = {f.name for f in fields(obj)}
    new = {}
    for key, value in values.items():
        if key not in names:
            raise ValueError(f"unknown config key {where}.{key}; {where} has {', '.join(sorted(names))}")
        current = getattr(obj, key)
        if is_dataclass(current) and isinstance(value, Mapping):
            new[key] = _override(current, value, f"{where}.{key}")
            continue
        try:
            new[key] = TypeAdapter(hints[key]).validate_python(value)
        except ValidationError as e:
            raise ValueError(f"config {where}.{key}: {e.errors()[0]['msg']} (got {value!r})") from None
    return replace(obj, **new) if new else obj
