"""The localization CKM ``F_ckm`` (eqs. ``cov_pred``, ``cov_mlp``; trained with ``loss_ckm``).

An MLP ``(l_x, l_y, k) → [log σ_x², log σ_y²]`` with two hidden layers of 128 units. Inputs are
normalised by fixed affine maps stored with the model (positions by the dataset's centre and scale,
``k`` by ``k / 400``), outputs are natural-log variances in m².
"""

from __future__ import annotations

import torch
from torch import nn


class LocalizationCkm(nn.Module):
    """``F_ckm``: ``(n, 3)`` normalised ``(l_x, l_y, k)`` → ``(n, 2)`` log-variances."""

    def __init__(self, hidden: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(3, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
            nn.Linear(hidden, 2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
