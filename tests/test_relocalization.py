"""ICP refinement and tracking against a map cloud (real KITTI scan), the relocalizer's state machine."""

from pathlib import Path

import numpy as np
import pytest

from slam.config import RelocConfig
from slam.relocalization import CONVERGED, LOST, SEARCHING, TRACKING, Relocalizer
from slam.relocalization.tracking import MapRegistration, PoseTracker
from slam.types import inv, pose_error, se2_to_se3, transform_points


@pytest.fixture(scope="module")
def kitti_scan(shared_file) -> np.ndarray:
    scan = shared_file("kitti/sequences/00/velodyne/000000.bin")
    points = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
    keep = np.linalg.norm(points, axis=1) > 2.0
    return points[keep]


@pytest.fixture(scope="module")
def registration(kitti_scan) -> MapRegistration:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(kitti_scan)).voxel_down_sample(0.2)
    return MapRegistration(np.asarray(cloud.points), RelocConfig())


def test_refinement_recovers_a_known_offset(kitti_scan, registration):
    truth = se2_to_se3(1.5, -0.8, np.radians(4.0), 0.1)
    query = transform_points(inv(truth), kitti_scan)  # the same place seen from the offset pose
    result = registration.refine(query, np.eye(4))  # the seed is off by 1.7 m and 4 deg, like an MCL pose
    t, r = pose_error(truth, result.pose)
    assert t < 0.05 and np.degrees(r) < 0.2
    assert registration.accepts(result) and result.fitness > 0.9


def test_tracker_corrects_odometry_and_detects_failure(kitti_scan, registration):
    config = registration.config
    truth = se2_to_se3(0.6, 0.2, np.radians(1.0))
    tracker = PoseTracker(registration, config, np.eye(4))
    drifted_odometry = se2_to_se3(0.9, 0.0, 0.0)  # 0.3 m and 1 deg wrong
    step = tracker.track(transform_points(inv(truth), kitti_scan), drifted_odometry)
    t, r = pose_error(truth, step.pose)
    assert step.ok and not step.lost and t < 0.05 and np.degrees(r) < 0.2
    # A scan from somewhere else (a random box of points) does not fit: failures, then lost.
    elsewhere = np.random.default_rng(0).uniform(-30, 30, (5000, 3))
    steps = [tracker.track(elsewhere, np.eye(4)) for _ in range(config.failures_to_lost)]
    assert [s.ok for s in steps] == [False] * config.failures_to_lost
    assert [s.lost for s in steps] == [False] * (config.failures_to_lost - 1) + [True]


def test_overlapping_submaps_make_one_voxelized_target_that_still_tracks(kitti_scan):
    """Eight keyframes 1 m apart see the same street: their union repeats each surface ~8 times. The ICP
    target keeps one point per ``icp_voxel`` with unit normals (Open3D rebuilds its kd-tree on every
    call, so a duplicated target is paid for per frame), and tracking against it stays centimetre-exact."""
    config = RelocConfig()
    keyframe_poses = np.stack([se2_to_se3(float(i), 0.0, 0.0) for i in range(8)])
    submaps = [transform_points(inv(pose), kitti_scan) for pose in keyframe_poses]  # each in its own frame
    registration = MapRegistration(kitti_scan, config, keyframe_poses, lambda i: (submaps[i], None))
    target = registration.local_map(np.array([3.5, 0.0]))
    one_scan = np.asarray(registration.prepare_scan(kitti_scan).points)
    assert len(target.points) <= 1.1 * len(one_scan)  # not 8x: the duplicates are merged
    assert np.allclose(np.linalg.norm(np.asarray(target.normals), axis=1), 1.0)
    truth = se2_to_se3(3.6, 0.3, np.radians(2.0))
    tracker = PoseTracker(registration, config, se2_to_se3(3.0, 0.0, 0.0))
    step = tracker.track(transform_points(inv(truth), kitti_scan), se2_to_se3(0.9, 0.0, 0.0))  # 0.4 m, 2 deg off
    t, r = pose_error(truth, step.pose)
    assert step.ok and t < 0.05 and np.degrees(r) < 0.2
    assert "_global_map" not in vars(registration)  # tracking with submaps never builds the global cloud's normals


def test_the_tracking_target_is_rebuilt_only_when_its_nearer_keyframes_are_left_behind(kitti_scan):
    """Keyframes every 3 m along a street, the target of the 8 nearest: driving on keeps the target while the
    4 nearest keyframes are still in it (building a target costs more than an ICP pass), then moves it on."""
    config = RelocConfig(local_map_keyframes=8)
    keyframe_poses = np.stack([se2_to_se3(3.0 * i, 0.0, 0.0) for i in range(20)])
    registration = MapRegistration(kitti_scan, config, keyframe_poses, lambda i: (kitti_scan[:2000], None))
    first = registration.local_map(np.array([10.5, 0.0]))  # keyframes 0-7
    assert registration.local_map(np.array([16.5, 0.0])) is first  # nearest 4: keyframes 4-7
    moved = registration.local_map(np.array([19.5, 0.0]))  # nearest 4: 5-8, and 8 is not in the target
    assert moved is not first
    assert registration._target[0] == tuple(range(3, 11))


def test_heading_search_finds_an_unknown_heading(kitti_scan, registration):
    """Known place, unknown heading (what range-only MCL knows first): the yaw search plus ICP finds it."""
    truth = se2_to_se3(1.0, 0.5, np.radians(137.0))
    query = transform_points(inv(truth), kitti_scan)
    found = registration.find_heading(query, lambda yaw: se2_to_se3(0.0, 0.0, yaw))  # position 1.1 m off
    assert found is not None
    t, r = pose_error(truth, found.pose)
    assert t < 0.1 and np.degrees(r) < 0.3


def test_heading_search_accepts_a_clear_answer_in_a_changed_scene(kitti_scan, registration):
    """Session 1 sees structure the map does not have (four new 40 m walls: a third of the scan's structure
    voxels), so less than 60 % of the scan's structure fits even at the true pose. The true heading still
    fits far better than any other, which is what tells it apart; an absolute 60 % gate refuses it."""
    rng = np.random.default_rng(1)
    new_walls = [
        np.column_stack([x0 + rng.uniform(0, 40, 20000), np.full(20000, y0), rng.uniform(-1.5, 2.5, 20000)])
        for x0, y0 in ((-20, 14), (5, -16), (-30, -22), (-35, 20))
    ]  # fmt: skip
    truth = se2_to_se3(1.0, 0.5, np.radians(137.0))
    query = transform_points(inv(truth), np.vstack([kitti_scan, *new_walls]))
    found = registration.find_heading(query, lambda yaw: se2_to_se3(0.0, 0.0, yaw))
    assert found is not None
    t, r = pose_error(truth, found.pose)
    assert t < 0.1 and np.degrees(r) < 0.3
    strict = MapRegistration(registration._map_cloud, RelocConfig(heading_min_fitness=0.6))
    assert strict.find_heading(query, lambda yaw: se2_to_se3(0.0, 0.0, yaw)) is None


def test_heading_search_refuses_a_symmetric_street():
    """Two long parallel walls look the same driving either way: two passing headings, so no answer."""
    rng = np.random.default_rng(0)
    along = rng.uniform(-40.0, 40.0, 20000)
    wall = np.column_stack([along, np.where(rng.random(20000) < 0.5, -6.0, 6.0), rng.uniform(-1.5, 3.0, 20000)])
    ground = np.column_stack([rng.uniform(-40, 40, 20000), rng.uniform(-6, 6, 20000), np.full(20000, -1.7)])
    street = np.vstack([wall, ground])
    registration = MapRegistration(street, RelocConfig())
    assert registration.find_heading(street, lambda yaw: se2_to_se3(0.0, 0.0, yaw + 0.3)) is None


def test_relocalizer_converges_tracks_and_refuses_unknown_places(kitti_scan):
    """One real scan as the whole 'map': keyframes along a street, each with a distinct fingerprint."""
    import open3d as o3d

    map_cloud = np.asarray(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(kitti_scan)).voxel_down_sample(0.2).points
    )
    xs = np.arange(-20.0, 21.0, 2.0)
    keyframes = np.stack([se2_to_se3(x, 0.0, 0.0) for x in xs])
    fingerprints = np.column_stack([xs, np.zeros_like(xs)])  # a fingerprint that encodes x: a perfect matcher
    config = RelocConfig(particles=1000, seed=1)
    relocalizer = Relocalizer(keyframes, fingerprints, map_cloud, config)
    states, previous = [], None
    for x in np.arange(-10.0, 10.0, 0.5):  # drive along +x through the scanned place
        pose = se2_to_se3(x, 0.0, 0.0)
        delta = None if previous is None else inv(previous) @ pose
        states.append(relocalizer.step(transform_points(inv(pose), kitti_scan), np.array([x, 0.0]), delta))
        previous = pose
    statuses = [s.status for s in states]
    # A perfect matcher and a scan that fits the map: one frame may be enough (the heading search confirms it).
    assert CONVERGED in statuses
    assert set(statuses[statuses.index(CONVERGED) + 1 :]) == {TRACKING}
    t, r = pose_error(previous, states[-1].pose)
    assert t < 0.1 and np.degrees(r) < 0.5
    # Fingerprints far outside the map's range are no observation; unrelated scans make tracking lost.
    unknown = np.random.default_rng(0).uniform(-30, 30, (5000, 3))
    later = [relocalizer.step(unknown, np.array([500.0, 500.0]), np.eye(4)) for _ in range(config.failures_to_lost + 5)]
    assert LOST in [s.status for s in later] and later[-1].status == SEARCHING
    assert relocalizer.match(np.array([500.0, 500.0]))[0] is None


# --- end to end on simulated drives -----------------------------------------------------------------------


class SimulatedLog:
    """A session-k drive in memory (DriveLog protocol); GT in session 0's first-frame frame (the map's)."""

    format = "sim"

    def __init__(self, simulator, indices, map_origin, path):
        self.simulator, self.indices, self.path = simulator, np.asarray(indices), Path(path)
        self.gt_poses = inv(map_origin) @ simulator.poses[self.indices]

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        return self.simulator.scan(int(self.indices[i]))


@pytest.fixture(scope="module")
def town_map(tmp_path_factory):
    """220 m of the town route mapped from session 0's scans at their true poses (a perfect mapping run)."""
    import open3d as o3d

    from slam.fingerprints import load_fingerprinter
    from slam.map_io import PriorMap
    from slam.odometry import deskew_scan
    from slam.sim.routes import load_route
    from slam.sim.simulate import DriveSimulator

    route = load_route("town").poses[:220]
    session0 = DriveSimulator(route, "hdl64", 0, seed=0)
    origin = session0.poses[0]
    fingerprinter = load_fingerprinter("locnet")  # the shipped weights
    keyframes = np.arange(0, len(route), 2)
    cloud, fingerprints = o3d.geometry.PointCloud(), []
    for i in keyframes:
        frame = session0.scan(int(i))
        fingerprints.append(fingerprinter(frame))
        # The map holds deskewed scans, as the mapping pipeline's do: undo the sweep's motion with the true one.
        motion = inv(session0.poses[i]) @ session0.poses[i + 1]
        points = deskew_scan(frame.points, frame.times, motion, 0.1)
        world = transform_points(inv(origin) @ session0.poses[i], points)
        cloud += o3d.geometry.PointCloud(o3d.utility.Vector3dVector(world))
    prior = PriorMap(
        path=tmp_path_factory.mktemp("map"), manifest={}, keyframe_ids=np.arange(len(keyframes)),
        keyframe_poses=inv(origin) @ session0.poses[keyframes], keyframe_stamps=keyframes * 0.1,
        keyframe_frames=keyframes, fingerprints=np.array(fingerprints, np.float32),
        map_cloud=np.asarray(cloud.voxel_down_sample(0.3).points), loops=[], fingerprint_method="locnet",
        weights_sha256=fingerprinter.weights_sha256,
    )  # fmt: skip
    return route, origin, prior, fingerprinter


@pytest.mark.slow
def test_relocalization_end_to_end_with_kidnapping(tmp_path, town_map):
    """Localize session 1 (other lateral line, changed world) in the town map: drive, be kidnapped 60 m
    ahead (a jump in the log: odometry restarts), recover within the following 90 m."""
    from slam.config import PipelineConfig
    from slam.relocalization import RelocalizationPipeline
    from slam.sim.simulate import DriveSimulator

    route, origin, prior, fingerprinter = town_map
    session1 = DriveSimulator(route, "hdl64", 1, seed=0)
    log = SimulatedLog(session1, np.r_[20:60, 120:210], origin, tmp_path / "log")
    config = PipelineConfig().finalize()
    config.reloc.particles = 1000
    result = RelocalizationPipeline(log, prior, config, fingerprinter, out=tmp_path / "reloc").run()

    statuses = np.array(result.statuses)
    errors = np.array([pose_error(g, p) for g, p in zip(log.gt_poses, result.poses)])
    before, after = statuses[:40], statuses[40:]
    assert CONVERGED in before and result.summary["distance_to_convergence_m"] < 35.0  # target 10 m: see bench_reloc
    assert LOST in after and CONVERGED in after, "the kidnapping was not noticed or not recovered"
    # The converging frame within the success bound of the benchmark (1 m / 2 deg; ICP seeded by MCL lands
    # ~0.5 m off here), tracking from the next frame on within 0.3 m / 1 deg.
    first = int(np.flatnonzero(before == CONVERGED)[0])
    assert errors[first, 0] < 1.0 and np.degrees(errors[first, 1]) < 2.0
    tracked_before = np.flatnonzero(np.isin(before, [CONVERGED, TRACKING]))[1:]
    assert np.all(errors[tracked_before, 0] < 0.3) and np.all(np.degrees(errors[tracked_before, 1]) < 1.0)
    # After the jump a first re-convergence may be slightly off and is caught by the tracking gates within a
    # few frames (known weakness, see the relocalization benchmark); the drive must end tracked and accurate.
    end = slice(len(statuses) - 30, None)
    assert np.all(np.isin(statuses[end], [CONVERGED, TRACKING]))
    assert np.all(errors[end, 0] < 0.3) and np.all(np.degrees(errors[end, 1]) < 1.0)
    for name in ("poses_kitti.txt", "poses_tum.txt", "status.csv", "summary.json", "config.yaml"):
        assert (tmp_path / "reloc" / name).is_file()
    rows = (tmp_path / "reloc" / "status.csv").read_text().splitlines()
    assert rows[0].split(",")[:3] == ["frame", "stamp", "status"] and len(rows) == len(log) + 1
    assert len(np.loadtxt(tmp_path / "reloc" / "poses_kitti.txt")) == len(log)


@pytest.mark.slow
def test_a_drive_outside_the_map_cannot_localize(tmp_path, town_map):
    """A drive through another procedural town: no convergence, 'cannot localize', never a tracked pose."""
    from slam.config import PipelineConfig
    from slam.relocalization import RelocalizationPipeline
    from slam.sim.routes import load_route
    from slam.sim.simulate import DriveSimulator

    _, _, prior, fingerprinter = town_map
    elsewhere = DriveSimulator(load_route("procedural:11").poses[:40], "vlp16", 0, seed=11)
    log = SimulatedLog(elsewhere, np.arange(40), np.eye(4), tmp_path / "log")
    config = PipelineConfig().finalize()
    config.reloc.particles = 1000
    result = RelocalizationPipeline(log, prior, config, fingerprinter, out=tmp_path / "reloc").run()
    assert set(result.statuses) == {SEARCHING} and not result.localized
    assert result.summary["verdict"].startswith("cannot localize")


def test_relocalization_refuses_a_fingerprinter_of_another_method(tmp_path):
    """A map of locnet++ fingerprints (32 values) cannot be searched with locnet++rerank's (LocNet++ + the grid):
    a clear error, before any frame is read."""
    from slam.config import PipelineConfig
    from slam.fingerprints import load_fingerprinter
    from slam.map_io import PriorMap
    from slam.relocalization import RelocalizationPipeline
    from slam.types import DataError

    reranked = load_fingerprinter("locnet++rerank")
    prior = PriorMap(
        path=tmp_path, manifest={}, keyframe_ids=np.arange(2), keyframe_poses=np.stack([np.eye(4)] * 2),
        keyframe_stamps=np.arange(2.0), keyframe_frames=np.arange(2), fingerprints=np.zeros((2, 32), np.float32),
        map_cloud=np.zeros((10, 3)), loops=[], fingerprint_method="locnet++", weights_sha256=reranked.weights_sha256,
    )  # fmt: skip
    with pytest.raises(DataError, match="locnet\\+\\+ fingerprints, but the fingerprinter is locnet\\+\\+rerank"):
        RelocalizationPipeline(None, prior, PipelineConfig().finalize(), reranked)
