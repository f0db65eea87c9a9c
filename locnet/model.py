"""LocNet: one branch of the siamese network (Sec. III-B, Fig. 2), the authors' layer sizes."""

from __future__ import annotations

import torch
from torch import nn

from locnet.config import ModelConfig


class LocNet(nn.Module):
    """conv 5x5 -> max-pool 2 -> conv 5x5 -> max-pool 2 -> fully connected -> d-dim fingerprint G_W(R)."""

    def __init__(self, config: ModelConfig, input_shape: tuple[int, int]):
        super().__init__()
        self.input_shape = tuple(input_shape)
        self.input_scale = config.input_scale
        c1, c2 = config.conv1_channels, config.conv2_channels
        self.features = nn.Sequential(
            nn.Conv2d(1, c1, 5), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(c1, c2, 5), nn.ReLU(), nn.MaxPool2d(2),
            nn.Flatten(),
        )  # fmt: skip
        with torch.no_grad():
            flat = self.features(torch.zeros(1, 1, *self.input_shape)).shape[1]
        head: list[nn.Module] = []
        if config.hidden:
            head += [nn.Linear(flat, config.hidden), nn.ReLU()]
            flat = config.hidden
        head.append(nn.Linear(flat, config.fingerprint_dim))
        self.head = nn.Sequential(*head)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(n, N, b) or (n, 1, N, b) images -> (n, d) fingerprints."""
        if images.dim() == 3:
            images = images.unsqueeze(1)
        return self.head(self.features(images * self.input_scale))


class Siamese(nn.Module):
    """The same branch applied to both inputs; returns D_W, the Euclidean fingerprint distance."""

    def __init__(self, branch: LocNet):
        super().__init__()
        self.branch = branch

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        both = self.branch(torch.cat([first, second]))  # one pass through the shared weights
        a, b = both.chunk(2)
        return torch.linalg.vector_norm(a - b, dim=1)
