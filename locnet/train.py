"""Siamese training with the contrastive loss on mined pairs; seeded, resumable, calibrated.

Validation holds out the last ``validation_fraction`` of every drive (a contiguous stretch, so its places are
mostly unseen in training). After each epoch the trainer reports the validation loss and F1max at
``positive_radius`` over exhaustive matching of the validation scans; the fingerprint distance at that F1max
is stored as the checkpoint's calibration (the default loop-closure threshold downstream).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from locnet.baselines import scan_context as sc
from locnet.checkpoint import Checkpoint, load_checkpoint, resume_path, save_checkpoint
from locnet.config import ModelConfig, RepresentationConfig, TrainConfig
from locnet.dataset import TrainingSet
from locnet.losses import contrastive_loss
from locnet.metrics import candidate_pairs, euclidean_pair_distances, pair_curve
from locnet.model import build_model
from locnet.pairs import mine_pairs


def data_polar_shape(data: TrainingSet) -> tuple[int, int]:
    """The polar grids' (rings, sectors); Scan Context's when the set has none (LocNet never reads them)."""
    return tuple(data.polar.shape[1:]) if data.polar is not None else (sc.RINGS, sc.SECTORS)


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
        if model.method == "locnet++" and data.polar is None:
            raise ValueError("locnet++ trains on polar grids and these caches have none: rebuild them")
        self.data, self.representation, self.model_config, self.config = data, representation, model, train
        self.exclude_window_s = exclude_window_s
        torch.set_num_threads(train.threads)
        torch.manual_seed(train.seed)
        rng = np.random.default_rng(train.seed)
        self.val_mask = split_validation(data, train.validation_fraction)
        self.train_pairs = self._pairs(~self.val_mask, rng)
        self.val_pairs = self._pairs(self.val_mask, rng) if self.val_mask.any() else np.empty((0, 3), np.int64)
        self.images = torch.from_numpy(data.images)
        self.polar = torch.from_numpy(data.polar) if data.polar is not None else None
        self.branch = build_model(model, (representation.rings, representation.buckets), data_polar_shape(data))
        self.optimizer = torch.optim.Adam(
            self.branch.parameters(), lr=train.learning_rate, weight_decay=train.weight_decay
        )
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

    def fingerprints(self, scans: torch.Tensor) -> torch.Tensor:
        """The branch's fingerprints of the scans at these indices."""
        polar = self.polar[scans] if self.polar is not None else None
        return self.branch(self.images[scans], polar)

    def _in_batch_negatives(self, scans: torch.Tensor, count: int, generator: torch.Generator,
                            fingerprints: torch.Tensor) -> torch.Tensor:  # fmt: skip
        """``count`` (a, b) rows of batch positions whose scans are negatives (far apart, or other worlds).

        A ``hard_negatives`` share of them are the negatives closest in fingerprint space (the ones the
        network still confuses with a match), the rest are drawn at random among the others."""
        a, b = torch.triu_indices(len(scans), len(scans), 1)
        idx = scans.numpy()
        far = np.linalg.norm(self.data.positions[idx[a], :2] - self.data.positions[idx[b], :2], axis=1)
        negative = (far > self.config.negative_radius) | (self.data.worlds[idx[a]] != self.data.worlds[idx[b]])
        choice = torch.from_numpy(np.flatnonzero(negative))
        hard = min(int(round(self.config.hard_negatives * count)), len(choice))
        if hard:
            with torch.no_grad():
                gap = torch.linalg.vector_norm(fingerprints[a[choice]] - fingerprints[b[choice]], dim=1)
            order = torch.argsort(gap)
            rest = order[hard:]
            choice = torch.cat([choice[order[:hard]], choice[rest[torch.randperm(len(rest), generator=generator)]]])
        else:
            choice = choice[torch.randperm(len(choice), generator=generator)]
        choice = choice[:count]
        return torch.stack([a[choice], b[choice]], dim=1)

    def train_epoch(self, on_batch: Callable[[], None] | None = None) -> float:
        """One pass over the mined positive pairs.

        A CPU budget measure: each step runs the network once on the 2P scans of P positive pairs and takes its
        2.5 P negatives among the same scans (far apart or from other worlds), instead of passing every
        negative pair's two scans through the network: ~3.5x fewer forward/backward passes for the same loss.
        """
        self.branch.train()
        generator = torch.Generator().manual_seed(self.config.seed * 1000 + self.epoch)  # same seed -> same order
        positives = torch.from_numpy(self.train_pairs[self.train_pairs[:, 2] == 1, :2])
        positives = positives[torch.randperm(len(positives), generator=generator)]
        per_step = max(1, int(round(self.config.batch_size / (1.0 + self.config.negatives_per_positive))))
        total = 0.0
        steps = positives.split(per_step)
        for batch in steps:
            scans = batch.reshape(-1)
            fingerprints = self.fingerprints(scans)
            negatives = self._in_batch_negatives(
                scans, int(round(self.config.negatives_per_positive * len(batch))), generator, fingerprints
            )
            first = torch.cat([torch.arange(0, len(scans), 2), negatives[:, 0]])
            second = torch.cat([torch.arange(1, len(scans), 2), negatives[:, 1]])
            similar = torch.cat([torch.ones(len(batch)), torch.zeros(len(negatives))])
            distance = torch.linalg.vector_norm(fingerprints[first] - fingerprints[second], dim=1)
            loss = contrastive_loss(distance, similar, self.config.margin)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += loss.item()
            if on_batch:
                on_batch()
        self.epoch += 1
        return total / len(steps)

    @torch.no_grad()
    def validate(self) -> tuple[float, float, float]:
        """Validation loss (mined pairs), F1max at positive_radius, and the fingerprint distance at that F1max."""
        if not len(self.val_pairs):
            return float("nan"), float("nan"), float("nan")
        self.branch.eval()
        members = np.flatnonzero(self.val_mask)
        fingerprints = torch.cat([self.fingerprints(b) for b in torch.from_numpy(members).split(256)])
        row = np.full(len(self.data), -1)
        row[members] = np.arange(len(members))
        pairs = torch.from_numpy(self.val_pairs)
        distance = torch.linalg.vector_norm(fingerprints[row[pairs[:, 0]]] - fingerprints[row[pairs[:, 1]]], dim=1)
        loss = float(contrastive_loss(distance, pairs[:, 2], self.config.margin))
        i, j = candidate_pairs(self.data.stamps[members], self.data.logs[members], self.exclude_window_s)
        if not len(i):  # a validation stretch shorter than exclude_window_s has no revisit to calibrate on
            return loss, float("nan"), float("nan")
        curve = pair_curve(euclidean_pair_distances(fingerprints.numpy(), i, j), self.data.positions[members], i, j,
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
        per_step = max(1, int(round(self.config.batch_size / (1.0 + self.config.negatives_per_positive))))
        return -(-int(self.train_pairs[:, 2].sum()) // per_step)
