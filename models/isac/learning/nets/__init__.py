"""Neural networks of the ISAC observation models: ``F_loc`` and ``F_ckm`` (Sec. IV-C)."""

from fgraph_models.isac.learning.nets.ckm import LocalizationCkm
from fgraph_models.isac.learning.nets.localizer import Localizer, two_layer_head
from fgraph_models.isac.learning.nets.resnet import BasicBlock, ResNet

__all__ = ["BasicBlock", "LocalizationCkm", "Localizer", "ResNet", "two_layer_head"]
