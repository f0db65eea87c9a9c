"""The held-out world family: deterministic, revisit-consistent, the town's session semantics, clear of the
driving line, statistically unlike the training family, and selectable from the CLI."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import ConvexHull
from typer.testing import CliRunner

from slam.cli import app
from slam.sim import DriveSimulator, HeldoutWorld, World, get_sensor, load_route, make_world
from slam.sim.world import LABEL, LABELS, SESSION_CLASSES, TILE


@pytest.fixture(scope="module")
def town():
    return load_route("town")


@pytest.mark.parametrize("family", ["town", "heldout"])
def test_each_family_is_deterministic_and_seeded(town, family):
    a = DriveSimulator(town.poses[:40], "vlp16", 1, seed=5, world=family).scan(20)
    b = DriveSimulator(town.poses[:40], "vlp16", 1, seed=5, world=family).scan(20)
    c = DriveSimulator(town.poses[:40], "vlp16", 1, seed=6, world=family).scan(20)
    assert np.array_equal(a.points, b.points) and np.array_equal(a.intensity, b.intensity) and len(a) > 10000
    assert len(a) != len(c) or not np.allclose(a.points, c.points)


def test_families_are_picked_by_name_and_the_default_is_the_training_family(town):
    assert type(DriveSimulator(town.poses[:5], "vlp16").world) is World
    assert type(make_world("heldout", town.poses[:5])) is HeldoutWorld
    assert DriveSimulator(town.poses[:5], "vlp16", world="heldout").world.summary()["family"] == "heldout"
    with pytest.raises(ValueError, match="unknown world family"):
        DriveSimulator(town.poses[:5], "vlp16", world="city")


def test_heldout_revisit_sees_the_same_static_scene_from_the_other_direction(town):
    route = town.poses[:300]
    forward, backward = HeldoutWorld(route, seed=1), HeldoutWorld(route[::-1].copy(), seed=1)
    tiles = forward.tiles_near(route[150, :2, 3], 60.0)
    a = {o.key: o for t in tiles for o in forward.tile_objects(t)}
    b = {o.key: o for t in tiles for o in backward.tile_objects(t)}
    assert len(a) > 50 and a.keys() == b.keys()
    assert all(np.allclose(a[key].vertices, b[key].vertices, atol=0.01) for key in a)  # to the centimetre
    assert {o.label for o in a.values()} >= {"building", "tree", "pole", "parked_car", "ground"} - {"ground"}
    # The same rays hit the same surfaces in both worlds, looking either way along the street.
    sensor = get_sensor("vlp16")
    for pose in (route[150], route[150] @ np.diag([-1.0, -1.0, 1.0, 1.0])):  # heading turned by 180 degrees
        directions = sensor.beam_directions.reshape(-1, 3) @ pose[:3, :3].T
        rays = o3d.core.Tensor(
            np.column_stack([np.broadcast_to(pose[:3, 3], directions.shape), directions]).astype(np.float32)
        )
        hits = [w.scene(pose[:2, 3], sensor.max_range)[0].cast_rays(rays)["t_hit"].numpy() for w in (forward, backward)]
        seen = np.isfinite(hits[0]) & np.isfinite(hits[1])
        assert seen.mean() > 0.5 and np.mean(np.abs(hits[0][seen] - hits[1][seen]) < 0.05) > 0.99


def test_heldout_later_session_changes_only_the_session_classes(town):
    route = town.poses[:400]
    base, later = HeldoutWorld(route, seed=2, session=0), HeldoutWorld(route, seed=2, session=1)
    changed, kinds = set(), set()
    for tile in base.tiles_near(route[200, :2, 3], 120.0):
        before, after = base.tile_objects(tile), later.tile_objects(tile)
        assert len({o.key for o in before}) == len(before)  # keys identify objects across sessions
        before, after = {o.key: o for o in before}, {o.key: o for o in after}
        for key in before.keys() | after.keys():
            a, b = before.get(key), after.get(key)
            if a is None or b is None or not np.array_equal(a.vertices, b.vertices):
                changed.add((a or b).label)
                kinds.add(key[0])
        assert np.array_equal(base.ground(tile).vertices, later.ground(tile).vertices)
    assert {"parked_car", "tree", "new_object"} <= changed <= set(SESSION_CLASSES)
    assert {"hedge", "yard"} & kinds  # vegetation other than trees changes too


def _labels_and_heights(world, poses, indices, sensor):
    """Labels of the surfaces each beam hits (within 100 m) and the hits' heights above the sensor."""
    labels, heights = [], []
    for pose in poses[indices]:
        directions = sensor.beam_directions.reshape(-1, 3) @ pose[:3, :3].T
        rays = np.column_stack([np.broadcast_to(pose[:3, 3], directions.shape), directions]).astype(np.float32)
        scene, mesh = world.scene(pose[:2, 3], sensor.max_range)
        hits = scene.cast_rays(o3d.core.Tensor(rays))
        t = hits["t_hit"].numpy()
        hit = np.isfinite(t) & (t < 100.0)
        labels.append(mesh.label[hits["primitive_ids"].numpy()[hit]])
        heights.append(directions[hit, 2] * t[hit])
    return np.concatenate(labels), np.concatenate(heights)


def test_heldout_family_is_statistically_unlike_the_training_family(town):
    """Built differently, not only another seed: whatever the seed, the held-out scans' object (non-ground)
    returns lie lower (a lower skyline) and more of them below the sensor (hedges, bushes, bollards, rails, denser
    parking, facades close to the street) than any of the town's."""
    poses, indices, sensor = town.poses[:400], np.linspace(5, 395, 8).astype(int), get_sensor("vlp16")
    high, low = {}, {}
    for family in ("town", "heldout"):
        for seed in (0, 1):
            labels, z = _labels_and_heights(make_world(family, poses, seed), poses, indices, sensor)
            objects = z[labels != LABEL["ground"]]
            high[family, seed], low[family, seed] = np.mean(objects > 4.0), np.mean(objects < 0.0)
    assert max(high["heldout", s] for s in (0, 1)) < 0.75 * min(high["town", s] for s in (0, 1)), high
    assert min(low["heldout", s] for s in (0, 1)) > max(low["town", s] for s in (0, 1)) + 0.05, low


def test_heldout_objects_never_block_the_driving_line_on_a_kitti_segment(shared_file):
    shared_file("kitti/poses/00.txt")
    route = load_route("kitti00").poses[1650:2640]  # terraces, detached houses and industrial lots
    world = HeldoutWorld(route)
    # Rays along the route, 6 m ahead to where the car will be, at sensor height and 0.5 m above the road.
    for i in range(0, len(route) - 8, 4):
        start = route[i, :3, 3]
        ahead = next(j for j in range(i + 1, len(route)) if np.linalg.norm(route[j, :3, 3] - start) > 6.0)
        chord = route[ahead, :3, 3] - start
        scene, mesh = world.scene(start[:2], 40.0)
        origins = np.array([start, start - [0.0, 0.0, 1.23]])
        rays = np.column_stack([origins, np.tile(chord / np.linalg.norm(chord), (2, 1))]).astype(np.float32)
        hits = scene.cast_rays(o3d.core.Tensor(rays))
        t = hits["t_hit"].numpy()
        blocked = t < np.linalg.norm(chord)
        assert not blocked.any(), (i, LABELS[mesh.label[hits["primitive_ids"].numpy()[blocked][0]]])
    # Buildings and walls (houses, sheds, containers, fences, rails, shelters) stay off the road along their outline.
    tiles = {tuple(t) for t in np.floor(route[::20, :2, 3] / TILE).astype(int)}
    solid = [o for tile in tiles for o in world.tile_objects(tile) if o.label in ("building", "wall")]
    assert len({o.key[0] for o in solid}) >= 4
    for obj in solid:
        corners = obj.vertices[:, :2]
        hull = corners[ConvexHull(corners).vertices]
        outline = np.vstack([np.linspace(a, b, 40) for a, b in zip(hull, np.roll(hull, -1, axis=0))])
        assert np.all(world.street_distance(outline)[0] > world.road_half_width(outline)), obj.key


def test_cli_simulates_a_heldout_log_that_info_reads(tmp_path):
    out = tmp_path / "heldout_log"
    runner = CliRunner(env={"COLUMNS": "2000"})
    simulated = runner.invoke(app, ["simulate", "--route", "town", "--world", "heldout", "--sensor", "vlp16",
                                    "--frames", "0:3", "--out", str(out)])  # fmt: skip
    assert simulated.exit_code == 0, simulated.output
    meta = json.loads((out / "sim.json").read_text())
    assert meta["world_family"] == "heldout" and meta["world"]["family"] == "heldout" and meta["scans"] == 3
    assert "world: heldout" in (out / "config.yaml").read_text()
    info = runner.invoke(app, ["info", str(out)])
    assert info.exit_code == 0 and "3" in info.output, info.output
    refused = runner.invoke(app, ["simulate", "--world", "city", "--frames", "0:3", "--out", str(tmp_path / "x")])
    assert refused.exit_code != 0 and "--world" in refused.output
