"""ResNet backbone with BasicBlocks (He et al. 2016) for ``F_loc`` (Sec. IV-C, ``subsec:training``).

``blocks=(3, 4, 6, 3)`` is ResNet-34 (the paper's backbone), ``(2, 2, 2, 2)`` is ResNet-18.
``width`` is the channel count of the first stage (64 in the original; 16–32 in the quick preset);
stage ``i`` has ``width · 2**i`` channels. The input is a small ``(C, 16, W)`` map, so the stem is a
3×3 convolution with stride ``(1, 2)`` (halving only the delay/subcarrier axis) and a 2×2 max-pool,
which keeps the 16 antenna/angle rows from vanishing in the first layer. Global average pooling
makes the output a ``(batch, width · 8)`` feature vector (``width · 2**(len(blocks) − 1)``).

``norm_groups > 1`` gives every batch-norm layer one set of statistics and affine parameters
per group (:class:`GroupedBatchNorm2d`): the *per-k normalisation* option of ``F_loc``, where the
convolutions stay shared by all k.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class GroupedBatchNorm2d(nn.Module):
    """Batch norm with one set of statistics and affine parameters per group (here: per k).

    ``groups = 1`` is plain ``BatchNorm2d``. The active group is set on the whole network with
    :meth:`ResNet.set_group` before a forward pass over samples of that group.
    """

    def __init__(self, channels: int, groups: int = 1) -> None:
        super().__init__()
        self.norms = nn.ModuleList(nn.BatchNorm2d(channels) for _ in range(groups))
        self.group = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norms[self.group](x)


def batch_norm(channels: int, groups: int = 1) -> nn.Module:
    """Plain ``BatchNorm2d`` for one group, :class:`GroupedBatchNorm2d` for several."""
    return nn.BatchNorm2d(channels) if groups == 1 else GroupedBatchNorm2d(channels, groups)


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with batch norm and an identity (or 1×1 projection) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1,
                 norm_groups: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = batch_norm(out_channels, norm_groups)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = batch_norm(out_channels, norm_groups)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                batch_norm(out_channels, norm_groups),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return torch.relu(out + self.shortcut(x))


class ResNet(nn.Module):
    """BasicBlock ResNet feature extractor: ``(batch, C, H, W) -> (batch, out_features)``."""

    def __init__(
        self, in_channels: int, blocks: Sequence[int] = (3, 4, 6, 3), width: int = 64,
        norm_groups: int = 1,
    ) -> None:
        super().__init__()
        if len(blocks) == 0 or any(int(b) < 1 for b in blocks):
            raise ValueError(f"blocks must be a non-empty list of positive ints, got {blocks}")
        if int(width) < 1:
            raise ValueError(f"width must be a positive int, got {width}")
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 3, (1, 2), 1, bias=False),
            batch_norm(width, norm_groups),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )
        layers: list[nn.Module] = []
        channels = width
        for stage, n_blocks in enumerate(blocks):
            out_channels = width * 2**stage
            for i in range(int(n_blocks)):
                stride = 2 if (stage > 0 and i == 0) else 1
                layers.append(BasicBlock(channels, out_channels, stride, norm_groups))
                channels = out_channels
        self.layers = nn.Sequential(*layers)
        self.out_features = channels
        self.norm_groups = int(norm_groups)

    def set_group(self, group: int) -> None:
        """Select the batch-norm group (the k index with per-k normalisation) everywhere."""
        for module in self.modules():
            if isinstance(module, GroupedBatchNorm2d):
                module.group = int(group)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(nn.functional.adaptive_avg_pool2d(self.layers(self.stem(x)), 1), 1)
