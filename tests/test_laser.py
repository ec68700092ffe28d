"""Real LiDARs resampled to the policy's 180-beam convention: expectations computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from crar_common.acting.laser import LaserScan, resample

L_MIN, L_MAX = 0.12, 3.5


def test_a_360_beam_obstacle_lands_in_its_output_beam():
    # 360 beams, 1 deg apart from 0; an obstacle 1.2 m away at +40..+42 deg (beams 40-42).
    # Output beam k covers [2k - 1, 2k + 1) deg: beam 20 takes 39, 40; beam 21 takes 41, 42.
    r = np.full(360, np.inf)
    r[40:43] = [1.3, 1.2, 1.25]
    out, cov = resample(LaserScan(0.0, math.radians(1), r, 0.05, 12.0), 180, L_MIN, L_MAX)
    assert out[20] == pytest.approx(1.3) and out[21] == pytest.approx(1.2)
    assert np.count_nonzero(out < L_MAX) == 2 and cov == 1.0


def test_a_270_degree_scan_leaves_the_rear_unseen():
    # 1,081 beams over 270 deg starting behind-right (-135 deg), all returns at 2 m: the rear
    # 90 deg (135..225 deg) is unseen -> l_max. The sectors centred at 136 and 224 deg only touch
    # the field of view's edge (a beam exactly on a sector border), so either value is right.
    r = np.full(1081, 2.0)
    scan = LaserScan(math.radians(-135), math.radians(0.25), r, 0.02, 30.0, angle_max=math.radians(135))
    out, cov = resample(scan, 180, L_MIN, L_MAX)
    deg = np.arange(180) * 2
    rear, front = (deg > 136) & (deg < 224), (deg < 136) | (deg > 224)
    assert (out[rear] == L_MAX).all() and (out[front] == pytest.approx(2.0))
    assert 135 / 180 <= cov <= 137 / 180  # 135 sectors seen for sure (centres 0..134, 226..358), 2 edge ones maybe


def test_inf_nan_and_limits():
    # 180 beams aligned with the output: +inf and > range_max -> l_max; -inf -> l_min;
    # NaN and values under range_min are skipped (the sector is unseen -> l_max); 0.05 < l_min
    # but >= range_min -> clipped to l_min; 9.0 > l_max -> l_max
    r = np.full(180, 1.0)
    r[0], r[1], r[2], r[3], r[4], r[5], r[6] = np.inf, 50.0, -np.inf, np.nan, 0.01, 0.05, 9.0
    out, cov = resample(LaserScan(0.0, math.radians(2), r, 0.02, 40.0), 180, L_MIN, L_MAX)
    assert out[:7].tolist() == pytest.approx([L_MAX, L_MAX, L_MIN, L_MAX, L_MAX, L_MIN, L_MAX])
    assert cov == pytest.approx(178 / 180)  # beams 3 and 4 saw nothing valid
    assert np.isfinite(out).all() and out.min() >= L_MIN and out.max() <= L_MAX


def test_mounting_yaw_of_90_degrees():
    # a sensor turned 90 deg left: its beam at 0 deg looks along the robot's +90 deg (beam 45)
    r = np.full(360, np.inf)
    r[0] = 0.8
    out, _ = resample(LaserScan(0.0, math.radians(1), r, 0.05, 12.0, mount_yaw=math.pi / 2), 180, L_MIN, L_MAX)
    assert int(np.argmin(out)) == 45 and out[45] == pytest.approx(0.8)


def test_bad_geometry_is_refused():
    with pytest.raises(ValueError, match="angle_increment"):
        resample(LaserScan(0.0, 0.0, np.ones(10)), 180, L_MIN, L_MAX)


def test_shipped_crar_drives_test_env_1_from_a_720_beam_270_degree_lidar():
    """In the project's simulator: the shipped CRAR policy on 50 seeded test env 1 episodes, once
    with the native 180-beam scan and once from a simulated 720-beam, 270-degree LiDAR through the
    resampler (its rear 90 degrees unseen). Within 0.1 SR of each other."""
    from crar_common.acting.observation import SensorInput
    from crar_common.env.nav_env import NavEnv
    from crar_common.navigator import Navigator
    from crar_common.scenes import episode_seed

    fov = np.radians(270)
    angles = -fov / 2 + np.arange(720) * (fov / 719)
    sr = {}
    for sensor in ("native", "720x270"):
        nav = Navigator.load("models/paper/crar-s0")
        env = NavEnv("test1", nav.params.cfg.env)
        wins = 0
        for i in range(50):
            _, info = env.reset(seed=episode_seed(0, i))
            nav.reset()
            while True:
                x = SensorInput.from_info(info)
                scan = x.scan
                if sensor != "native":
                    px, py, yaw = info["pose"]
                    scan = LaserScan(angles[0], fov / 719, env.world.scan_angles(px, py, yaw, angles, 12.0),
                                     0.05, 12.0, angle_max=angles[-1])
                cmd = nav.act(scan, x.rho, x.phi, x.v, x.omega)
                _, _, term, trunc, info = env.step([cmd.v, cmd.omega])
                if term or trunc:
                    break
            wins += info["event"] == "success"
        env.close()
        sr[sensor] = wins / 50
    print("SR", sr)
    assert abs(sr["native"] - sr["720x270"]) <= 0.1, sr
