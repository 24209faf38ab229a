"""The localization network ``F_loc`` (eq. ``loc_model``; Sec. IV-C, ``subsec:training``).

A shared :class:`~fgraph_models.isac.learning.nets.resnet.ResNet` backbone feeds a position head
and **one variance head per k in K**, each a two-layer MLP (64 hidden units, 2 outputs). The
position head predicts ``[l_x, l_y]`` (in a normalised frame: ``(l - centre) / scale``, both stored
in the config); the variance head of each sample's own ``k`` predicts ``[log σ_x², log σ_y²]`` in
the same frame, so ``Σ^loc = diag(σ_x², σ_y²) · scale²`` in metres².

``per_k_norm=True`` keeps the convolutions shared but gives the backbone's batch norms one set of
statistics and affine parameters per k (see :mod:`fgraph_models.isac.learning.nets.resnet`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from fgraph_models.isac.learning.nets.resnet import ResNet


def two_layer_head(in_features: int, hidden: int = 64, out_features: int = 2) -> nn.Sequential:
    """The paper's head: Linear → ReLU → Linear (64 hidden units, 2 outputs)."""
    return nn.Sequential(
        nn.Linear(in_features, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out_features)
    )


class Localizer(nn.Module):
    """``F_loc``: inputs ``(n, C, 16, W)`` and ``k (n,)`` → positions, log-variances ``(n, 2)``."""

    def __init__(
        self,
        in_channels: int,
        k_values: Sequence[int],
        blocks: Sequence[int] = (3, 4, 6, 3),
        width: int = 64,
        hidden: int = 64,
        per_k_norm: bool = False,
    ) -> None:
        super().__init__()
        self.k_values = tuple(int(k) for k in k_values)
        if len(self.k_values) == 0 or len(set(self.k_values)) != len(self.k_values):
            raise ValueError(f"k_values must be distinct and non-empty, got {k_values}")
        self.per_k_norm = bool(per_k_norm)
        self.backbone = ResNet(in_channels, blocks, width,
                               len(self.k_values) if per_k_norm else 1)
        self.position_head = two_layer_head(self.backbone.out_features, hidden)
        self.variance_heads = nn.ModuleList(
            two_layer_head(self.backbone.out_features, hidden) for _ in self.k_values
        )
        self.register_buffer("k_table", torch.tensor(self.k_values, dtype=torch.long))

    def head_index(self, k: torch.Tensor) -> torch.Tensor:
        """Index into ``variance_heads`` of each entry of ``k``; ``ValueError`` if k ∉ K."""
        match = k.reshape(-1, 1).long() == self.k_table.reshape(1, -1)
        if not bool(match.any(dim=1).all()):
            bad = sorted(set(k[~match.any(dim=1)].tolist()))
            raise ValueError(f"k values {bad} are not in the network's K = {self.k_values}")
        return match.long().argmax(dim=1)

    def log_variances(self, features: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Log-variances ``(n, 2)`` from backbone features, each sample through its own k's head."""
        index = self.head_index(k)
        out = features.new_empty(features.shape[0], 2)
        for i, head in enumerate(self.variance_heads):
            rows = torch.nonzero(index == i).flatten()
            if rows.numel():
                out[rows] = head(features[rows])
        return out

    def features(self, x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """Backbone features ``(n, F)``; with per-k normalisation each k's samples use its norms."""
        if not self.per_k_norm:
            return self.backbone(x)
        index = self.head_index(k)
        groups = torch.unique(index)
        if groups.numel() == 1:
            self.backbone.set_group(int(groups))
            return self.backbone(x)
        out = x.new_empty(x.shape[0], self.backbone.out_features)
        for g in groups.tolist():
            rows = torch.nonzero(index == g).flatten()
            self.backbone.set_group(g)
            out[rows] = self.backbone(x[rows])
        return out

    def forward(self, x: torch.Tensor, k: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.features(x, k)
        return self.position_head(features), self.log_variances(features, k)
