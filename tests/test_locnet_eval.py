"""The evaluation's simulated KITTI drives: a place revisited later must look the same (02 and 08 did not)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from slam.sim.routes import bounded_grade, consistent_heights, load_route, road_attitude
from slam.sim.sensors import SensorProfile
from slam.sim.simulate import DriveSimulator
from slam.sim.world import World
from slam.types import transform_points

# Noise-free and coarse: the test compares geometry, and keeps raycasting cheap.
SENSOR = SensorProfile("test32", tuple(np.linspace(2.0, -24.9, 32)), azimuth_steps=720, max_range=60.0,
                       range_noise=0.0, dropout=0.0, faint_dropout=0.0)  # fmt: skip


def test_consistent_heights_closes_a_drifting_loop():
    # A 400 m square loop driven twice whose heights drift 3 m per lap, as GPS heights do.
    side = np.linspace(0, 100, 101)[:-1]
    square = np.vstack([np.column_stack([side, 0 * side]), np.column_stack([100 + 0 * side, side]),
                        np.column_stack([100 - side, 100 + 0 * side]), np.column_stack([0 * side, 100 - side])])  # fmt: skip
    xy = np.vstack([square, square + [0.0, 1.5]])  # the second lap one lane over
    poses = np.tile(np.eye(4), (len(xy), 1, 1))
    poses[:, :2, 3] = xy
    poses[:, 2, 3] = np.linspace(0.0, 6.0, len(xy)) + np.sin(xy[:, 0] / 30.0)  # drift + real hills
    fixed = consistent_heights(poses)
    lap = len(square)
    assert np.abs(poses[lap:, 2, 3] - poses[:lap, 2, 3]).min() > 2.9  # the laps disagreed by 3 m everywhere
    assert np.abs(fixed[lap:, 2, 3] - fixed[:lap, 2, 3]).max() < 0.1
    assert np.array_equal(fixed[0], poses[0]) and np.array_equal(fixed[:, :2], poses[:, :2])
    climb = np.abs(np.diff(fixed[:, 2, 3]) - np.diff(poses[:, 2, 3]))  # the correction's grade, spread thinly
    assert climb.max() < 0.02


@pytest.mark.parametrize("route, first, later", [("kitti02", 926, 4197), ("kitti08", 109, 1784)])
def test_a_revisit_sees_the_same_world(route, first, later, shared_file):
    shared_file(f"kitti/poses/{route.removeprefix('kitti')}.txt")
    # GPS/INS heights of these passes differ by 4.4 m (02) and 5.1 m (08); 08's is a reverse revisit.
    poses = load_route(route).poses
    assert np.linalg.norm(poses[first, :3, 3] - poses[later, :3, 3]) < 1.5
    simulator = DriveSimulator(poses, SENSOR)
    scans = [simulator.scan(i) for i in (first, later)]
    for frame in scans:  # the road lies a sensor height below on both passes
        near = (np.linalg.norm(frame.points[:, :2], axis=1) > 3.0) & (np.linalg.norm(frame.points[:, :2], axis=1) < 8.0)
        assert abs(np.median(frame.points[near, 2]) + 1.73) < 0.3
    a, b = (transform_points(simulator.poses[i], f.points) for i, f in zip((first, later), scans))
    close = np.linalg.norm(b - simulator.poses[later, :3, 3], axis=1) < 30.0
    gap, _ = cKDTree(a).query(b[close])
    assert np.median(gap) < 0.3, (
        f"{route} {first}/{later}: the same place, median world-frame gap {np.median(gap):.2f} m"
    )


def test_bounded_grade_takes_out_a_climb_made_while_standing():
    # 20 m of a real 6 % hill, a 3 s stop during which the GPS height climbs 0.18 m per frame, 20 m more.
    x = np.r_[np.arange(0.0, 20.0, 1.0), np.full(30, 20.0), np.arange(21.0, 41.0, 1.0)]
    z = 0.06 * x + np.r_[np.zeros(20), 0.18 * np.arange(1, 31), np.full(20, 5.4)]
    poses = np.tile(np.eye(4), (len(x), 1, 1))
    poses[:, 0, 3], poses[:, 2, 3] = x, z
    fixed = bounded_grade(poses)
    assert np.array_equal(fixed[:, :2], poses[:, :2]) and np.array_equal(fixed[:20], poses[:20])
    stop_climb = fixed[49, 2, 3] - fixed[19, 2, 3]  # the 1 m into the stop at 20 %, then the noise allowance
    assert 5.4 > stop_climb - 0.06 and stop_climb <= 0.2 * 1.0 + 30 * 0.005 + 1e-9
    assert np.allclose(np.diff(fixed[50:, 2, 3]), np.diff(poses[50:, 2, 3]))  # the hill goes on as it was
    hill = poses[:20].copy()
    assert bounded_grade(hill) is hill  # nothing to take out: the very same poses


def test_the_kitti08_start_is_a_road_not_a_wall(shared_file):
    shared_file("kitti/poses/08.txt")
    # KITTI 08's GT climbs 1.8 m/s for 7 s whatever the speed: raw, the road rose 4.4 m while the car rolled 1.3 m.
    poses = load_route("kitti08").poses
    frame = DriveSimulator(poses[:60], SENSOR).scan(40)
    near = (np.linalg.norm(frame.points[:, :2], axis=1) > 3.0) & (np.linalg.norm(frame.points[:, :2], axis=1) < 8.0)
    assert abs(np.median(frame.points[near, 2]) + 1.73) < 0.3


def test_road_attitude_sits_the_sensor_on_the_road():
    # A 6 % climb recorded with a rolled, nose-up sensor: the simulated ground knows only the climb.
    travelled = np.arange(0.0, 200.0, 1.0)
    poses = np.tile(np.eye(4), (len(travelled), 1, 1))
    poses[:, 0, 3], poses[:, 2, 3] = travelled, 0.06 * travelled
    tilted = Rotation.from_euler("XY", [np.radians(2.0), np.radians(-5.0)]).as_matrix()
    poses[:, :3, :3] = tilted
    level = road_attitude(poses)
    assert np.allclose(level[:, :3, 3], poses[:, :3, 3])
    forward = level[:, :3, 0]
    assert np.allclose(forward[:, 2] / np.linalg.norm(forward[:, :2], axis=1), 0.06, atol=1e-6)  # along the slope
    assert np.allclose(level[:, 2, 1], 0.0, atol=1e-9)  # no roll
    world = World(level)
    ground = world.ground_height(level[100:101, :2, 3] + [[0.0, 3.0]])  # beside the sensor, across the street
    assert abs(ground[0] - (level[100, 2, 3] - 1.73)) < 0.15
