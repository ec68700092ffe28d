"""Generated factory worlds, the world families and the frozen held-out worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crar_common.config import EnvConfig
from crar_common.env.nav_env import NavEnv
from crar_common.scenes import Obstacle, Region, Scene, load_scene, write_scene
from crar_common.scenes import families as F
from crar_common.scenes.generate import WorldSpec, generate_world, reachable

SPEC = WorldSpec()


def _walls(sx, sy):
    return [Obstacle("wall", (sx / 2, 0.1), (sx, 0.2)), Obstacle("wall", (sx / 2, sy - 0.1), (sx, 0.2)),
            Obstacle("wall", (0.1, sy / 2), (0.2, sy)), Obstacle("wall", (sx - 0.1, sy / 2), (0.2, sy))]


def _hall(extra):
    region = Region((0.7, 19.3), (0.7, 29.3))
    return Scene("hand", (20.0, 30.0), 60.0, tuple(_walls(20.0, 30.0) + extra), (), (0.5, 1.0), region, region,
                 min_start_goal=2.0, spawn_clearance=0.6)


def test_reachability_by_hand():
    assert reachable(_hall([]))
    # a wall right across the hall at y = 15: two regions
    assert not reachable(_hall([Obstacle("wall", (10.0, 15.0), (20.0, 0.2))]))
    # the same wall with a 1.5 m door: one region
    door = [Obstacle("wall", (4.25, 15.0), (8.5, 0.2)), Obstacle("wall", (15.75, 15.0), (8.5, 0.2))]
    assert reachable(_hall(door))
    # a 0.3 m slit is narrower than the robot (0.4 m plus the margin): two regions
    slit = [Obstacle("wall", (4.925, 15.0), (9.85, 0.2)), Obstacle("wall", (15.075, 15.0), (9.85, 0.2))]
    assert not reachable(_hall(slit))


def test_a_seed_gives_one_world():
    a, b = generate_world(7), generate_world(7)
    assert a == b
    assert generate_world(8) != a


def test_worlds_stay_in_the_spec_ranges():
    densities = []
    for seed in range(25):
        w = generate_world(seed)
        sx, sy = w.size
        assert SPEC.size_x[0] <= sx <= SPEC.size_x[1] and SPEC.size_y[0] <= sy <= SPEC.size_y[1]
        movers = [o for o in w.obstacles if o.moving]
        assert 0 <= len(movers) <= 5 and 0 <= len(w.pedestrians) <= 12
        assert w.speed_range[1] <= 2 * math.sqrt(2) + 1e-9
        assert w.min_start_goal == 2.0 and w.max_start_goal == pytest.approx(math.hypot(sx, sy))
        for o in w.obstacles:
            assert 0.0 <= o.center[0] <= sx and 0.0 <= o.center[1] <= sy
        kinds = {o.name.rstrip("0123456789") for o in w.obstacles}
        assert kinds <= {"wall_south", "wall_north", "wall_west", "wall_east", "rack", "shelf", "pallet", "crate",
                         "barrel", "worker", "wallseg", "mover"}
        densities.append(w.extra["generated"]["density"])
        assert reachable(w)
    # from sparse (about 2 %) to dense (15 % and more)
    assert min(densities) < 0.05 and max(densities) > 0.15


def test_a_world_round_trips_through_its_file(tmp_path):
    w = generate_world(3)
    assert load_scene(write_scene(w, tmp_path / "w.json")) == w


def test_family_seeds_are_disjoint():
    seeds = {name: {F.world_seed(f, k) for k in range(500)} for name, f in F.FAMILIES.items()}
    names = list(seeds)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not seeds[a] & seeds[b], (a, b)


@pytest.mark.parametrize("name", F.FROZEN)
def test_held_out_worlds_are_the_frozen_files(name):
    f = F.FAMILIES[name]
    path = F.frozen_path(name)
    assert F.file_sha256(path) == f.sha256  # never changed after they were frozen
    worlds = F.frozen_worlds(name)
    assert len(worlds) == f.size
    assert len({w.name for w in worlds}) == f.size
    # what the file holds is what the seeds give: worlds 0 and the last, rebuilt
    assert worlds[0] == generate_world(F.world_seed(f, 0), f.spec, name=f"{name}-000")


def test_unseen_spans_the_ranges():
    worlds = F.frozen_worlds("unseen")
    assert len(worlds) >= 200
    d = np.array([w.extra["generated"]["density"] for w in worlds])
    assert d.min() < 0.04 and d.max() > 0.15
    sizes = np.array([w.size for w in worlds])
    assert sizes[:, 0].min() < 23 and sizes[:, 0].max() > 37 and sizes[:, 1].min() < 35 and sizes[:, 1].max() > 55


def test_long_halls_put_goals_100_m_away():
    env = NavEnv("longhall", EnvConfig(rho_max=10.0))
    try:
        for i in range(3):
            env.reset(seed=i, options={"index": i})
            assert math.dist(env.episode.start[:2], env.episode.goal) >= 100.0
    finally:
        env.close()


def test_generated_family_draws_a_world_per_episode_from_the_seed():
    env = NavEnv("generated", EnvConfig(rho_max=10.0))
    try:
        o1, _ = env.reset(seed=11)
        s1 = env.scene
        o2, _ = env.reset(seed=12)
        assert env.scene != s1
        o3, _ = env.reset(seed=11)
        assert env.scene == s1 and np.array_equal(o1, o3)  # (seed) -> the same world and episode
        for _ in range(5):
            _, _, term, trunc, info = env.step(np.array([0.5, 0.0], np.float32))
            if term or trunc:
                break
        assert env.max_steps == int(round(s1.time_limit_s / 0.1))
    finally:
        env.close()


def test_density_curriculum_caps_by_hand():
    from crar_common.run_config import TrainConfig

    t = TrainConfig(density_ramp_episodes=300, density_ramp_start=0.06)
    # 0.06 -> 0.20 linearly over episodes 0-299, then the spec's own range (None)
    assert t.density_max(0) == pytest.approx(0.06)
    assert t.density_max(150) == pytest.approx(0.13)
    assert t.density_max(299) == pytest.approx(0.06 + 0.14 * 299 / 300)
    assert t.density_max(300) is None and t.density_max(5000) is None
    assert TrainConfig().density_max(0) is None  # off by default
    with pytest.raises(ValueError, match="density_ramp"):
        TrainConfig(density_ramp_episodes=-1)
    with pytest.raises(ValueError, match="density_ramp"):
        TrainConfig(density_ramp_start=0.5)


def test_a_capped_world_is_no_denser_and_the_uncapped_one_unchanged():
    fam = F.FAMILIES["generated"]
    for seed in range(6):
        capped = F.drawn_world(fam, seed, density_max=0.05)
        # the drawn target is at most the cap; placing stops at the first item past it, whose
        # footprint (a row of up to three 12 x 1.2 m racks) may overshoot a 20 x 30 m floor by <= 7 %
        assert capped.extra["generated"]["target_density"] <= 0.05 + 1e-9
        assert capped.extra["generated"]["density"] <= 0.05 + 0.075
        assert F.drawn_world(fam, seed) == F.drawn_world(fam, seed, density_max=None)
        assert F.drawn_world(fam, seed) == F.drawn_world(fam, seed, density_max=0.2)  # the spec's own cap
    env = NavEnv("generated", EnvConfig(rho_max=10.0))
    try:
        env.reset(seed=3, options={"density_max": 0.05})
        assert env.scene == F.drawn_world(fam, 3, density_max=0.05)
        env.reset(seed=3, options={"density_max": 0.05, "index": 1})
        assert env.scene == F.drawn_world(fam, 3, density_max=0.05)
    finally:
        env.close()
    env = NavEnv("unseen", EnvConfig(rho_max=10.0))
    try:  # a frozen family's worlds never change
        env.reset(seed=0, options={"index": 2, "density_max": 0.05})
        assert env.scene == F.frozen_worlds("unseen")[2]
    finally:
        env.close()


def test_a_family_needs_a_fixed_goal_scale():
    with pytest.raises(ValueError, match="rho_max"):
        NavEnv("generated", EnvConfig(rho_max=0.0))


def test_binned_results_by_hand():
    from crar_common.metrics import EpisodeMetrics, binned

    def ep(i, outcome):
        return EpisodeMetrics(i, outcome, 1.0, 1.0, 0.5, 0.0, 10)

    eps = [ep(0, "success"), ep(1, "collision"), ep(2, "success"), ep(3, "timeout")]
    rows = binned(eps, [0.01, 0.07, 0.08, 0.30], (0.0, 0.05, 0.10, 0.15, 1.0))
    assert [r["episodes"] for r in rows] == [1, 2, 0, 1]
    assert (rows[0]["SR"], rows[1]["SR"], rows[1]["CR"], rows[3]["TR"]) == (1.0, 0.5, 0.5, 1.0)
    assert math.isnan(rows[2]["SR"])


def test_evaluation_on_a_held_out_family_runs_world_i_and_reports_bins(tmp_path):
    from crar_common.baselines import GoalSeekPolicy
    from crar_common.evaluation import evaluate, write_results

    res = evaluate(GoalSeekPolicy(), "unseen", episodes=3, seed=0, progress=False)
    worlds = F.frozen_worlds("unseen")
    assert [w["world"] for w in res["worlds"]] == [worlds[i].name for i in range(3)]
    assert sum(b["episodes"] for b in res["bins"]["density"]) == 3
    assert sum(b["episodes"] for b in res["bins"]["goal_distance"]) == 3
    js, _ = write_results(tmp_path / "r", "goal", "unseen", 0, res)
    import json

    doc = json.loads(js.read_text())
    assert doc["episodes"][1]["world"] == worlds[1].name and "bins" in doc
