"""World families: a scene name that stands for many worlds.

* ``generated``: the training family. Every episode gets a new world, drawn by
  ``generate_world`` from the episode's reset seed, so a run's worlds follow from (run seed,
  actor, episode) in both wirings and only seeds ever cross Redis.
* ``validation``, ``unseen``, ``longhall``: held-out worlds, built once from their own seed
  families and frozen as files (``heldout/<name>.json.gz``); their SHA-256 sums are recorded
  below and checked by the tests, so they never change after a policy has seen them. Episode
  ``i`` of an evaluation runs in world ``i`` (modulo the family's size).
  - ``validation``: checkpoint selection during and after training.
  - ``unseen``: the benchmark, at least 200 worlds spanning the spec's ranges.
  - ``longhall``: long halls with start and goal about 100 m apart.

World seeds of the families are disjoint by construction: seed = 4 k + family id.
"""

from __future__ import annotations

import gzip
import hashlib
import json
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from crar_common.scenes import Scene, load_scene, scene_from_dict, scene_to_dict
from crar_common.scenes.generate import WorldSpec, generate_world

TRAINING_SPEC = WorldSpec()
LONG_HALL_SPEC = WorldSpec(size_x=(8.0, 12.0), size_y=(110.0, 115.0), density=(0.02, 0.10), movers=(0, 3),
                           pedestrians=(0, 4), min_start_goal=100.0, ends=4.0)


@dataclass(frozen=True)
class Family:
    name: str
    family_id: int  # world seeds are 4 k + family_id
    spec: WorldSpec
    size: int = 0  # frozen families: how many worlds
    sha256: str = ""  # frozen families: of the file's bytes
    use: str = ""


FAMILIES: dict[str, Family] = {
    "generated": Family("generated", 0, TRAINING_SPEC, use="training: a new world every episode, from its reset seed"),
    "validation": Family("validation", 1, TRAINING_SPEC, 100,
                         "0a9e54806dcf1b7a71f277a82ada814581dcd8932edb17f15817b9d6c82e54ff", "checkpoint selection"),
    "unseen": Family("unseen", 2, TRAINING_SPEC, 240,
                     "e3647c3843bb5ab77b58475c1c28d0879754fd7333659dbc9ffbdfec0276d072", "the held-out benchmark"),
    "longhall": Family("longhall", 3, LONG_HALL_SPEC, 20,
                       "58d32a4ddbbdb7daea6d5ae76a7962829f32ef34af413eebb6775ecdc033df30", "goals 100 m away"),
}
FROZEN = tuple(n for n, f in FAMILIES.items() if f.size)


def is_family(name) -> bool:
    return isinstance(name, str) and name in FAMILIES


def world_seed(family: Family, k: int) -> int:
    """The seed of world ``k`` of a family: disjoint across families (4 k + id)."""
    return 4 * int(k) + family.family_id


def drawn_world(family: Family, reset_seed: int, density_max: float | None = None) -> Scene:
    """The world of an episode reset with ``reset_seed`` (the training family). ``density_max``
    caps the blocked floor share it is drawn with (a curriculum, ``TrainConfig.density_max``)."""
    k = int(np.random.SeedSequence([int(reset_seed), 0x3A7]).generate_state(2, np.uint64)[0] >> np.uint64(3))
    spec = family.spec
    if density_max is not None and density_max < spec.density[1]:
        cap = float(density_max)
        spec = replace(spec, density=(min(spec.density[0], cap), cap))
    return generate_world(world_seed(family, k), spec, name=f"{family.name}-{k}")


def build_frozen(name: str) -> list[Scene]:
    """The worlds of a held-out family from its seeds: what ``freeze`` writes."""
    f = FAMILIES[name]
    return [generate_world(world_seed(f, k), f.spec, name=f"{name}-{k:03d}") for k in range(f.size)]


def frozen_path(name: str) -> Path:
    return Path(str(resources.files("crar_common.scenes").joinpath("heldout", f"{name}.json.gz")))


def freeze(name: str, path: Path | None = None) -> Path:
    """Write a held-out family's worlds (gzip of JSON, no timestamp: the same bytes every time)."""
    f = FAMILIES[name]
    path = path or frozen_path(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"family": name, "spec": asdict(f.spec), "worlds": [scene_to_dict(s) for s in build_frozen(name)]}
    raw = json.dumps(doc, separators=(",", ":"), sort_keys=True).encode()
    path.write_bytes(gzip.compress(raw, compresslevel=9, mtime=0))
    return path


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


_CACHE: dict[str, tuple[Scene, ...]] = {}


def frozen_worlds(name: str) -> tuple[Scene, ...]:
    """A held-out family's worlds as frozen on disk (checked against the recorded hash)."""
    if name not in _CACHE:
        f, path = FAMILIES[name], frozen_path(name)
        if not path.exists():
            raise ValueError(f"held-out family {name!r}: {path} is missing")
        if f.sha256 and file_sha256(path) != f.sha256:
            raise ValueError(f"held-out family {name!r}: {path} is not the frozen file (sha256 differs)")
        doc = json.loads(gzip.decompress(path.read_bytes()))
        _CACHE[name] = tuple(scene_from_dict(d) for d in doc["worlds"])
    return _CACHE[name]


class WorldSource:
    """The world of each episode of a family: ``scene(reset_seed, index)``."""

    def __init__(self, name: str):
        self.family = FAMILIES[name]
        self.name = name

    def scene(self, reset_seed: int | None, index: int | None = None, density_max: float | None = None) -> Scene:
        """A frozen family's world ``index`` (else ``reset_seed``), or a drawn family's world of
        ``reset_seed``, capped at ``density_max`` (frozen worlds are never changed: ignored)."""
        if self.family.size:
            worlds = frozen_worlds(self.name)
            k = index if index is not None else (reset_seed or 0)
            return worlds[int(k) % len(worlds)]
        return drawn_world(self.family, 0 if reset_seed is None else reset_seed, density_max)

    def first(self) -> Scene:
        """A representative world: world 0 (frozen) or the world of reset seed 0 (drawn)."""
        return self.scene(0, 0)


def scene_or_family(name: str) -> Scene:
    """``load_scene(name)``, or for a family its representative world (``WorldSource.first``)."""
    return WorldSource(name).first() if is_family(name) else load_scene(name)
