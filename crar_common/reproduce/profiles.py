"""What a reproduction trains and evaluates: the budget profiles of `crar reproduce`.

Every method is trained with the same `TrainConfig` overrides (episodes, UTD, batch, width and
all the rest are identical across methods; only `VariantConfig` differs, see `run_config`).
The full profile's budget is chosen to fit about 2 hours of this 2-core machine (docs/results.md
gives the measured times); `quick` runs the whole pipeline on a toy budget (CI runs it), `tiny`
is the test suite's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

# Table III / V methods, Table IV ablations (run_config.VARIANTS names)
MAIN_METHODS = ("crar", "td3", "ddpg", "sesn", "o-td3")
ABLATIONS = ("crar-rc", "crar-rs", "crar-sc", "crar-d")
ALL_METHODS = MAIN_METHODS + ABLATIONS
EVAL_SCENES = ("test1", "test2", "density0", "density5", "density10")
# where the models a reproduction exports ship (`crar reproduce --export models/paper`) and where its
# figures find them: every profile here trains under the run config's `paper` profile (the fixed
# hall); `models/` itself ships the `general` profile's
PAPER_MODELS = Path("models") / "paper"


@dataclass(frozen=True)
class Profile:
    name: str
    # training: identical for every method
    episodes: int
    seeds: dict[str, tuple[int, ...]]  # method -> training seeds
    train_overrides: dict = field(default_factory=dict)  # TrainConfig fields beyond episodes/seed
    # evaluation: 100 seeded episodes of each scene with test seed 0 (never the validation seeds)
    eval_episodes: int = 100
    eval_seed: int = 0
    eval_scenes: tuple[str, ...] = EVAL_SCENES
    # the ablations are evaluated where the paper reports them (Table IV: test env 1 and 2)
    ablation_scenes: tuple[str, ...] = ("test1", "test2")
    checkpoint: str = "last"  # which checkpoint of a run the tables evaluate: last | best
    # Table II
    overhead_steps: int = 2000
    overhead_updates: int = 50
    # Figure 7: one episode of a 10-pedestrian / 20-obstacle scene
    trajectory_scene: str = "density10"
    trajectory_index: int = 0
    workers: int = 2  # training / evaluation processes side by side (one torch thread each)
    # the other checkpoint of each run, evaluated too and reported beside the tables ("" for none)
    also_checkpoint: str = ""
    # job order: "slow-first" (predictor-carrying variants first: the shortest total wall time) or
    # "headline-first" (CRAR and TD3 seeds interleaved, then DDPG, then the rest by seed: an
    # interrupted reproduction has the headline comparison first)
    order: str = "slow-first"
    # which seed of a method `models/paper/` ships and the figures drive: "first" (its first seed) or
    # "validation" (the best validation score, `train.shown_seed`; never the test seeds)
    shown: str = "first"
    # the archive (`crar reproduce --archive`) keeps weights-only copies of the evaluated
    # checkpoints (about 0.45 MB each), so it is itself an `--out` that eval and report accept
    archive_checkpoints: bool = False

    def jobs(self) -> list[tuple[str, int]]:
        """(method, seed) training jobs in the profile's order."""
        jobs = [(m, s) for m, seeds in self.seeds.items() for s in seeds]
        if self.order == "headline-first":
            tier = {"crar": 0, "td3": 0, "ddpg": 1}
            return sorted(jobs, key=lambda j: (tier.get(j[0], 2), j[1], ALL_METHODS.index(j[0])))
        slow = {"crar", "crar-rc", "crar-rs", "crar-sc", "crar-d"}
        return sorted(jobs, key=lambda j: (j[0] not in slow, j[1], ALL_METHODS.index(j[0])))

    def scenes_for(self, method: str) -> tuple[str, ...]:
        if method in ABLATIONS:
            return tuple(sc for sc in self.eval_scenes if sc in self.ablation_scenes)
        return self.eval_scenes

    @property
    def methods(self) -> tuple[str, ...]:
        return tuple(m for m in ALL_METHODS if m in self.seeds)


def _seeds(multi: tuple[int, ...], single: tuple[int, ...]) -> dict[str, tuple[int, ...]]:
    """CRAR, TD3 and DDPG with `multi` seeds (at least 3 for the headline methods), the others with `single`."""
    return {m: (multi if m in ("crar", "td3", "ddpg") else single) for m in ALL_METHODS}


# Chosen budget (docs/results.md, "Budget"): 300 episodes per run instead of the paper's 1,000,
# UTD 0.5, TD3 batch 512 (Table I), 256-256 hidden layers, one torch thread per run so that two
# runs share the 2 cores. Validation every 25 episodes on test env 1 with seeds 1000+ (never the
# test seed 0) picks the `best` checkpoint; the tables use `last` unless the profile says otherwise.
FULL = Profile(
    name="full",
    episodes=300,
    seeds=_seeds((0, 1, 2), (0,)),
    train_overrides={"torch_threads": 1, "eval_every": 25, "eval_episodes": 10, "checkpoint_every": 25},
    ablation_scenes=EVAL_SCENES,  # every trained policy on the density sweep too
)

# The paper's budget: 1,000 episodes (Sec. V), 3 seeds for every method, the shipped
# training defaults (UTD 1, Table I's batch and widths). Rule fixed before any result was seen:
# the tables evaluate each run's validation-selected checkpoint (`best`: validation every 25
# episodes, 10 episodes of test env 1 with seeds 1000+, never the test seeds), the final
# checkpoint is evaluated as well and reported beside them. Every method on every scene.
PAPER = Profile(
    name="paper",
    episodes=1000,
    seeds={m: (0, 1, 2) for m in ALL_METHODS},
    train_overrides={"torch_threads": 1, "eval_every": 25, "eval_episodes": 10, "checkpoint_every": 25},
    ablation_scenes=EVAL_SCENES,
    checkpoint="best",
    also_checkpoint="last",
    order="headline-first",
    shown="validation",
    archive_checkpoints=True,
)

QUICK = Profile(
    name="quick",
    episodes=6,
    seeds=_seeds((0, 1), (0,)),
    train_overrides={"torch_threads": 1, "eval_every": 3, "eval_episodes": 2, "checkpoint_every": 3,
                     "warmup_steps": 300, "learning_starts": 200},
    eval_episodes=5,
    overhead_steps=300,
    overhead_updates=10,
)

TINY = Profile(
    name="tiny",
    episodes=2,
    seeds={"crar": (0, 1), "td3": (0,)},
    train_overrides={"torch_threads": 1, "eval_every": 0, "checkpoint_every": 1, "warmup_steps": 100,
                     "learning_starts": 50, "utd": 0.25},
    eval_episodes=2,
    eval_scenes=("test1",),
    trajectory_scene="test1",
    overhead_steps=50,
    overhead_updates=3,
)

PROFILES = {p.name: p for p in (PAPER, FULL, QUICK, TINY)}
