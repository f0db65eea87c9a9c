"""Model, contrastive loss, pair mining, seeded training, checkpoints and the LocNet fingerprinter."""

import numpy as np
import pytest
import torch

from locnet.checkpoint import load_checkpoint, resume_path
from locnet.config import ModelConfig, RepresentationConfig, TrainConfig
from locnet.dataset import TrainingSet
from locnet.errors import InputError
from locnet.inference import load_fingerprinter
from locnet.losses import contrastive_loss
from locnet.model import LocNet, Siamese
from locnet.pairs import mine_pairs

SMALL_REP = RepresentationConfig(rings=16, buckets=24)
SMALL_MODEL = ModelConfig(fingerprint_dim=8, conv1_channels=4, conv2_channels=8)


def test_paper_branch_shapes_and_size():
    model = LocNet(ModelConfig(conv1_channels=50, conv2_channels=100), (64, 80))
    out = model(torch.zeros(3, 64, 80))
    assert out.shape == (3, 20)
    size_mb = sum(p.numel() for p in model.parameters()) * 4 / 1e6
    assert size_mb < 4, f"{size_mb:.1f} MB of float32 weights"
    assert [m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d)] == [50, 100]
    assert Siamese(model)(torch.zeros(2, 64, 80), torch.zeros(2, 64, 80)).tolist() == [0.0, 0.0]


def test_contrastive_loss_values():
    d = torch.tensor([1.0, 2.0, 20.0])
    # similar: D^2/2 ; dissimilar: max(0, m - D)^2 / 2 with m = 12
    assert float(contrastive_loss(d, torch.tensor([1, 1, 1]), 12.0)) == pytest.approx((0.5 + 2.0 + 200.0) / 3)
    assert float(contrastive_loss(d, torch.tensor([0, 0, 0]), 12.0)) == pytest.approx((60.5 + 50.0 + 0.0) / 3)


def test_pairs_respect_radii_and_ratio():
    rng = np.random.default_rng(0)
    positions = np.column_stack([np.r_[np.arange(200.0), np.arange(200.0) + 0.5], np.zeros(400), np.zeros(400)])
    worlds = np.array(["a"] * 400)
    pairs = mine_pairs(positions, worlds, TrainConfig(max_positives=300), rng)
    gap = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    pos, neg = pairs[:, 2] == 1, pairs[:, 2] == 0
    assert pos.sum() == 300 and neg.sum() == 750  # 1 : 2.5
    assert (gap[pos] <= 3.0).all() and (gap[neg] > 20.0).all()
    # a second world's scans are negatives of the first's even at the same coordinates
    other = mine_pairs(positions[:20], np.array(["a"] * 10 + ["b"] * 10), TrainConfig(negative_radius=1e9), rng)
    negatives = other[other[:, 2] == 0]
    assert len(negatives) and (negatives[:, 0] // 10 != negatives[:, 1] // 10).all()


def synthetic_set(n_places: int = 60, sessions: int = 2) -> TrainingSet:
    """Places along a line; each place has its own image pattern, each session adds noise."""
    rng = np.random.default_rng(5)
    patterns = rng.random((n_places, SMALL_REP.rings, SMALL_REP.buckets)).astype(np.float32)
    images, positions, stamps, logs = [], [], [], []
    for session in range(sessions):
        for k in range(n_places):
            images.append(patterns[k] + 0.1 * rng.random(patterns[k].shape).astype(np.float32))
            positions.append([4.0 * k + session * 0.5, 0.0, 0.0])
            stamps.append(float(k))
            logs.append(session)
    return TrainingSet(
        np.array(images), np.array(positions), np.array(stamps), np.array(["w"] * len(logs)), np.array(logs)
    )


def train_tiny(tmp_path, name, epochs=2, seed=0):
    from locnet.train import Trainer

    config = TrainConfig(epochs=epochs, batch_size=32, seed=seed, threads=1, validation_fraction=0.25, margin=4.0)
    trainer = Trainer(synthetic_set(), SMALL_REP, SMALL_MODEL, config, exclude_window_s=0.5)
    trainer.run(epochs, tmp_path / name)
    return trainer


def test_training_is_seeded_resumable_and_calibrated(tmp_path):
    first = train_tiny(tmp_path, "a.pt")
    second = train_tiny(tmp_path, "b.pt")
    for key, value in first.branch.state_dict().items():
        assert torch.equal(value, second.branch.state_dict()[key]), key
    assert first.history[-1]["train_loss"] < first.history[0]["train_loss"]

    checkpoint = load_checkpoint(tmp_path / "a.pt")
    assert checkpoint.epoch == 2 and checkpoint.input_shape == (16, 24)
    assert np.isfinite(checkpoint.calibration["threshold"]) and 0 < checkpoint.calibration["f1max"] <= 1
    assert resume_path(tmp_path / "a.pt").is_file()

    # resuming 2 -> 3 epochs equals training 3 epochs straight
    from locnet.train import Trainer

    config = TrainConfig(epochs=3, batch_size=32, seed=0, threads=1, validation_fraction=0.25, margin=4.0)
    resumed = Trainer(synthetic_set(), SMALL_REP, SMALL_MODEL, config, exclude_window_s=0.5)
    resumed.resume(tmp_path / "a.pt")
    resumed.run(3, tmp_path / "a.pt")
    straight = train_tiny(tmp_path, "c.pt", epochs=3)
    for key, value in resumed.branch.state_dict().items():
        assert torch.allclose(value, straight.branch.state_dict()[key], atol=1e-6), key

    fingerprinter = load_fingerprinter("locnet", tmp_path / "c.pt")
    assert fingerprinter.dim == 8 and len(fingerprinter.weights_sha256) == 64
    assert fingerprinter.suggested_threshold == pytest.approx(straight.history[-1]["threshold"])
    images = synthetic_set().images[:5]
    assert fingerprinter.batch_representations(images).shape == (5, 8)


def test_bad_weights_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="bad.pt"):
        load_fingerprinter("locnet", bad)
    with pytest.raises(FileNotFoundError):
        load_fingerprinter("locnet", tmp_path / "missing.pt")
