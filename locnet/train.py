"""Siamese training with the contrastive loss on mined pairs; seeded, resumable, calibrated.

Validation holds out the last ``validation_fraction`` of every drive (a contiguous stretch, so its places are
mostly unseen in training). After each epoch the trainer reports the validation loss and F1max at
``positive_radius`` over exhaustive matching of the validation scans; the fingerprint distance at that F1max
is stored as the checkpoint's calibration (the default loop-closure threshold downstream).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from locnet.checkpoint import Checkpoint, load_checkpoint, resume_path, save_checkpoint
from locnet.config import ModelConfig, RepresentationConfig, TrainConfig
from locnet.dataset import TrainingSet
from locnet.losses import contrastive_loss
from locnet.metrics import candidate_pairs, euclidean_pair_distances, pair_curve
from locnet.model import LocNet, Siamese
from locnet.pairs import mine_pairs


@dataclass
class EpochResult:
    epoch: int
    train_loss: float
    val_loss: float
    val_f1max: float
    threshold: float


def split_validation(data: TrainingSet, fraction: float) -> np.ndarray:
    """Boolean mask of validation scans: the last ``fraction`` of each log."""
    val = np.zeros(len(data), dtype=bool)
    for log in np.unique(data.logs):
        members = np.flatnonzero(data.logs == log)
        val[members[len(members) - int(round(fraction * len(members))) :]] = True
    return val


class Trainer:
    def __init__(
        self,
        data: TrainingSet,
        representation: RepresentationConfig,
        model: ModelConfig,
        train: TrainConfig,
        exclude_window_s: float = 30.0,
    ):
        if data.images.shape[1:] != (representation.rings, representation.buckets):
            raise ValueError(f"cached images are {data.images.shape[1:]}, the representation config wants "
                             f"{(representation.rings, representation.buckets)}: rebuild the cache")  # fmt: skip
        self.data, self.representation, self.model_config, self.config = data, representation, model, train
        self.exclude_window_s = exclude_window_s
        torch.set_num_threads(train.threads)
        torch.manual_seed(train.seed)
        rng = np.random.default_rng(train.seed)
        self.val_mask = split_validation(data, train.validation_fraction)
        self.train_pairs = self._pairs(~self.val_mask, rng)
        self.val_pairs = self._pairs(self.val_mask, rng) if self.val_mask.any() else np.empty((0, 3), np.int64)
        self.images = torch.from_numpy(data.images)
        self.branch = LocNet(model, (representation.rings, representation.buckets))
        self.siamese = Siamese(self.branch)
        self.optimizer = torch.optim.Adam(self.branch.parameters(), lr=train.learning_rate, weight_decay=train.weight_decay)
        self.epoch = 0
        self.history: list[dict] = []

    def _pairs(self, mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        members = np.flatnonzero(mask)
        local = mine_pairs(self.data.positions[members], self.data.worlds[members], self.config, rng)
        return np.column_stack([members[local[:, 0]], members[local[:, 1]], local[:, 2]])

    def resume(self, path: Path) -> None:
        """Continue from a checkpoint written by ``run`` (weights, optimizer, epoch count, history)."""
        checkpoint = load_checkpoint(path)
        self.branch.load_state_dict(checkpoint.state_dict)
        self.optimizer.load_state_dict(torch.load(resume_path(path), weights_only=True)["optimizer"])
        self.epoch, self.history = checkpoint.epoch, checkpoint.history

    def _loss(self, pairs: torch.Tensor) -> torch.Tensor:
        distance = self.siamese(self.images[pairs[:, 0]], self.images[pairs[:, 1]])
        return contrastive_loss(distance, pairs[:, 2], self.config.margin)

    def train_epoch(self, on_batch: Callable[[], None] | None = None) -> float:
        self.branch.train()
        generator = torch.Generator().manual_seed(self.config.seed * 1000 + self.epoch)  # same seed -> same order
        pairs = torch.from_numpy(self.train_pairs)[torch.randperm(len(self.train_pairs), generator=generator)]
        total = 0.0
        for batch in pairs.split(self.config.batch_size):
            loss = self._loss(batch)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += float(loss) * len(batch)
            if on_batch:
                on_batch()
        self.epoch += 1
        return total / len(pairs)

    @torch.no_grad()
    def validate(self) -> tuple[float, float, float]:
        """Validation loss, F1max at positive_radius, and the fingerprint distance at that F1max."""
        if not len(self.val_pairs):
            return float("nan"), float("nan"), float("nan")
        self.branch.eval()
        pairs = torch.from_numpy(self.val_pairs)
        loss = sum(float(self._loss(b)) * len(b) for b in pairs.split(1024)) / len(pairs)
        members = np.flatnonzero(self.val_mask)
        fingerprints = torch.cat([self.branch(self.images[b]) for b in torch.from_numpy(members).split(1024)]).numpy()
        i, j = candidate_pairs(self.data.stamps[members], self.data.logs[members], self.exclude_window_s)
        curve = pair_curve(euclidean_pair_distances(fingerprints, i, j), self.data.positions[members], i, j,
                           self.config.positive_radius)  # fmt: skip
        return loss, curve.f1max, curve.best_threshold

    def run(self, epochs: int, out: Path, on_batch=None, on_epoch: Callable[[EpochResult], None] | None = None):
        """Train until ``epochs`` epochs in total, writing a checkpoint after each."""
        while self.epoch < epochs:
            train_loss = self.train_epoch(on_batch)
            val_loss, f1, threshold = self.validate()
            result = EpochResult(self.epoch, train_loss, val_loss, f1, threshold)
            self.history.append(result.__dict__.copy())
            save_checkpoint(out, self.checkpoint(threshold, f1), self.optimizer)
            if on_epoch:
                on_epoch(result)
        return self.history

    def checkpoint(self, threshold: float, f1: float) -> Checkpoint:
        calibration = {"threshold": threshold, "f1max": f1, "p": self.config.positive_radius}
        return Checkpoint(self.representation, self.model_config, self.config, self.branch.state_dict(),
                          self.epoch, calibration, list(self.history))  # fmt: skip

    @property
    def batches_per_epoch(self) -> int:
        return -(-len(self.train_pairs) // self.config.batch_size)
