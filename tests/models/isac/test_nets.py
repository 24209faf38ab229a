"""Network shapes, depth presets and the routing of each sample to its own k's variance head."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fgraph_models.isac.learning.nets import BasicBlock, LocalizationCkm, Localizer, ResNet

K = (50, 100, 400)


@pytest.mark.parametrize("blocks,n_blocks", [((2, 2, 2, 2), 8), ((3, 4, 6, 3), 16)])
def test_resnet_depths_and_feature_width(blocks, n_blocks):
    net = ResNet(2, blocks, width=4)
    assert sum(isinstance(m, BasicBlock) for m in net.modules()) == n_blocks
    assert net.out_features == 32
    out = net(torch.zeros(3, 2, 16, 128))
    assert out.shape == (3, 32)


def test_localizer_shapes_and_heads():
    torch.manual_seed(0)
    net = Localizer(2, K, (1, 1), width=4).eval()
    assert len(net.variance_heads) == len(K)
    for head in [net.position_head, *net.variance_heads]:  # the paper's two-layer 64-unit MLP
        linears = [m for m in head if isinstance(m, torch.nn.Linear)]
        assert [(m.in_features, m.out_features) for m in linears] == [(8, 64), (64, 2)]
    x = torch.randn(5, 2, 16, 64)
    pos, log_var = net(x, torch.tensor([50, 100, 400, 50, 100]))
    assert pos.shape == (5, 2) and log_var.shape == (5, 2)


def test_each_sample_uses_its_own_k_head():
    torch.manual_seed(0)
    net = Localizer(2, K, (1, 1), width=4).eval()
    x = torch.randn(6, 2, 16, 64)
    k = torch.tensor([50, 100, 400, 400, 100, 50])
    with torch.no_grad():
        _, before = net(x, k)
        net.variance_heads[2][-1].bias.add_(1.0)  # the k = 400 head only
        _, after = net(x, k)
        feats = net.backbone(x)
        direct = torch.stack([net.variance_heads[K.index(int(kk))](feats[i]) for i, kk in
                              enumerate(k)])
    changed = (after - before).abs().sum(1) > 0
    assert changed.tolist() == [False, False, True, True, False, False]
    assert torch.allclose(after[2:4] - before[2:4], torch.ones(2, 2))
    assert torch.allclose(after, direct, atol=1e-6)


def test_k_outside_K_is_refused():
    net = Localizer(2, K, (1,), width=4)
    with pytest.raises(ValueError, match=r"k values \[75\] are not in the network's K"):
        net(torch.zeros(2, 2, 16, 64), torch.tensor([50, 75]))
    with pytest.raises(ValueError, match="k_values"):
        Localizer(2, (50, 50), (1,), width=4)
    with pytest.raises(ValueError, match="blocks"):
        ResNet(2, (), width=4)


def test_ckm_mlp_shape():
    ckm = LocalizationCkm()
    linears = [m for m in ckm.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(3, 128), (128, 128), (128, 2)]
    assert ckm(torch.from_numpy(np.zeros((4, 3), np.float32))).shape == (4, 2)


def test_per_k_norm_uses_each_k_own_statistics():
    torch.manual_seed(0)
    net = Localizer(2, K, (1,), width=4, per_k_norm=True)
    norms = [m for m in net.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(norms) == 3 * len(K)  # stem + two in the block, one set per k
    with torch.no_grad():  # give the k = 400 norms a different shift
        for m in net.backbone.modules():
            if hasattr(m, "norms"):
                m.norms[2].bias.add_(0.5)
    net.eval()
    x = torch.randn(4, 2, 16, 64)
    k = torch.tensor([50, 400, 50, 400])
    with torch.no_grad():
        mixed = net.features(x, k)
        alone = torch.cat([net.features(x[[0, 2]], k[[0, 2]]), net.features(x[[1, 3]], k[[1, 3]])])
    assert torch.allclose(mixed[[0, 2, 1, 3]], alone, atol=1e-6)
    assert not torch.allclose(net.features(x[:1], torch.tensor([50])),
                              net.features(x[:1], torch.tensor([400])))
