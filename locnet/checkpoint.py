"""LocNet checkpoints: weights plus everything needed to use them (config, input shapes, calibration).

``model.method`` says which network the weights are for (``locnet`` or ``locnet++``); a LocNet++ checkpoint
also records the shape of its polar grid (the Scan Context grid, ``locnet.baselines.scan_context``).

The weights file stays small (the shipped one is what `load_fingerprinter` reads); the optimizer state needed
to resume training goes to a sidecar ``<name>.resume.pt`` next to it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import torch

from locnet.baselines import scan_context as sc
from locnet.config import ModelConfig, RepresentationConfig, TrainConfig
from locnet.errors import InputError
from locnet.model import build_model

FORMAT_VERSION = 1


@dataclass
class Checkpoint:
    representation: RepresentationConfig
    model_config: ModelConfig
    train: TrainConfig
    state_dict: dict
    epoch: int = 0
    calibration: dict = field(default_factory=dict)  # threshold (fingerprint distance at validation F1max), f1max, p
    history: list = field(default_factory=list)  # one dict per epoch: train_loss, val_loss, val_f1max

    @property
    def input_shape(self) -> tuple[int, int]:
        return (self.representation.rings, self.representation.buckets)

    @property
    def polar_shape(self) -> tuple[int, int]:
        return (sc.RINGS, sc.SECTORS)

    def build_model(self) -> torch.nn.Module:
        model = build_model(self.model_config, self.input_shape, self.polar_shape)
        model.load_state_dict(self.state_dict)
        return model.eval()


def resume_path(path: Path) -> Path:
    path = Path(path)
    return path.with_name(path.stem + ".resume.pt")


def save_checkpoint(path: Path, checkpoint: Checkpoint, optimizer: torch.optim.Optimizer | None = None) -> None:
    """Write atomically (temp file, then rename), so an interrupted run never leaves a broken file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION,
        "method": checkpoint.model_config.method,
        "input_shape": list(checkpoint.input_shape),
        "polar_shape": list(checkpoint.polar_shape) if checkpoint.model_config.method == "locnet++" else None,
        "representation": checkpoint.representation.model_dump(),
        "model": checkpoint.model_config.model_dump(),
        "train": checkpoint.train.model_dump(),
        "state_dict": checkpoint.state_dict,
        "epoch": checkpoint.epoch,
        "calibration": checkpoint.calibration,
        "history": checkpoint.history,
    }
    targets = [(path, payload)]
    if optimizer is not None:
        targets.append((resume_path(path), {"epoch": checkpoint.epoch, "optimizer": optimizer.state_dict()}))
    for target, content in targets:
        partial = target.with_name(target.name + ".partial")
        torch.save(content, partial)
        partial.replace(target)


def load_checkpoint(path: Path) -> Checkpoint:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"LocNet weights not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        first_line = next(iter(str(exc).splitlines()), "")  # torch's messages run to a page of advice
        raise InputError(f"{path}: not a LocNet checkpoint ({exc.__class__.__name__}: {first_line})") from None
    if not isinstance(raw, dict) or raw.get("format_version") != FORMAT_VERSION:
        raise InputError(f"{path}: not a LocNet checkpoint of format version {FORMAT_VERSION}")
    polar = raw.get("polar_shape")
    if polar is not None and tuple(polar) != (sc.RINGS, sc.SECTORS):
        raise InputError(f"{path}: trained on {polar} polar grids, Scan Context's are {(sc.RINGS, sc.SECTORS)}")
    return Checkpoint(
        representation=RepresentationConfig(**raw["representation"]),
        model_config=ModelConfig(**raw["model"]),
        train=TrainConfig(**raw["train"]),
        state_dict=raw["state_dict"],
        epoch=raw["epoch"],
        calibration=raw["calibration"],
        history=raw["history"],
    )


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
