"""Contrastive loss of Hadsell, Chopra and LeCun (2006), as in Sec. III-B."""

from __future__ import annotations

import torch


def contrastive_loss(distance: torch.Tensor, similar: torch.Tensor, margin: float) -> torch.Tensor:
    """Mean of Y/2 D^2 + (1-Y)/2 max(0, m - D)^2 over a batch; Y = 1 for pairs of the same place."""
    similar = similar.to(distance.dtype)
    pull = 0.5 * distance.square()
    push = 0.5 * torch.clamp(margin - distance, min=0.0).square()
    return (similar * pull + (1.0 - similar) * push).mean()
