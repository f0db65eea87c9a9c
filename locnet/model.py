"""LocNet: one branch of the siamese network (Sec. III-B, Fig. 2), the authors' layer sizes; LocNet++, the same
with a rotation-invariant polar-grid branch beside it."""

from __future__ import annotations

import torch
from torch import nn

from locnet.config import ModelConfig


def fingerprint_head(features: int, config: ModelConfig) -> nn.Sequential:
    """Flattened features -> the fingerprint: an optional hidden layer, then a linear map to its dimension."""
    head: list[nn.Module] = []
    if config.hidden:
        head += [nn.Linear(features, config.hidden), nn.ReLU()]
        features = config.hidden
    head.append(nn.Linear(features, config.fingerprint_dim))
    return nn.Sequential(*head)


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
        self.head = fingerprint_head(flat, config)

    def forward(self, images: torch.Tensor, polar: torch.Tensor | None = None) -> torch.Tensor:
        """(n, N, b) or (n, 1, N, b) images -> (n, d) fingerprints (``polar`` is LocNet++'s input, unused)."""
        if images.dim() == 3:
            images = images.unsqueeze(1)
        return self.head(self.features(images * self.input_scale))


class LocNetPP(nn.Module):
    """LocNet++: a ring-histogram branch next to a polar branch on the Scan Context grid, one FC head.

    Both branches take the rings as channels (1D convolutions: a fraction of the cost of LocNet's 2D ones, which
    matters on a few CPU cores). The histogram branch convolves along the buckets; the polar branch along the
    sectors, with circular padding (the sector axis is a circle), so a yaw by whole sectors shifts its output by
    as many columns, and then takes the max and the mean over the sectors and, with ``polar_frequencies``, the
    magnitudes of the lowest nonzero azimuth frequencies of each channel (a shift changes only their phase,
    and they keep what the max and the mean lose: how the channel varies around the sensor). The fingerprint
    is therefore rotation invariant by construction, like LocNet's, up to the sector quantization of the grid.
    """

    def __init__(self, config: ModelConfig, input_shape: tuple[int, int], polar_shape: tuple[int, int]):
        super().__init__()
        self.input_shape, self.polar_shape = tuple(input_shape), tuple(polar_shape)
        self.input_scale, self.polar_scale = config.input_scale, config.polar_scale
        self.frequencies = config.polar_frequencies
        c1, c2, cp = config.conv1_channels, config.conv2_channels, config.polar_channels
        self.histograms = nn.Sequential(
            nn.Conv1d(self.input_shape[0], c1, 5), nn.ReLU(), nn.MaxPool1d(2),
            nn.Conv1d(c1, c2, 5), nn.ReLU(), nn.MaxPool1d(2),
            nn.Flatten(),
        )  # fmt: skip
        self.polar = nn.Sequential(
            nn.Conv1d(self.polar_shape[0], cp, 5, padding=2, padding_mode="circular"), nn.ReLU(),
            nn.Conv1d(cp, 2 * cp, 5, padding=2, padding_mode="circular"), nn.ReLU(),
            nn.Conv1d(2 * cp, 2 * cp, 3, padding=1, padding_mode="circular"), nn.ReLU(),
        )  # fmt: skip
        with torch.no_grad():
            flat = self.histograms(torch.zeros(1, *self.input_shape)).shape[1] + 2 * cp * (2 + self.frequencies)
        self.head = fingerprint_head(flat, config)

    def forward(self, images: torch.Tensor, polar: torch.Tensor) -> torch.Tensor:
        """(n, N, b) ring histograms and (n, rings, sectors) polar grids -> (n, d) fingerprints."""
        sectors = self.polar(polar * self.polar_scale)  # (n, channels, sectors)
        pooled = [sectors.amax(dim=-1), sectors.mean(dim=-1)]
        if self.frequencies:
            spectrum = torch.fft.rfft(sectors, dim=-1, norm="forward")[..., 1 : 1 + self.frequencies]
            pooled.append(spectrum.abs().flatten(1))
        pooled = torch.cat(pooled, dim=1)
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
