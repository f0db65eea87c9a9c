"""LocNet++: rotation invariance, yaw recovery, training with hard negatives, augmentation and the cache."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from locnet.augment import augment_scan
from locnet.baselines import scan_context as sc
from locnet.config import AugmentConfig, ModelConfig, RepresentationConfig, TrainConfig
from locnet.dataset import TrainingSet
from locnet.errors import InputError
from locnet.inference import load_fingerprinter
from locnet.model import LocNetPP
from locnet.representation import ring_histograms

PP_MODEL = ModelConfig(
    method="locnet++", fingerprint_dim=8, conv1_channels=8, conv2_channels=8, polar_channels=8, polar_frequencies=4
)


def street_scan(seed: int, rings: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A sensor-frame scan of a random street: ground, a few walls and posts, each beam a ring."""
    rng = np.random.default_rng(seed)
    azimuth = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    elevation = np.radians(np.linspace(10.0, -20.0, rings))
    walls = rng.uniform(4.0, 30.0, 8)  # range of the first hit per 45-degree sector
    horizontal = walls[((azimuth + np.pi) // (np.pi / 4)).astype(int) % 8] * (1 + 0.3 * np.sin(3 * azimuth + seed))
    points, ring = [], []
    for r, e in enumerate(elevation):
        reach = np.minimum(horizontal, 1.73 / np.tan(-e)) if e < 0 else horizontal  # ground first when it is nearer
        points.append(np.column_stack([reach * np.cos(azimuth), reach * np.sin(azimuth), reach * np.tan(e)]))
        ring.append(np.full(len(azimuth), r))
    return np.concatenate(points), np.concatenate(ring)


def turned(points: np.ndarray, degrees: float) -> np.ndarray:
    return Rotation.from_euler("z", degrees, degrees=True).apply(points)


def model_inputs(points, ring):
    image = ring_histograms(points, ring, RepresentationConfig(rings=16, buckets=24))
    return torch.from_numpy(image[None]), torch.from_numpy(sc.scan_context(points)[None])


@torch.no_grad()
def test_fingerprint_is_rotation_invariant_up_to_the_sector_quantization():
    torch.manual_seed(0)
    model = LocNetPP(PP_MODEL, (16, 24), (sc.RINGS, sc.SECTORS)).eval()
    points, ring = street_scan(1)
    reference = model(*model_inputs(points, ring))
    other = model(*model_inputs(*street_scan(2)))
    scale = float(torch.linalg.vector_norm(reference - other))
    # a yaw by whole sectors (6 deg) shifts the polar grid's columns: the same fingerprint
    whole = model(*model_inputs(turned(points, 3 * 360 / sc.SECTORS + 1e-3), ring))
    assert float(torch.linalg.vector_norm(whole - reference)) < 1e-3 * scale
    # any other yaw moves points across sector borders: close, far closer than another place
    for yaw in (17.0, 100.0, 233.0):
        rotated = model(*model_inputs(turned(points, yaw), ring))
        assert float(torch.linalg.vector_norm(rotated - reference)) < 0.2 * scale, yaw


@pytest.mark.parametrize("yaw", [0.0, 40.0, 135.0, 290.0])
def test_yaw_between_recovers_the_turn(yaw):
    points, _ = street_scan(3)
    found = np.degrees(sc.yaw_between(sc.scan_context(points), sc.scan_context(turned(points, yaw))))
    error = (found - yaw + 180.0) % 360.0 - 180.0
    assert abs(error) <= 360 / sc.SECTORS  # one sector


def synthetic_pp_set(n_places: int = 40, sessions: int = 2) -> TrainingSet:
    """Places along a line, each a street scan of its own; sessions turn and thin the scan."""
    rng = np.random.default_rng(7)
    images, polar, positions, stamps, logs = [], [], [], [], []
    for session in range(sessions):
        for k in range(n_places):
            points, ring = street_scan(100 + k)
            keep = rng.random(len(points)) > 0.2 * session
            points, ring = turned(points[keep], rng.uniform(0, 360)), ring[keep]
            image, grid = model_inputs(points, ring)
            images.append(image[0].numpy())
            polar.append(grid[0].numpy())
            positions.append([4.0 * k + 0.5 * session, 0.0, 0.0])
            stamps.append(float(k))
            logs.append(session)
    return TrainingSet(np.array(images), np.array(positions), np.array(stamps), np.array(["w"] * len(logs)),
                       np.array(logs), np.array(polar))  # fmt: skip


def test_locnetpp_trains_with_hard_negatives_and_loads_as_its_method(tmp_path):
    from locnet.train import Trainer

    data = synthetic_pp_set()
    config = TrainConfig(
        batch_size=16, threads=1, validation_fraction=0.25, margin=4.0, hard_negatives=0.5, learning_rate=3e-3
    )
    trainer = Trainer(data, RepresentationConfig(rings=16, buckets=24), PP_MODEL, config, exclude_window_s=0.5)
    trainer.run(10, tmp_path / "pp.pt")
    with torch.no_grad():  # the fingerprints separate the training pairs they learned
        fingerprints = trainer.fingerprints(torch.arange(len(data)))
    pairs = torch.from_numpy(trainer.train_pairs)
    gap = torch.linalg.vector_norm(fingerprints[pairs[:, 0]] - fingerprints[pairs[:, 1]], dim=1)
    assert gap[pairs[:, 2] == 1].mean() < 0.5 * gap[pairs[:, 2] == 0].mean()

    fingerprinter = load_fingerprinter("locnet++", tmp_path / "pp.pt")
    assert fingerprinter.method == "locnet++" and fingerprinter.dim == 8
    points, ring = street_scan(100)
    single = fingerprinter(points, ring)
    batch = fingerprinter.batch_representations(data.images[:1], data.polar[:1])
    assert single.shape == (8,) and batch.shape == (1, 8)
    with pytest.raises(InputError, match="locnet\\+\\+"):
        load_fingerprinter("locnet", tmp_path / "pp.pt")
    # evaluate --pp-weights: every LocNet++-based method reads the given weights, none the shipped ones
    from slam.config import load_config
    from slam.paper_evaluation import Evaluation

    config = load_config(overrides={"eval.methods": ["locnet++", "locnet++sc", "locnet++rerank"]})
    evaluation = Evaluation(config, pp_weights=tmp_path / "pp.pt", cache_dir=tmp_path / "cache")
    assert {f.weights_sha256 for f in evaluation.fingerprinters.values()} == {fingerprinter.weights_sha256}
    with pytest.raises(ValueError, match="polar"):
        Trainer(TrainingSet(data.images, data.positions, data.stamps, data.worlds, data.logs),
                RepresentationConfig(rings=16, buckets=24), PP_MODEL, config)  # fmt: skip


def test_hard_negatives_are_the_closest_far_pairs():
    from locnet.train import Trainer

    data = synthetic_pp_set(n_places=20)
    config = TrainConfig(batch_size=32, threads=1, validation_fraction=0.25, margin=4.0, hard_negatives=1.0)
    trainer = Trainer(data, RepresentationConfig(rings=16, buckets=24), PP_MODEL, config, exclude_window_s=0.5)
    scans = torch.arange(10)
    fingerprints = torch.randn(10, 8)
    picked = trainer._in_batch_negatives(scans, 5, torch.Generator().manual_seed(0), fingerprints)
    a, b = torch.triu_indices(10, 10, 1)
    far = np.abs(data.positions[a.numpy(), 0] - data.positions[b.numpy(), 0]) > config.negative_radius
    gaps = torch.linalg.vector_norm(fingerprints[a] - fingerprints[b], dim=1).numpy()[far]
    picked_gaps = torch.linalg.vector_norm(fingerprints[picked[:, 0]] - fingerprints[picked[:, 1]], dim=1)
    assert np.allclose(np.sort(picked_gaps.numpy()), np.sort(gaps)[:5])


def test_augmentation_changes_what_it_says_and_is_seeded():
    points, ring = street_scan(4)
    off = AugmentConfig(range_noise=0.0, point_dropout=0.0, ring_dropout=0.0, sector_probability=0.0, tilt_deg=0.0,
                        height_shift=0.0, random_yaw=False)  # fmt: skip
    same, same_ring = augment_scan(points, ring, off, np.random.default_rng(0))
    assert np.allclose(same, points) and (same_ring == ring).all()

    sector = off.model_copy(update={"sector_probability": 1.0, "sector_max_deg": 90.0})
    cut, _ = augment_scan(points, ring, sector, np.random.default_rng(1))
    covered = np.histogram(np.arctan2(cut[:, 1], cut[:, 0]), bins=36, range=(-np.pi, np.pi))[0]
    assert len(cut) < len(points) and (covered == 0).any()

    rings = off.model_copy(update={"ring_dropout": 0.5})
    _, kept = augment_scan(points, ring, rings, np.random.default_rng(2))
    assert 0 < len(np.unique(kept)) < len(np.unique(ring))

    lifted, _ = augment_scan(points, ring, off.model_copy(update={"height_shift": 0.5}), np.random.default_rng(3))
    assert 0 < abs(np.mean(lifted[:, 2] - points[:, 2])) <= 0.5

    full = AugmentConfig()
    first, _ = augment_scan(points, ring, full, np.random.default_rng(4))
    again, _ = augment_scan(points, ring, full, np.random.default_rng(4))
    assert np.array_equal(first, again)


def test_cache_holds_polar_grids_and_augmented_copies(tmp_path):
    from slam.config import DataConfig
    from slam.datasets.base import FrameRange
    from slam.datasets.registry import open_drive_log
    from slam.representation_cache import cache_representations
    from slam.sim.simulate import simulate_drive

    log = open_drive_log(simulate_drive("town", "vlp16", 0, tmp_path / "log", FrameRange(0, 2), progress=False),
                         DataConfig())  # fmt: skip
    clean = np.load(cache_representations(log, RepresentationConfig(), tmp_path / "cache"))
    augmented = np.load(cache_representations(log, RepresentationConfig(), tmp_path / "cache",
                                              augment=AugmentConfig(copies=2)))  # fmt: skip
    assert clean["images"].shape == (2, 64, 80) and clean["polar"].shape == (2, sc.RINGS, sc.SECTORS)
    assert augmented["images"].shape[0] == augmented["polar"].shape[0] == 6  # each scan, then its two copies
    assert np.array_equal(augmented["images"][[0, 3]], clean["images"])
    assert np.array_equal(augmented["positions"][[0, 1, 2]], clean["positions"][[0, 0, 0]])
    assert not np.array_equal(augmented["polar"][1], augmented["polar"][0])


def test_shipped_locnetpp_weights_load_and_are_rotation_invariant():
    fingerprinter = load_fingerprinter("locnet++")  # the default weights, package data
    assert fingerprinter.method == "locnet++" and np.isfinite(fingerprinter.suggested_threshold)
    points, ring = street_scan(5, rings=64)
    reference = fingerprinter(points, ring)
    whole = fingerprinter(turned(points, 12.0 + 1e-3), ring)  # two whole sectors (off the sector borders)
    assert np.linalg.norm(whole - reference) < 1e-3 * np.linalg.norm(reference)
    for yaw in (17.0, 95.0):  # within the loop-candidate threshold the weights were calibrated to, by far
        assert (
            np.linalg.norm(fingerprinter(turned(points, yaw), ring) - reference)
            < 0.2 * fingerprinter.suggested_threshold
        )


def test_locnetpp_with_the_spectrum_is_rotation_invariant_and_weighs_both_parts():
    network, fused = load_fingerprinter("locnet++"), load_fingerprinter("locnet++sc")
    fusion = fused.fusion
    assert fused.method == "locnet++sc" and fused.dim == network.dim + sc.RINGS * fusion.harmonics
    assert fused.suggested_threshold == fusion.threshold
    points, ring = street_scan(5, rings=64)
    reference = fused(points, ring)
    # the first part is LocNet++'s fingerprint, the rest the grid's azimuth spectrum, each with its weight
    assert np.allclose(reference[: network.dim], network(points, ring) * fusion.weight / fusion.fingerprint_scale)
    spectrum = sc.azimuth_spectrum(sc.scan_context(points), fusion.harmonics)
    assert np.allclose(reference[network.dim :], spectrum * (1 - fusion.weight) / fusion.spectrum_scale)
    # a column shift of the grid leaves the spectrum as it was: whole sectors give the same fingerprint
    whole = fused(turned(points, 12.0 + 1e-3), ring)
    assert np.linalg.norm(whole - reference) < 1e-3 * np.linalg.norm(reference)
    assert np.linalg.norm(fused(turned(points, 95.0), ring) - reference) < 0.3 * fused.suggested_threshold
    other = fused(*street_scan(6, rings=64))
    assert np.linalg.norm(other - reference) > fused.suggested_threshold  # another street is no candidate
    # the batch path (evaluation) gives what one scan gives
    image, polar = fused.representation_of(points, ring)
    assert np.allclose(fused.batch_representations(image[None], polar[None])[0], reference, atol=1e-6)


def test_locnetpp_rerank_blends_the_learned_distance_with_the_column_shift():
    network, reranked = load_fingerprinter("locnet++"), load_fingerprinter("locnet++rerank")
    blend = reranked.column_shift
    assert reranked.method == "locnet++rerank" and reranked.dim == network.dim + sc.RINGS * sc.SECTORS
    assert reranked.suggested_threshold == blend.threshold and reranked.rerank.index_dims == network.dim
    points, ring = street_scan(5, rings=64)
    reference = reranked(points, ring)
    # LocNet++'s fingerprint, then the Scan Context grid as it is
    assert np.allclose(reference[: network.dim], network(points, ring))
    assert np.array_equal(reference[network.dim :], sc.scan_context(points).ravel())
    other_points, other_ring = street_scan(6, rings=64)
    other = reranked(other_points, other_ring)
    expected = (
        blend.weight
        * np.linalg.norm(network(points, ring) - network(other_points, other_ring))
        / (blend.fingerprint_scale)
        + (1 - blend.weight) * sc.distance(sc.scan_context(points), sc.scan_context(other_points)) / blend.grid_scale
    )
    assert np.isclose(reranked.distances_to(reference, other[None])[0], expected, rtol=1e-4)
    assert reranked.distances_to(reference, other[None])[0] > reranked.suggested_threshold  # another street
    # a turn of the scan by whole sectors: the column shift finds it, the learned part is invariant
    assert reranked.distances_to(reference, reranked(turned(points, 12.0 + 1e-3), ring)[None])[0] < 1e-3
    assert reranked.distances_to(reference, reranked(turned(points, 95.0), ring)[None])[0] < (
        0.3 * reranked.suggested_threshold
    )
    # the evaluation's pair distances are the index's, and the batch path gives what one scan gives
    both = np.stack([reference, other])
    assert np.allclose(reranked.pair_distances(both, np.array([0]), np.array([1])), expected, rtol=1e-4)
    image, polar = reranked.representation_of(points, ring)
    assert np.allclose(reranked.batch_representations(image[None], polar[None])[0], reference, atol=1e-6)
