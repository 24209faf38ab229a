"""The AIF closed-loop ISAC agent of the paper, declared on fgraph.

Public API: ``IsacConfig``, ``plan`` / ``Plan`` (planning stage, Sec. IV-B), ``infer``
(inference stage, Sec. IV-A), ``efe_steps`` (eq. ``efe``), ``AifAgent`` (closed-loop wrapper).
"""

from fgraph_models.isac.model.agent import AifAgent
from fgraph_models.isac.model.config import IsacConfig
from fgraph_models.isac.model.efe import efe_steps, k_index
from fgraph_models.isac.model.inference import infer
from fgraph_models.isac.model.planning import Plan, plan, query_ckm

__all__ = ["AifAgent", "IsacConfig", "Plan", "efe_steps", "infer", "k_index", "plan", "query_ckm"]
