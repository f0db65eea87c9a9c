"""LocNet: one branch of the siamese network (Sec. III-B, Fig. 2), the authors' layer sizes; LocNet++, the same
with a rotation-invariant polar-grid branch beside it."""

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

    def forward(self, images: torch.Tensor, polar: torch.Tensor | None = None) -> torch.Tensor:
        """(n, N, b) or (n, 1, N, b) images -> (n, d) fingerprints (``polar`` is LocNet++'s input, unused)."""
        if images.dim() == 3:
            images = images.unsqueeze(1)
        return self.head(self.features(images * self.input_scale))


class CircularConv(nn.Module):
    """3x3 convolution of a (rings x sectors) grid: zero padding across rings, circular across sectors (the
    sector axis is a circle), so a yaw by whole sectors shifts the output by as many columns."""

    def __init__(self, inputs: int, outputs: int):
        super().__init__()
        self.conv = nn.Conv2d(inputs, outputs, 3)

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        grid = nn.functional.pad(grid, (1, 1, 0, 0), mode="circular")
        return self.conv(nn.functional.pad(grid, (0, 0, 1, 1)))


class LocNetPP(nn.Module):
    """LocNet++: LocNet's ring-histogram features next to a polar branch on the Scan Context grid.

    Polar branch: circular convolutions (equivariant to a yaw by whole sectors), then max and mean over the
    sector axis per channel and ring (invariant to it). Both feature vectors go through one fully connected
    head to the d-dim fingerprint, so the fingerprint is rotation invariant by construction, like LocNet's,
    up to the sector quantization of the grid.
    """

    def __init__(self, config: ModelConfig, input_shape: tuple[int, int], polar_shape: tuple[int, int]):
        super().__init__()
        self.input_shape, self.polar_shape = tuple(input_shape), tuple(polar_shape)
        self.input_scale, self.polar_scale = config.input_scale, config.polar_scale
        self.histograms = LocNet(config, input_shape).features
        c = config.polar_channels
        self.polar = nn.Sequential(
            CircularConv(1, c // 2), nn.ReLU(), CircularConv(c // 2, c), nn.ReLU(),
            nn.MaxPool2d((2, 1)), CircularConv(c, c), nn.ReLU(),
        )  # fmt: skip
        with torch.no_grad():
            flat = self.histograms(torch.zeros(1, 1, *self.input_shape)).shape[1]
            flat += 2 * self.polar(torch.zeros(1, 1, *self.polar_shape))[..., 0].numel()
        head: list[nn.Module] = []
        if config.hidden:
            head += [nn.Linear(flat, config.hidden), nn.ReLU()]
            flat = config.hidden
        head.append(nn.Linear(flat, config.fingerprint_dim))
        self.head = nn.Sequential(*head)

    def forward(self, images: torch.Tensor, polar: torch.Tensor) -> torch.Tensor:
        """(n, N, b) ring histograms and (n, rings, sectors) polar grids -> (n, d) fingerprints."""
        if images.dim() == 3:
            images = images.unsqueeze(1)
        if polar.dim() == 3:
            polar = polar.unsqueeze(1)
        grid = self.polar(polar * self.polar_scale)  # (n, c, rings', sectors)
        pooled = torch.cat([grid.amax(dim=-1).flatten(1), grid.mean(dim=-1).flatten(1)], dim=1)
        return self.head(torch.cat([self.histograms(images * self.input_scale), pooled], dim=1))


def build_model(config: ModelConfig, input_shape: tuple[int, int], polar_shape: tuple[int, int]) -> nn.Module:
    """The branch ``config.method`` names (LocNet ignores the polar grid)."""
    if config.method == "locnet++":
        return LocNetPP(config, input_shape, polar_shape)
    return LocNet(config, input_shape)


class Siamese(nn.Module):
    """The same branch applied to both inputs; returns D_W, the Euclidean fingerprint distance."""

    def __init__(self, branch: LocNet):
        super().__init__()
        self.branch = branch

    def forward(self, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
        both = self.branch(torch.cat([first, second]))  # one pass through the shared weights
        a, b = both.chunk(2)
        return torch.linalg.vector_norm(a - b, dim=1)
