"""The built-in simulator: determinism, sensor layouts, session changes, the KITTI layout it writes, bad input."""

from __future__ import annotations

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from slam.config import DataConfig
from slam.datasets import open_drive_log
from slam.datasets.base import FrameRange
from slam.sim import DriveSimulator, World, get_sensor, load_route, simulate_drive
from slam.sim.simulate import BYTES_PER_POINT
from slam.sim.world import SESSION_CLASSES, TILE, rectangle
from slam.types import DataError


@pytest.fixture(scope="module")
def town():
    return load_route("town")


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "town_s1"
    simulate_drive("town", "vlp16", 1, out, FrameRange(10, 16, 2), seed=3, progress=False)
    return out


def test_same_seed_gives_identical_scans_and_another_seed_differs(town):
    a = DriveSimulator(town.poses[:40], "vlp16", 0, seed=5).scan(20)
    b = DriveSimulator(town.poses[:40], "vlp16", 0, seed=5).scan(20)
    c = DriveSimulator(town.poses[:40], "vlp16", 0, seed=6).scan(20)
    assert (
        np.array_equal(a.points, b.points)
        and np.array_equal(a.intensity, b.intensity)
        and np.array_equal(a.ring, b.ring)
    )
    assert len(a) > 10000
    assert len(a) != len(c) or not np.allclose(a.points, c.points)


@pytest.mark.parametrize("name, rings", [("vlp16", 16), ("hdl64", 64), ("os1-128", 128)])
def test_sensor_profiles_give_their_rings_top_beam_first(town, name, rings):
    frame = DriveSimulator(town.poses[:3], name, 0, seed=0).scan(0)
    assert get_sensor(name).rings == rings
    assert np.unique(frame.ring).size == rings
    elevation = np.degrees(np.arctan2(frame.points[:, 2], np.hypot(frame.points[:, 0], frame.points[:, 1])))
    ring_elevation = [np.median(elevation[frame.ring == r]) for r in range(rings)]
    assert np.all(np.diff(ring_elevation) < 0)  # ring 0 = top beam
    assert np.all(np.diff(frame.ring) >= 0)  # ring-major scan order, as KITTI's .bin
    assert 0.0 <= frame.times.min() and frame.times.max() < 0.1
    assert frame.intensity.min() >= 0 and frame.intensity.max() <= 1
    # within a ring, points go by increasing azimuth from straight ahead, and time with them
    first = frame.ring == rings // 2
    azimuth = np.mod(np.arctan2(frame.points[first, 1], frame.points[first, 0]), 2 * np.pi)
    assert np.mean(np.diff(azimuth) >= -1e-3) > 0.99 and np.all(np.diff(frame.times[first]) >= 0)


def test_session_changes_only_documented_classes(town):
    route = town.poses[:300]
    base, later = World(route, seed=2, session=0), World(route, seed=2, session=1)
    tiles = base.tiles_near(route[150, :2, 3], 60.0)
    changed_classes = set()
    for tile in tiles:
        before = {o.key: o for o in base.tile_objects(tile)}
        after = {o.key: o for o in later.tile_objects(tile)}
        for key in before.keys() | after.keys():
            a, b = before.get(key), after.get(key)
            if a is None or b is None or not np.array_equal(a.vertices, b.vertices):
                changed_classes.add((a or b).label)
        assert np.array_equal(base.ground(tile).vertices, later.ground(tile).vertices)
    assert {"parked_car", "tree"} <= changed_classes  # cars moved/gone and crowns changed somewhere
    assert changed_classes <= set(SESSION_CLASSES)
    buildings = [o for t in tiles for o in base.tile_objects(t) if o.label == "building"]
    assert len(buildings) >= 5 and len({len(o.vertices) for o in buildings}) >= 2  # varied footprints


def test_revisit_sees_the_same_world(town):
    """The world depends on position, not on the route's order: a reversed route builds the same objects."""
    route = town.poses[:200]
    forward, backward = World(route, seed=1), World(route[::-1].copy(), seed=1)
    tile = tuple(np.floor(route[100, :2, 3] / TILE).astype(int))
    a = {o.key: o.vertices for o in forward.tile_objects(tile)}
    b = {o.key: o.vertices for o in backward.tile_objects(tile)}
    assert len(a) > 10 and a.keys() == b.keys()
    assert all(np.allclose(a[key], b[key], atol=0.01) for key in a)  # same objects to the centimetre


def test_later_session_drives_offset_line_and_sees_moving_agents(town):
    route = town.poses[:200]
    later = DriveSimulator(route, "vlp16", 1, seed=0, lateral_offset=0.3)
    lateral = np.linalg.norm(later.poses[:, :3, 3] - route[:, :3, 3], axis=1)
    assert 0.02 < lateral.max() <= 0.3 + 1e-9
    assert len(later.agents.start) > 0
    assert len(DriveSimulator(route, "vlp16", 0, seed=0).agents.start) == 0


def test_written_layout_reads_back_with_the_kitti_loader(written, town):
    log = open_drive_log(written, DataConfig(min_range=0.0, max_range=1000.0))
    assert log.format == "kitti" and len(log) == 3
    meta = json.loads((written / "sim.json").read_text())
    assert meta["frames"]["route_indices"] == [10, 12, 14] and meta["session"] == 1
    assert set(meta["changes"]["classes"]) == set(SESSION_CLASSES)
    raw = np.fromfile(written / "sequences/00/velodyne/000001.bin", dtype=np.float32).reshape(-1, 4)
    frame = log[1]
    assert np.allclose(frame.points, raw[:, :3]) and frame.ring.max() == 15 and frame.times is not None
    assert 0 <= raw[:, 3].min() and raw[:, 3].max() <= 1
    # ground truth: identity first, and world_T_origin relates it back to the world
    assert np.allclose(log.gt_poses[0], np.eye(4), atol=1e-6)
    world_T_origin = np.loadtxt(written / "world_T_origin.txt")
    assert np.allclose(world_T_origin, meta["world_T_origin"])
    simulator = DriveSimulator(town.poses, "vlp16", 1, seed=3, stamps=town.stamps)
    assert np.allclose(world_T_origin @ log.gt_poses[2], simulator.poses[14], atol=1e-5)
    assert np.allclose(np.loadtxt(written / "sequences/00/times.txt"), [0.0, 0.2, 0.4])


def test_refuses_to_overwrite_and_rejects_bad_input_without_leftovers(written, tmp_path):
    with pytest.raises(DataError, match="already exists"):
        simulate_drive("town", "vlp16", 0, written, FrameRange(0, 2), progress=False)
    out = tmp_path / "bad"
    for route, sensor, frames, error in [
        ("town", "hdl128", FrameRange(0, 2), ValueError),
        ("nowhere", "vlp16", FrameRange(0, 2), DataError),
        ("kitti99", "vlp16", FrameRange(0, 2), ValueError),
        ("town", "vlp16", FrameRange(5000, 5002), ValueError),
    ]:
        with pytest.raises(error):
            simulate_drive(route, sensor, 0, out, frames, progress=False)
    bad_file = tmp_path / "traj.txt"
    bad_file.write_text("1 2 3\n4 5 6\n")
    with pytest.raises(DataError, match="traj.txt"):
        simulate_drive(str(bad_file), "vlp16", 0, out, FrameRange(0, 2), progress=False)
    assert list(tmp_path.iterdir()) == [bad_file]  # nothing half-written


def test_failure_mid_run_leaves_no_output(tmp_path):
    def explode(index, frame, pose):
        if index == 1:
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        simulate_drive("town", "vlp16", 0, tmp_path / "out", FrameRange(0, 3), progress=False, on_scan=explode)
    assert list(tmp_path.iterdir()) == []


def test_a_log_too_large_for_its_disk_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    def disk_with(free_bytes):
        return lambda path: SimpleNamespace(total=10**12, used=10**12 - free_bytes, free=free_bytes)

    out = tmp_path / "logs" / "town_s0"  # its folder does not exist yet: the disk of the nearest one counts
    scan_bound = 64 * 2083 * BYTES_PER_POINT  # an HDL-64 scan with every ray returning
    monkeypatch.setattr(shutil, "disk_usage", disk_with(10 * scan_bound - 1))
    with pytest.raises(DataError, match=r"10 scans of the hdl64 need up to 0\.0 GB, and its disk has 0\.0 GB free"):
        simulate_drive("town", "hdl64", 0, out, FrameRange(0, 10), progress=False)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setattr(shutil, "disk_usage", disk_with(2 * scan_bound))
    simulate_drive("town", "hdl64", 0, out, FrameRange(0, 2), progress=False)
    assert len(list((out / "sequences" / "00" / "velodyne").iterdir())) == 2


def test_kitti_route_is_the_lidar_trajectory(shared_file):
    shared_file("kitti/poses/00.txt")
    route = load_route("kitti00")
    # Starts at the origin heading along x; pitched with the simulated road, not KITTI's attitude (road_attitude).
    assert len(route) == 4541 and np.allclose(route.poses[0, :3, 3], 0.0, atol=1e-6)
    assert np.allclose(route.poses[0, :2, :2], np.eye(2), atol=1e-3) and route.poses[0, 2, 2] > np.cos(np.radians(3))
    steps = np.linalg.norm(np.diff(route.poses[:, :3, 3], axis=0), axis=1)
    assert 3000 < steps.sum() < 4500 and steps.max() < 2.0
    # the LiDAR's z axis points up (camera frame y points down)
    assert np.median(route.poses[:, 2, 2]) > 0.99
    # KITTI 00 revisits its start near frames 4434-4453
    assert np.linalg.norm(route.poses[4440, :2, 3] - route.poses[0, :2, 3]) < 15.0
    spaced = load_route("kitti00", frame_spacing=2.0)
    assert abs(len(spaced) - steps.sum() / 2.0) < 2


def test_a_building_across_the_street_is_refused_even_when_its_corners_clear_it():
    straight = np.repeat(np.eye(4)[None], 201, axis=0)
    straight[:, 0, 3] = np.arange(201) * 0.5
    world = World(straight)
    across = rectangle(np.array([50.0, 0.0]), np.pi / 2, 30.0, 10.0)  # corners 15 m off the centreline
    assert world._clear_of_streets(across, 2.5) and not world._outline_clear_of_streets(across, 2.5)
    beside = rectangle(np.array([50.0, 20.0]), 0.0, 30.0, 10.0)
    assert world._outline_clear_of_streets(beside, 2.5)


def test_no_building_or_wall_stands_on_the_kitti06_street(shared_file):
    shared_file("kitti/poses/00.txt")
    # A building straddled the road near pose 616 and boxed the sensor in; the odometry lost track there.
    route = load_route("kitti06")
    world = World(route.poses)
    xy = route.poses[590:640, :2, 3]
    tiles = {(int(a) + i, int(b) + j) for a, b in np.floor(xy / TILE) for i in (-1, 0, 1) for j in (-1, 0, 1)}
    solid = [obj for tile in tiles for obj in world.tile_objects(tile) if obj.label in ("building", "wall")]
    assert len(solid) > 10
    for obj in solid:
        corners = obj.vertices[:, :2]
        hull = corners[ConvexHull(corners).vertices]
        outline = np.vstack([np.linspace(a, b, 40) for a, b in zip(hull, np.roll(hull, -1, axis=0))])
        distance, _ = world.street_distance(outline)
        assert np.all(distance > world.road_half_width(outline)), obj.key


def test_procedural_routes_are_deterministic_distinct_and_revisit():
    a, b, c = load_route("procedural:1"), load_route("procedural:1"), load_route("procedural:2")
    assert np.array_equal(a.poses, b.poses) and not np.array_equal(a.poses[:10], c.poses[:10])
    assert 1000 < a.length < 2500
    xy = a.poses[:, :2, 3]
    far_apart_in_time = np.abs(np.arange(len(xy))[:, None] - np.arange(len(xy))[None, :]) > 100
    close = np.linalg.norm(xy[::5, None] - xy[None, ::5], axis=-1) < 3.0
    assert (close & far_apart_in_time[::5, ::5]).any()  # some street is driven again


def test_town_route_revisits_in_both_directions(town):
    xy, heading = town.poses[:, :2, 3], np.arctan2(town.poses[:, 1, 0], town.poses[:, 0, 0])
    i, j = np.nonzero(np.linalg.norm(xy[::4, None] - xy[None, ::4], axis=-1) < 2.0)
    later = (j - i) * 4 > 100
    turn = np.abs(np.angle(np.exp(1j * (heading[::4][i] - heading[::4][j]))))[later]
    assert (turn < 0.3).any() and (turn > 2.8).any()  # same-direction and opposite-direction revisits
    assert 1000 < town.length < 1800


def test_a_5hz_sweep_spans_the_two_route_intervals_to_the_next_frame(town):
    poses, stamps = town.poses[:40], town.stamps[:40]
    for name, ends_at in (("hdl64", 1), ("hdl64-5hz", 2)):
        simulator = DriveSimulator(poses, name, stamps=stamps)
        assert simulator.sensor.column_times[-1] == pytest.approx(0.1 * ends_at, rel=1e-3)
        _, origins = simulator._column_poses(10)
        # the sweep's last column fires where the route is ends_at poses later, its first at the frame's pose
        assert np.allclose(origins[0], poses[10, :3, 3])
        step = np.linalg.norm(poses[11, :3, 3] - poses[10, :3, 3])
        assert np.linalg.norm(origins[-1] - poses[10 + ends_at, :3, 3]) < 0.01 * step
