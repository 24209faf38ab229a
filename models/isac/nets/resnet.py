"""ResNet backbone with BasicBlocks (He et al. 2016) for ``F_loc`` (Sec. IV-C, ``subsec:training``).

``blocks=(3, 4, 6, 3)`` is ResNet-34 (the paper's backbone), ``(2, 2, 2, 2)`` is ResNet-18.
``width`` is the channel count of the first stage (64 in the original; 16–32 in the quick preset);
stage ``i`` has ``width · 2**i`` channels. The input is a small ``(C, 16, W)`` map, so the stem is a
3×3 convolution with stride ``(1, 2)`` (halving only the delay/subcarrier axis) and a 2×2 max-pool,
which keeps the 16 antenna/angle rows from vanishing in the first layer. Global average pooling
makes the output a ``(batch, width · 8)`` feature vector.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with batch norm and an identity (or 1×1 projection) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = torch.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return torch.relu(out + self.shortcut(x))


class ResNet(nn.Module):
    """BasicBlock ResNet feature extractor: ``(batch, C, H, W) -> (batch, out_features)``."""

    def __init__(
        self, in_channels: int, blocks: Sequence[int] = (3, 4, 6, 3), width: int = 64
    ) -> None:
        super().__init__()
        if len(blocks) == 0 or any(int(b) < 1 for b in blocks):
            raise ValueError(f"blocks must be a non-empty list of positive ints, got {blocks}")
        if int(width) < 1:
            raise ValueError(f"width must be a positive int, got {width}")
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 3, (1, 2), 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
        )
        layers: list[nn.Module] = []
        channels = width
        for stage, n_blocks in enumerate(blocks):
            out_channels = width * 2**stage
            for i in range(int(n_blocks)):
                stride = 2 if (stage > 0 and i == 0) else 1
                layers.append(BasicBlock(channels, out_channels, stride))
                channels = out_channels
        self.layers = nn.Sequential(*layers)
        self.out_features = channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(nn.functional.adaptive_avg_pool2d(self.layers(self.stem(x)), 1), 1)
